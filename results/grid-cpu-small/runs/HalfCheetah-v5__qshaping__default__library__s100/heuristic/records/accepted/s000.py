"""Heuristic for HalfCheetah-v5. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "HalfCheetah-v5"
OBS_DIM = 17
ACT_DIM = 6

# obs[0:8] = torso z, torso pitch, back thigh/shin/foot, front thigh/shin/foot joint angles; obs[8:17] = x vel,
# z vel, pitch rate, then the six joint velocities. action = six torques in [-1, 1] (bthigh, bshin, bfoot,
# fthigh, fshin, ffoot). Reward = forward velocity - 0.1 |a|^2; no termination, 1,000 steps.
# Controller: a relay oscillator on the back thigh (keep pushing along its velocity until it passes
# +-AMPLITUDE, then reverse), so the legs keep swinging without a clock; the front thigh swings in phase with the
# back thigh, the shins against it and the feet with it, which bounds the body forwards.
AMPLITUDE = 0.6
PATTERN = np.array([1.0, -0.5, 0.5, 1.0, -0.5, 0.5])
Q_GOOD = 20.0
Q_BAD = 20.0
MAX_GIVEN = 2000


def _controller(s):
    q, v = s[:, 2], s[:, 11]
    sv = np.where(v >= 0.0, 1.0, -1.0)
    past_limit = (np.absolute(q) > AMPLITUDE) & (np.sign(q) == sv)
    drive = np.where(past_limit, -sv, sv)
    return np.clip(drive[:, None] * PATTERN[None, :], -1.0, 1.0)


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: the bounding-gait relay torques. Bad: the reversed pattern (runs backwards or flips), wild torques."""
    s = np.asarray(states, dtype=np.float64).reshape(-1, OBS_DIM)
    if len(s) > MAX_GIVEN:
        s = s[np.sort(rng.choice(len(s), MAX_GIVEN, replace=False))]
    a = _controller(s)
    upright = np.clip(np.cos(s[:, 1]), 0.0, 1.0)        # a flipped cheetah makes little progress
    q_good = Q_GOOD * (0.3 + 0.7 * upright)

    a_noisy = np.clip(a + rng.normal(0.0, 0.1, a.shape), -1.0, 1.0)
    good_states = np.concatenate([s, s])
    good_actions = np.concatenate([a, a_noisy])
    good_q = np.concatenate([q_good, 0.8 * q_good])

    a_rev = np.clip(a * np.array([1.0, 1.0, 1.0, -1.0, -1.0, -1.0]) * -1.0, -1.0, 1.0)
    a_wild = rng.choice([-1.0, 1.0], size=a.shape) * rng.uniform(0.8, 1.0, a.shape)
    bad_states = np.concatenate([s, s])
    bad_actions = np.concatenate([a_rev, a_wild])
    bad_q = np.concatenate([-Q_BAD * np.ones(len(s)), -0.8 * Q_BAD * np.ones(len(s))])
    return {
        "good_states": good_states, "good_actions": good_actions, "good_q": good_q,
        "bad_states": bad_states, "bad_actions": bad_actions, "bad_q": bad_q,
    }
