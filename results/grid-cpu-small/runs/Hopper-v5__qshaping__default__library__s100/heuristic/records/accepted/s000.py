"""Heuristic for Hopper-v5. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "Hopper-v5"
OBS_DIM = 11
ACT_DIM = 3

# obs[0:5] = torso height z, torso pitch, thigh, leg, foot joint angles; obs[5:11] = x vel, z vel, pitch rate,
# thigh, leg, foot joint velocities. action = thigh, leg, foot torques in [-1, 1].
# Reward = +1 per step while healthy (z > 0.7, |pitch| < 0.2) + forward velocity - 0.001 |a|^2; 1,000 steps.
# The +1 "healthy" reward dominates early: staying upright is worth ~1,000. Controller: PD that holds every
# joint straight (a stiff, upright stance), with a little hip action against torso pitch.
KP, KD, K_TORSO = 3.0, 0.3, -2.0
Q_GOOD = 50.0
Q_BAD = 30.0
MAX_GIVEN = 2000


def _controller(s):
    a = -KP * s[:, 2:5] - KD * s[:, 8:11]
    a[:, 0] += K_TORSO * (s[:, 1] + 0.3 * s[:, 7])
    return np.clip(a, -1.0, 1.0)


def _healthy(s):
    """1 for a tall, level torso, falling to 0 at the termination limits."""
    h = np.clip((s[:, 0] - 0.7) / 0.55, 0.0, 1.0)
    p = np.clip(1.0 - np.absolute(s[:, 1]) / 0.2, 0.0, 1.0)
    return h * p


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: the upright-stance PD torques (and small perturbations). Bad: its opposite, extreme random torques."""
    s = np.asarray(states, dtype=np.float64).reshape(-1, OBS_DIM)
    if len(s) > MAX_GIVEN:
        s = s[np.sort(rng.choice(len(s), MAX_GIVEN, replace=False))]
    a = _controller(s)
    health = _healthy(s)
    q_good = Q_GOOD * (0.2 + 0.8 * health)

    a_noisy = np.clip(a + rng.normal(0.0, 0.1, a.shape), -1.0, 1.0)
    good_states = np.concatenate([s, s])
    good_actions = np.concatenate([a, a_noisy])
    good_q = np.concatenate([q_good, 0.9 * q_good])

    a_opp = np.clip(-np.sign(a + 1e-9) * np.maximum(np.absolute(a), 0.7), -1.0, 1.0)
    a_wild = rng.choice([-1.0, 1.0], size=a.shape) * rng.uniform(0.8, 1.0, a.shape)
    bad_states = np.concatenate([s, s])
    bad_actions = np.concatenate([a_opp, a_wild])
    q_bad = -Q_BAD * (0.3 + 0.7 * health)
    bad_q = np.concatenate([q_bad, 0.8 * q_bad])
    return {
        "good_states": good_states, "good_actions": good_actions, "good_q": good_q,
        "bad_states": bad_states, "bad_actions": bad_actions, "bad_q": bad_q,
    }
