"""Heuristic for window-open. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "window-open"
OBS_DIM = 39
ACT_DIM = 4

# MetaWorld v3 (Sawyer arm). obs[0:3] = hand xyz, obs[3] = gripper opening, obs[4:7] = the window handle xyz,
# obs[7:11] = its quaternion, obs[11:18] = unused padding, obs[18:36] = the previous frame's obs[0:18],
# obs[36:39] = goal xyz. action = (dx, dy, dz) hand displacement (x100 = cm, about 4 mm per step at full scale)
# and the gripper (+1 closes, -1 opens), all in [-1, 1]. Reward 0..10 per step, 500 steps, info["success"].
# Plan: bring the hand level with the handle on its -x side (x - 0.05), then, once level with it and left of it, push along +x past the goal.
GAIN = 12.0          # action per metre of position error (saturates beyond 1 / GAIN)
Q_GOOD = 300.0
Q_BAD = 150.0
MAX_GIVEN = 1500


def _waypoint(s):
    """Where the hand should go next and how the gripper should be, for each state (vectorised)."""
    hand, obj, goal = s[:, 0:3], s[:, 4:7], s[:, 36:39]
    side = obj + np.array([-0.05, 0.0, 0.0])
    level = (np.absolute(hand[:, 1] - obj[:, 1]) < 0.02) & (np.absolute(hand[:, 2] - obj[:, 2]) < 0.02)
    push = level & (hand[:, 0] < obj[:, 0] - 0.01) & (hand[:, 0] > obj[:, 0] - 0.08)
    target = side.copy()
    target[:, 0] = np.where(push, goal[:, 0] + 0.05, side[:, 0])
    # go around the handle, not through it: stay in front of it (lower y) until on its -x side
    target[:, 1] = np.where(level | (hand[:, 0] < obj[:, 0] - 0.03), obj[:, 1], obj[:, 1] - 0.08)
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
    return 0.5 * np.clip(1.0 - d / 0.4, 0.0, 1.0) + 0.5 * np.clip(1.0 - np.absolute(s[:, 4] - s[:, 36]) / 0.25, 0.0, 1.0)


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
    direction = a[:, :3] / (np.linalg.norm(a[:, :3], axis=1, keepdims=True) + 1e-9)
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
