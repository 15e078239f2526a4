"""Heuristic for Fixedwing-Waypoints-v3. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "Fixedwing-Waypoints-v3"
OBS_DIM = 29
ACT_DIM = 4

# PyFlyt fixed-wing (flight mode 0), flattened with FlattenWaypointEnv(context_length=2).
# obs[0:3] = body angular rates, obs[3:7] = attitude quaternion (x, y, z, w), obs[7:10] = linear velocity in the
# BODY frame (x forward, y left, z up; ~20 m/s forward at the start), obs[10:13] = position, obs[13:17] = previous
# action, obs[17:23] = surface and motor states, obs[23:26] / obs[26:29] = the next two waypoints relative to the
# plane in the BODY frame. action in [-1, 1]^4; measured in this env: action[0] rolls (positive = right wing down),
# action[1] pitches (positive = nose down), action[2] (rudder) barely matters, action[3] = throttle (-1 off,
# 0 half, +1 full). Reward per step = 3 * progress towards the next waypoint + 1 / distance, +100 per waypoint
# (within 2 m; up to 90 m away), -100 on a crash; 3,600 steps (120 s at 30 Hz).
# Controller: bank-to-turn autopilot - bank towards the waypoint's bearing, pull the nose up in the bank and to
# the waypoint's elevation, keep wings level-ish and the throttle high.
K_BANK, MAX_BANK = 1.5, 1.0
K_ROLL, KD_ROLL = 2.0, 0.3
K_CLIMB, MAX_CLIMB = 1.0, 0.35
K_PITCH, KD_PITCH, PULL = 1.5, 0.3, 1.0
THROTTLE = 0.8
Q_GOOD = 50.0
Q_BAD = 50.0
MAX_GIVEN = 2000


def _rotation(q):
    """Body-to-world rotation matrices (N, 3, 3) from (x, y, z, w) quaternions."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - z * w)
    r[:, 0, 2] = 2 * (x * z + y * w)
    r[:, 1, 0] = 2 * (x * y + z * w)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - x * w)
    r[:, 2, 0] = 2 * (x * z - y * w)
    r[:, 2, 1] = 2 * (y * z + x * w)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def _euler(q):
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _controller(s):
    q = s[:, 3:7] / (np.linalg.norm(s[:, 3:7], axis=1, keepdims=True) + 1e-9)
    roll, pitch, yaw = _euler(q)
    d = np.einsum("nij,nj->ni", _rotation(q), s[:, 23:26])   # waypoint offset in the world frame
    bearing = np.arctan2(d[:, 1], d[:, 0]) - yaw               # > 0: waypoint to the left of the heading
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    elevation = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]) + 1e-6)
    roll_d = -np.clip(K_BANK * bearing, -MAX_BANK, MAX_BANK)   # bank left = negative roll here
    pitch_d = -np.clip(K_CLIMB * elevation, -MAX_CLIMB, MAX_CLIMB)   # nose up = negative pitch
    a = np.empty((len(s), 4))
    a[:, 0] = K_ROLL * (roll_d - roll) - KD_ROLL * s[:, 0]
    a[:, 1] = K_PITCH * (pitch_d - pitch) - KD_PITCH * s[:, 1] - PULL * np.absolute(np.sin(roll))
    a[:, 2] = 0.0
    a[:, 3] = THROTTLE
    return np.clip(a, -1.0, 1.0)


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: the autopilot's command (and small perturbations). Bad: steering away from the waypoint, diving,
    idling the engine, or full random deflections."""
    s = np.asarray(states, dtype=np.float64).reshape(-1, OBS_DIM)
    if len(s) > MAX_GIVEN:
        s = s[np.sort(rng.choice(len(s), MAX_GIVEN, replace=False))]
    a = _controller(s)
    dist = np.linalg.norm(s[:, 23:26], axis=1)
    closeness = np.clip(1.0 - dist / 100.0, 0.0, 1.0)
    q_good = Q_GOOD * (0.3 + 0.7 * closeness)

    a_noisy = np.clip(a + rng.normal(0.0, 0.05, a.shape), -1.0, 1.0)
    good_states = np.concatenate([s, s])
    good_actions = np.concatenate([a, a_noisy])
    good_q = np.concatenate([q_good, 0.9 * q_good])

    away = a.copy()
    away[:, 0] = -np.sign(a[:, 0] + 1e-9) * rng.uniform(0.6, 1.0, len(s))     # roll the wrong way
    away[:, 1] = rng.uniform(0.6, 1.0, len(s))                               # nose down
    away[:, 3] = rng.uniform(-1.0, -0.5, len(s))                             # engine idle
    wild = rng.choice([-1.0, 1.0], a.shape) * rng.uniform(0.7, 1.0, a.shape)
    bad_states = np.concatenate([s, s])
    bad_actions = np.concatenate([away, wild])
    q_bad = -Q_BAD * (0.5 + 0.5 * closeness)
    bad_q = np.concatenate([q_bad, 0.8 * q_bad])
    return {
        "good_states": good_states, "good_actions": good_actions, "good_q": good_q,
        "bad_states": bad_states, "bad_actions": bad_actions, "bad_q": bad_q,
    }
