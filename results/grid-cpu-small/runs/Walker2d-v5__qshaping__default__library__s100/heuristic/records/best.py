"""Heuristic for Walker2d-v5. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "Walker2d-v5"
OBS_DIM = 17
ACT_DIM = 6

# obs[0:8] = torso height z, torso pitch, right thigh/leg/foot, left thigh/leg/foot joint angles;
# obs[8:17] = x vel, z vel, pitch rate, then the six joint velocities. action = the six joint torques in [-1, 1]
# (right thigh, leg, foot, left thigh, leg, foot). Reward = +1 per step while healthy (0.8 < z < 2,
# |pitch| < 1) + forward velocity - 0.001 |a|^2; 1,000 steps. Staying up is worth ~1,000 early on.
# Controller: PD holding both legs straight under the torso (a stiff stance); light damping (heavy damping
# makes it rock and fall).
KP, KD = 2.0, 0.03
Q_GOOD = 50.0
Q_BAD = 30.0
MAX_GIVEN = 2000


def _controller(s):
    return np.clip(-KP * s[:, 2:8] - KD * s[:, 11:17], -1.0, 1.0)


def _healthy(s):
    h = np.clip((s[:, 0] - 0.8) / 0.45, 0.0, 1.0)
    p = np.clip(1.0 - np.absolute(s[:, 1]) / 1.0, 0.0, 1.0)
    return h * p


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: the straight-legged stance PD torques (and small perturbations). Bad: opposite / extreme torques."""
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
