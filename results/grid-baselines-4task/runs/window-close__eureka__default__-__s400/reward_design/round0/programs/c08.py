"""Reward for window-close. Provenance: written by the qshaping developers, not an LLM (2026-12-16), from the
task description: reach the handle, slide it along -x to the goal's x, a bonus once it is there."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "window-close"
OBS_DIM = 39
ACT_DIM = 4

# MetaWorld v3 (Sawyer arm): obs[0:3] hand xyz, obs[3] gripper opening, obs[4:7] window handle xyz, obs[18:36]
# the previous frame, obs[36:39] the window's reference position, of which only x matters. The window starts
# open, its handle 0.2 m along +x of where it must go. Success: the handle's x within 0.05 m of the goal's x.
REACH_SCALE = 0.15     # m: the reach term is exp(-1) this far from the handle (it starts 0.3-0.45 m away)
TRAVEL = 0.25          # m: the progress term is 0 this far from the goal's x (the handle starts ~0.21 m away)
SUCCESS_RADIUS = 0.05  # m: the task's success test


def reward(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> tuple:
    """2 * reach (0..1) + 6 * sliding progress (0..1) + 2 on success, after the step: 0..10 like the task's."""
    hand, handle, goal = next_obs[:, 0:3], next_obs[:, 4:7], next_obs[:, 36:39]
    to_handle = np.linalg.norm(hand - handle, axis=1)
    gap_x = np.abs(handle[:, 0] - goal[:, 0])
    reach = 2.0 * np.exp(-to_handle / REACH_SCALE)
    progress = 6.0 * np.clip(1.0 - gap_x / TRAVEL, 0.0, 1.0)
    success = np.where(gap_x < SUCCESS_RADIUS, 2.0, 0.0)
    total = reach + progress + success
    return total, {"reach": reach, "progress": progress, "success": success}
