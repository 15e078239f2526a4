"""Reward shaping from heuristic triples: the biased alternative that Q-shaping is compared against.

See :mod:`qshaping.reward_shaping.heuristic_reward` for the bonus and why it is a fair translation.
"""

from qshaping.reward_shaping.heuristic_reward import (HeuristicQEstimator, HeuristicRewardWrapper, RewardShapingSpec,
                                                      create_reward_shaped_run, read_reward_shaping,
                                                      resume_reward_shaped_run, reward_shaped_task,
                                                      shaped_task_from_run, write_reward_shaping)

__all__ = ["HeuristicQEstimator", "HeuristicRewardWrapper", "RewardShapingSpec", "create_reward_shaped_run",
           "read_reward_shaping", "resume_reward_shaped_run", "reward_shaped_task", "shaped_task_from_run",
           "write_reward_shaping"]
