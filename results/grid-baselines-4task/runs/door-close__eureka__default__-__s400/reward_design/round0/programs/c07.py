"""Reward for door-close. Provenance: written by the qshaping developers, not an LLM (2026-12-16), from the
task description: reach the handle, bring the handle to its closed position, a bonus once it is there."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "door-close"
OBS_DIM = 39
ACT_DIM = 4

# MetaWorld v3 (Sawyer arm): obs[0:3] hand xyz, obs[3] gripper opening, obs[4:7] door handle xyz, obs[7:11] its
# quaternion, obs[18:36] the previous frame, obs[36:39] the handle's goal (the closed position). Actions move the
# hand (about 1 cm per step at full scale) and open/close the gripper. Success: handle within 0.08 m of the goal.
REACH_SCALE = 0.15     # m: the reach term is exp(-1) this far from the handle (it starts 0.25-0.45 m away)
CLOSE_SCALE = 0.25     # m: the closing term is exp(-1) this far from the goal (the handle starts ~0.5 m away)
SUCCESS_RADIUS = 0.08  # m: the task's success test


def reward(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> tuple:
    """Reach (0..1) + 6 * closing (0..1) + 3 on success, from the state after the step: 0..10 like the task's."""
    hand, handle, goal = next_obs[:, 0:3], next_obs[:, 4:7], next_obs[:, 36:39]
    to_handle = np.linalg.norm(hand - handle, axis=1)
    to_goal = np.linalg.norm(handle - goal, axis=1)
    reach = np.exp(-to_handle / REACH_SCALE)
    closing = 6.0 * np.exp(-to_goal / CLOSE_SCALE)
    success = np.where(to_goal < SUCCESS_RADIUS, 3.0, 0.0)
    total = reach + closing + success
    return total, {"reach": reach, "closing": closing, "success": success}
