"""Heuristic for Humanoid-v5. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "Humanoid-v5"
OBS_DIM = 348
ACT_DIM = 17

# obs[0] = torso height z, obs[1:5] = torso quaternion (w, x, y, z), obs[5:22] = the 17 joint angles (abdomen
# y/z/x, right hip x/z/y, right knee, left hip x/z/y, left knee, right shoulder 1/2, right elbow, left shoulder
# 1/2, left elbow), obs[22:28] = torso linear and angular velocity, obs[28:45] = the 17 joint velocities, then
# inertia, velocities, actuator and contact forces of the bodies. action = 17 joint torques in [-0.4, 0.4], same
# order as the joints. Reward = +5 per step while 1 < z < 2 + 1.25 * forward velocity - 0.1 |a|^2; 1,000 steps.
# Standing is worth most early on. Controller: stiff PD holding every joint at its straight, standing angle
# (it saturates; it keeps the humanoid up several times longer than random torques).
KP, KD = 10.0, 0.01
MAX_TORQUE = 0.4
Q_GOOD = 100.0
Q_BAD = 60.0
MAX_GIVEN = 1500


def _controller(s):
    return np.clip(-KP * s[:, 5:22] - KD * s[:, 28:45], -MAX_TORQUE, MAX_TORQUE)


def _healthy(s):
    w, x, y = s[:, 1], s[:, 2], s[:, 3]
    up = np.clip(1.0 - 2.0 * (x ** 2 + y ** 2), 0.0, 1.0)   # torso z-axis component along the world vertical
    h = np.clip((s[:, 0] - 1.0) / 0.4, 0.0, 1.0)
    return up * h


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: the standing PD torques (and small perturbations). Bad: its opposite, extreme random torques."""
    s = np.asarray(states, dtype=np.float64).reshape(-1, OBS_DIM)
    if len(s) > MAX_GIVEN:
        s = s[np.sort(rng.choice(len(s), MAX_GIVEN, replace=False))]
    a = _controller(s)
    health = _healthy(s)
    q_good = Q_GOOD * (0.2 + 0.8 * health)

    a_noisy = np.clip(a + rng.normal(0.0, 0.04, a.shape), -MAX_TORQUE, MAX_TORQUE)
    good_states = np.concatenate([s, s])
    good_actions = np.concatenate([a, a_noisy])
    good_q = np.concatenate([q_good, 0.9 * q_good])

    a_opp = -np.sign(a + 1e-9) * MAX_TORQUE
    a_wild = rng.choice([-1.0, 1.0], size=a.shape) * rng.uniform(0.8, 1.0, a.shape) * MAX_TORQUE
    bad_states = np.concatenate([s, s])
    bad_actions = np.concatenate([a_opp, a_wild])
    q_bad = -Q_BAD * (0.3 + 0.7 * health)
    bad_q = np.concatenate([q_bad, 0.8 * q_bad])
    return {
        "good_states": good_states, "good_actions": good_actions, "good_q": good_q,
        "bad_states": bad_states, "bad_actions": bad_actions, "bad_q": bad_q,
    }
