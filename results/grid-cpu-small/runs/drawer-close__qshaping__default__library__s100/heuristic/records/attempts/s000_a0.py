"""Heuristic for drawer-close. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "drawer-close"
OBS_DIM = 39
ACT_DIM = 4

# MetaWorld v3 (Sawyer arm). obs[0:3] = hand xyz, obs[3] = gripper opening, obs[4:7] = the drawer handle xyz,
# obs[7:11] = its quaternion, obs[11:18] = unused padding, obs[18:36] = the previous frame's obs[0:18],
# obs[36:39] = goal xyz. action = (dx, dy, dz) hand displacement (x100 = cm, about 4 mm per step at full scale)
# and the gripper (+1 closes, -1 opens), all in [-1, 1]. Reward 0..10 per step, 500 steps, info["success"].
# Plan: get in front of the handle (y - 0.05) at its height, approaching from above, then push along +y to the goal.
GAIN = 12.0          # action per metre of position error (saturates beyond 1 / GAIN)
Q_GOOD = 300.0
Q_BAD = 150.0
MAX_GIVEN = 1500


def _waypoint(s):
    """Where the hand should go next and how the gripper should be, for each state (vectorised)."""
    hand, obj, goal = s[:, 0:3], s[:, 4:7], s[:, 36:39]
    front = obj + np.array([0.0, -0.05, 0.0])
    near = np.linalg.norm((hand - front)[:, :2], axis=1) < 0.03
    target = front.copy()
    target[:, 2] = np.where(near, obj[:, 2], np.maximum(hand[:, 2], obj[:, 2] + 0.1))
    push = near & (np.absolute(hand[:, 2] - obj[:, 2]) < 0.03)
    target[:, 1] = np.where(push, goal[:, 1] + 0.05, target[:, 1])
    grip = np.ones(len(s))
    return target, grip


def _controller(s):
    target, grip = _waypoint(s)
    a = np.empty((len(s), 4))
    a[:, :3] = np.clip(GAIN * (target - s[:, 0:3]), -1.0, 1.0)
    a[:, 3] = grip
    return a


def _progress(s):
    """0..1: how far the task has come (object near its goal) and how close the hand is to where it must be."""
    d = np.linalg.norm(s[:, 0:3] - s[:, 4:7], axis=1)
    return 0.5 * np.clip(1.0 - d / 0.4, 0.0, 1.0) + 0.5 * np.clip(1.0 - np.absolute(s[:, 5] - s[:, 37]) / 0.2, 0.0, 1.0)


def _synthesise(s, n, rng):
    """Copies of given states with the hand moved somewhere between its start, the object and the goal."""
    base = s[rng.integers(0, len(s), n)].copy()
    hand0, obj, goal = base[:, 0:3], base[:, 4:7], base[:, 36:39]
    lo = np.minimum(np.minimum(hand0, obj), goal) - 0.05
    hi = np.maximum(np.maximum(hand0, obj), goal) + 0.05
    hand = rng.uniform(lo, hi)
    hand[:, 2] = np.clip(hand[:, 2], 0.05, 0.3)
    base[:, 0:3] = hand
    base[:, 18:21] = hand
    return base


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: the scripted waypoint action (and small perturbations). Bad: moving the hand away from the
    waypoint (the opposite direction), or a random direction with the wrong gripper."""
    states = np.asarray(states, dtype=np.float64).reshape(-1, OBS_DIM)
    if len(states) > MAX_GIVEN:
        states = states[np.sort(rng.choice(len(states), MAX_GIVEN, replace=False))]
    s = np.concatenate([states, _synthesise(states, min(len(states), 500), rng)])
    a = _controller(s)
    prog = _progress(s)
    q_good = Q_GOOD * (0.2 + 0.8 * prog)

    a_noisy = a.copy()
    a_noisy[:, :3] = np.clip(a[:, :3] + rng.normal(0.0, 0.15, (len(s), 3)), -1.0, 1.0)
    good_states = np.concatenate([s, s])
    good_actions = np.concatenate([a, a_noisy])
    good_q = np.concatenate([q_good, 0.9 * q_good])

    away = a.copy()
    # the bad actions avoid the closing direction itself (towards the goal along y): almost any push
    # towards +y closes this drawer, so "away from the waypoint" alone would not be bad here
    direction = np.zeros((len(s), 3))
    direction[:, 1] = np.sign(s[:, 37] - s[:, 5] + 1e-9)
    away[:, :3] = np.clip(-direction * rng.uniform(0.5, 1.0, (len(s), 1)), -1.0, 1.0)
    wild = np.empty_like(a)
    wild[:, :3] = rng.uniform(-1.0, 1.0, (len(s), 3))
    same = np.sum(wild[:, :3] * direction, axis=1, keepdims=True)
    wild[:, :3] = np.clip(wild[:, :3] - np.maximum(same, 0.0) * direction * 1.5, -1.0, 1.0)   # never towards it
    wild[:, 3] = -a[:, 3]
    bad_states = np.concatenate([s, s])
    bad_actions = np.concatenate([away, wild])
    q_bad = -Q_BAD * (0.3 + 0.7 * (1.0 - prog))
    bad_q = np.concatenate([q_bad, 0.8 * q_bad])
    return {
        "good_states": good_states, "good_actions": good_actions, "good_q": good_q,
        "bad_states": bad_states, "bad_actions": bad_actions, "bad_q": bad_q,
    }
