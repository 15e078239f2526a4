"""Heuristic for QuadX-Waypoints-v4. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "QuadX-Waypoints-v4"
OBS_DIM = 27
ACT_DIM = 4

# PyFlyt QuadX (flight mode 0). obs[0:3] = body angular rates, obs[3:7] = attitude quaternion (x, y, z, w),
# obs[7:10] = linear velocity in the BODY frame, obs[10:13] = position (world), obs[13:17] = previous action,
# obs[17:21] = motor states, obs[21:24] / obs[24:27] = the next two waypoints relative to the drone, in the BODY
# frame (flattened with FlattenWaypointEnv(context_length=2); zeros once none is left). action = (roll rate, pitch rate, yaw rate) in [-pi, pi] rad/s and thrust in
# [0, 0.8]; about 0.32 hovers. Positive pitch accelerates towards +x, positive roll towards -y.
# Reward per step = -0.1 + 3 * progress towards the next waypoint + 0.1 / distance - 0.01 yaw_rate^2, +100 per
# waypoint reached (within 0.2 m; 4 waypoints up to 4.5 m away), -100 on a crash or leaving the 5 m dome; 300 steps.
# Controller: cascaded PD - error to the next waypoint -> desired tilt -> body rates; altitude PD on thrust.
T_HOVER = 0.32
KP_XY, KD_XY, MAX_TILT = 0.5, 0.6, 0.35
KP_Z, KD_Z = 0.25, 0.3
K_ATT, K_YAW = 4.0, 2.0
RATE_MAX, THRUST_MAX = np.pi, 0.8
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


def _fly_to(s, target):
    """Rate-and-thrust command that flies each state's drone towards target (N, 3) and holds it there."""
    q = s[:, 3:7] / (np.linalg.norm(s[:, 3:7], axis=1, keepdims=True) + 1e-9)
    rot = _rotation(q)
    vel = np.einsum("nij,nj->ni", rot, s[:, 7:10])          # world-frame velocity
    err = target - s[:, 10:13]
    roll, pitch, yaw = _euler(q)
    ax = KP_XY * err[:, 0] - KD_XY * vel[:, 0]
    ay = KP_XY * err[:, 1] - KD_XY * vel[:, 1]
    c, sn = np.cos(yaw), np.sin(yaw)
    ax_h, ay_h = c * ax + sn * ay, -sn * ax + c * ay        # in the heading frame
    pitch_d = np.clip(ax_h, -MAX_TILT, MAX_TILT)
    roll_d = np.clip(-ay_h, -MAX_TILT, MAX_TILT)
    a = np.empty((len(s), 4))
    a[:, 0] = K_ATT * (roll_d - roll)
    a[:, 1] = K_ATT * (pitch_d - pitch)
    a[:, 2] = -K_YAW * yaw
    a[:, :3] = np.clip(a[:, :3], -RATE_MAX, RATE_MAX)
    tilt = np.clip(np.cos(roll) * np.cos(pitch), 0.5, 1.0)
    a[:, 3] = np.clip((T_HOVER + KP_Z * err[:, 2] - KD_Z * vel[:, 2]) / tilt, 0.0, THRUST_MAX)
    return a


def _next_waypoint(s):
    """World position of the next waypoint (hold position when none is left)."""
    q = s[:, 3:7] / (np.linalg.norm(s[:, 3:7], axis=1, keepdims=True) + 1e-9)
    delta = np.einsum("nij,nj->ni", _rotation(q), s[:, 21:24])
    return s[:, 10:13] + delta


def _controller(s):
    return _fly_to(s, _next_waypoint(s))


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: the waypoint autopilot's command (and small perturbations). Bad: cutting or maxing the thrust, wild
    body rates, or the autopilot's attitude correction reversed."""
    s = np.asarray(states, dtype=np.float64).reshape(-1, OBS_DIM)
    if len(s) > MAX_GIVEN:
        s = s[np.sort(rng.choice(len(s), MAX_GIVEN, replace=False))]
    a = _controller(s)
    dist = np.linalg.norm(s[:, 21:24], axis=1)
    closeness = np.clip(1.0 - dist / 5.0, 0.0, 1.0)
    q_good = Q_GOOD * (0.2 + 0.8 * closeness)

    a_noisy = a + np.concatenate([rng.normal(0.0, 0.1, (len(s), 3)), rng.normal(0.0, 0.01, (len(s), 1))], axis=1)
    a_noisy = np.clip(a_noisy, [-RATE_MAX] * 3 + [0.0], [RATE_MAX] * 3 + [THRUST_MAX])
    good_states = np.concatenate([s, s])
    good_actions = np.concatenate([a, a_noisy])
    good_q = np.concatenate([q_good, 0.9 * q_good])

    reversed_ = a.copy()
    reversed_[:, :3] = -np.sign(a[:, :3] + 1e-9) * rng.uniform(1.0, RATE_MAX, (len(s), 3))
    reversed_[:, 3] = np.where(rng.random(len(s)) < 0.5, rng.uniform(0.0, 0.1, len(s)), rng.uniform(0.6, 0.8, len(s)))
    wild = np.concatenate([rng.choice([-1.0, 1.0], (len(s), 3)) * rng.uniform(2.0, RATE_MAX, (len(s), 3)),
                           rng.uniform(0.0, THRUST_MAX, (len(s), 1))], axis=1)
    bad_states = np.concatenate([s, s])
    bad_actions = np.concatenate([reversed_, wild])
    q_bad = -Q_BAD * (0.5 + 0.5 * closeness)
    bad_q = np.concatenate([q_bad, 0.8 * q_bad])
    return {
        "good_states": good_states, "good_actions": good_actions, "good_q": good_q,
        "bad_states": bad_states, "bad_actions": bad_actions, "bad_q": bad_q,
    }
