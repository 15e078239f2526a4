"""Heuristic for QuadX-Hover-v4. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "QuadX-Hover-v4"
OBS_DIM = 21
ACT_DIM = 4

# PyFlyt QuadX (flight mode 0). obs[0:3] = body angular rates, obs[3:7] = attitude quaternion (x, y, z, w),
# obs[7:10] = linear velocity in the BODY frame, obs[10:13] = position (world), obs[13:17] = previous action,
# obs[17:21] = motor states. action = (roll rate, pitch rate, yaw rate) in [-pi, pi] rad/s and thrust in
# [0, 0.8]; about 0.32 hovers. Positive pitch accelerates towards +x, positive roll towards -y.
# Reward per step = 1 - |pos - (0, 0, 1)| - |roll, pitch| - 0.01 yaw_rate^2, -100 on a crash; 400 steps.
# Controller: cascaded PD - position error -> desired tilt -> body rates; altitude PD on thrust.
T_HOVER = 0.32
KP_XY, KD_XY, MAX_TILT = 0.5, 0.6, 0.35
KP_Z, KD_Z = 0.25, 0.3
K_ATT, K_YAW = 4.0, 2.0
RATE_MAX, THRUST_MAX = np.pi, 0.8
TARGET = np.array([0.0, 0.0, 1.0])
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


def _controller(s):
    return _fly_to(s, np.broadcast_to(TARGET, (len(s), 3)))


def _synthesise(s, n, rng):
    """Copies of given states moved near the hover point: small tilt, rates and velocities."""
    base = s[rng.integers(0, len(s), n)].copy()
    roll, pitch, yaw = rng.normal(0.0, 0.15, n), rng.normal(0.0, 0.15, n), rng.normal(0.0, 0.3, n)
    cr, sr, cp, sp = np.cos(roll / 2), np.sin(roll / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    base[:, 3:7] = np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                             cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], axis=1)
    base[:, 0:3] = rng.normal(0.0, 0.3, (n, 3))
    base[:, 7:10] = rng.normal(0.0, 0.4, (n, 3))
    base[:, 10:13] = TARGET + rng.normal(0.0, 0.4, (n, 3))
    return base


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: the hover autopilot's command (and small perturbations). Bad: cutting or maxing the thrust, wild
    body rates, or the autopilot's attitude correction reversed."""
    s = np.asarray(states, dtype=np.float64).reshape(-1, OBS_DIM)
    if len(s) > MAX_GIVEN:
        s = s[np.sort(rng.choice(len(s), MAX_GIVEN, replace=False))]
    s = np.concatenate([s, _synthesise(s, min(len(s), 1000), rng)])
    a = _controller(s)
    dist = np.linalg.norm(s[:, 10:13] - TARGET, axis=1)
    closeness = np.clip(1.0 - dist / 3.0, 0.0, 1.0)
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
