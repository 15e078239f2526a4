"""Heuristic for Reacher-v5. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "Reacher-v5"
OBS_DIM = 10
ACT_DIM = 2

# obs = (cos q1, cos q2, sin q1, sin q2, target x, target y, q1_vel, q2_vel, fingertip-target x, y);
# action = joint torques in [-1, 1]^2. Reward per step = -distance - sum(torque^2), 50 steps.
# Links: 0.1 m (shoulder to elbow) and 0.11 m (elbow to fingertip). Controller: Jacobian-transpose "spring" that
# pulls the fingertip to the target, with light joint damping, and small torques (they are penalised).
L1, L2 = 0.1, 0.11
KP, KD = 10.0, 0.04
Q_GOOD = 4.0
Q_BAD = 4.0
MAX_GIVEN = 2000


def _jacobian_t_err(s):
    c1, c2, s1, s2 = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
    c12 = c1 * c2 - s1 * s2
    s12 = s1 * c2 + c1 * s2
    ex, ey = -s[:, 8], -s[:, 9]                   # target - fingertip
    t1 = (-L1 * s1 - L2 * s12) * ex + (L1 * c1 + L2 * c12) * ey
    t2 = (-L2 * s12) * ex + (L2 * c12) * ey
    return np.stack([t1, t2], axis=1)


def _controller(s):
    return np.clip(KP * _jacobian_t_err(s) - KD * s[:, 6:8], -1.0, 1.0)


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: torque towards the target (small). Bad: strong torque away from it, or large random torques."""
    s = np.asarray(states, dtype=np.float64).reshape(-1, OBS_DIM)
    if len(s) > MAX_GIVEN:
        s = s[np.sort(rng.choice(len(s), MAX_GIVEN, replace=False))]
    a = _controller(s)
    dist = np.linalg.norm(s[:, 8:10], axis=1)
    closeness = np.clip(1.0 - dist / 0.4, 0.0, 1.0)
    q_good = Q_GOOD * (0.3 + 0.7 * closeness)

    a_noisy = np.clip(a + rng.normal(0.0, 0.05, a.shape), -1.0, 1.0)
    good_states = np.concatenate([s, s])
    good_actions = np.concatenate([a, a_noisy])
    good_q = np.concatenate([q_good, 0.9 * q_good])

    away = -_jacobian_t_err(s)
    away = away / (np.linalg.norm(away, axis=1, keepdims=True) + 1e-9)
    a_away = np.clip(away * rng.uniform(0.7, 1.0, (len(s), 1)), -1.0, 1.0)
    a_wild = rng.choice([-1.0, 1.0], size=a.shape) * rng.uniform(0.7, 1.0, a.shape)
    bad_states = np.concatenate([s, s])
    bad_actions = np.concatenate([a_away, a_wild])
    q_bad = -Q_BAD * (0.5 + 0.5 * (1.0 - closeness))
    bad_q = np.concatenate([q_bad, 0.8 * q_bad])
    return {
        "good_states": good_states, "good_actions": good_actions, "good_q": good_q,
        "bad_states": bad_states, "bad_actions": bad_actions, "bad_q": bad_q,
    }
