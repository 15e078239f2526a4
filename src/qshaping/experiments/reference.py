"""Reference lines for reports: MetaWorld's own scripted expert policies, evaluated by our protocol.

MetaWorld ships a hand-written controller per task (``metaworld.policies.Sawyer<Task>V3Policy``). Evaluating
it with :func:`qshaping.agents.evaluate.evaluate_members` (the same deterministic episodes on the same fixed
seeds as every run's evaluation) gives the return and success rate a scripted controller reaches, so a
learning curve can be read against it. Nothing here trains; the policies are MetaWorld's, not ours.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Optional

import numpy as np

from qshaping.agents.evaluate import evaluate_members
from qshaping.agents.td3 import ActionScaler
from qshaping.config import EvalConfig
from qshaping.tasks import Task, TaskError, get_task


@dataclass(frozen=True)
class Reference:
    """One reference line: the scripted expert's mean (and std) eval return and success rate on a task."""

    task: str
    policy: str
    return_mean: float
    return_std: float
    success_rate: Optional[float]
    episodes: int


def expert_policy_name(task: Task) -> str:
    """``door-close`` -> ``SawyerDoorCloseV3Policy`` (MetaWorld's naming)."""
    return "Sawyer" + "".join(w.capitalize() for w in task.id.split("-")) + "V3Policy"


def expert_reference(task_id: str, ev: EvalConfig = EvalConfig()) -> Reference:
    """Evaluate MetaWorld's scripted expert on ``task_id`` with the run protocol ``ev`` (episodes, seeds)."""
    task = get_task(task_id)
    if task.suite != "metaworld":
        raise TaskError(f"{task_id} is not a MetaWorld task: scripted experts exist for MetaWorld only")
    name = expert_policy_name(task)
    policy = getattr(importlib.import_module("metaworld.policies"), name)()
    env = task.make()
    try:
        scaler = ActionScaler(env.action_space.low, env.action_space.high)

        def act(obs: np.ndarray) -> np.ndarray:
            return np.clip(np.stack([scaler.to_unit(policy.get_action(o)) for o in obs]), -1.0, 1.0)

        res = evaluate_members(act, [env], scaler, ev.episodes, ev.seed, task.success_key)
    finally:
        env.close()
    return Reference(task=task.id, policy=f"metaworld.policies.{name}", return_mean=float(res.return_mean[0]),
                     return_std=float(res.return_std[0]),
                     success_rate=None if res.success_rate is None else float(res.success_rate[0]),
                     episodes=ev.episodes)
