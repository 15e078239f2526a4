"""Methods: a method is the plain TD3 loop of run.py plus its hooks, rebuilt from ``config.json`` alone.

- ``td3``: no hooks. ``ddpg``: the same loop on ``TD3Config.ddpg()`` (one critic, no smoothing, no delay).
  ``td3-ln``: TD3 with LayerNorm critics (``recipes.METHOD_TD3``).
- ``qshaping``: :class:`qshaping.algorithm.QShaping` (Algorithm 1's shaping, hold, anneal, trust check).
- ``reward-shaping``: TD3 on the task's reward plus the heuristic's bonus (``qshaping.reward_shaping.method``:
  its own task, built from the run folder; :class:`~qshaping.reward_shaping.method.Relabel` where
  ``reward_shaping.relabel_at`` names steps).
- ``sac``, ``ppo`` (stable-baselines3) and ``crossq`` (sbx): their own training loop on the same protocol
  (``qshaping.baselines.sb3.SB3Run``: the same run folder, evaluation and checkpoints).
- ``eureka``, ``text2reward``: :class:`qshaping.reward_design.method.RewardDesign` (rounds of candidate reward
  programs trained as one population, the best one, then the run's members on its reward).
- any method with ``cfg.selection``: :class:`qshaping.algorithm.Selection` (best ``keep`` of the population).
- ``cfg.experimental``'s variants, if any (``qshaping.experimental``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional, Sequence

from qshaping import experimental
from qshaping.algorithm import QShaping, Selection
from qshaping.config import RunConfig
from qshaping.baselines import sb3
from qshaping.reward_design.method import RD_DIR, RewardDesign, is_candidate_folder
from qshaping.reward_shaping import method as reward_shaping
from qshaping.run import Hook, RunError, Trainer

Run = "Trainer | sb3.SB3Run"  # what create_run / resume_run return: prepare(), train(), run_dir, cfg, t


def hooks_for(cfg: RunConfig) -> list[Hook]:
    """The hooks of a run, in the order the loop calls them."""
    hooks: list[Hook] = [QShaping(cfg.shaping)] if cfg.method == "qshaping" else []
    if cfg.reward_shaping is not None and cfg.reward_shaping.relabel_at:
        hooks.append(reward_shaping.Relabel(cfg.reward_shaping))
    if cfg.method in RunConfig.REWARD_DESIGN_METHODS:
        hooks.append(RewardDesign(cfg))
    if cfg.selection is not None:
        hooks.append(Selection(cfg.selection))
    return hooks + list(experimental.hooks_for(cfg.experimental))


def create_run(cfg: RunConfig, run_dir: Path, argv: Optional[Sequence[str]] = None) -> Run:
    """A new run of ``cfg``'s method in ``run_dir``."""
    if cfg.method in sb3.METHODS:
        if cfg.selection is not None:
            raise RunError(f"method {cfg.method!r} has no selection (SB3 trains its members one after another)")
        return sb3.SB3Run.create(cfg, run_dir, argv)
    if cfg.method == "reward-shaping":
        return reward_shaping.create_run(cfg, run_dir, hooks_for(cfg), argv=argv)
    return Trainer.create(cfg, run_dir, hooks_for(cfg), argv=argv)


def resume_run(run_dir: Path, steps: Optional[int] = None, device: Optional[str] = None) -> Run:
    """Continue (or, with ``steps``, extend) the run in ``run_dir``, whatever its method; ``device`` moves it
    to another device (``--device``)."""
    if is_candidate_folder(run_dir):
        raise RunError(f"{run_dir} is one round's candidate population inside a reward-design run; resume the "
                       f"run itself (the folder that holds {RD_DIR}/)")
    if (Path(run_dir) / sb3.PROGRESS).exists():
        return sb3.SB3Run.resume(run_dir, steps, device)
    if reward_shaping.is_reward_shaped(run_dir):
        return reward_shaping.resume_reward_shaped_run(run_dir, hooks_for, steps=steps, device=device)
    return Trainer.resume(run_dir, hooks_for, steps=steps, device=device)


def open_run(cfg: RunConfig, run_dir: Path, argv: Optional[Sequence[str]] = None) -> Run:
    """Resume the run in ``run_dir`` if there is one, else create it from ``cfg`` (with its method's hooks)."""
    if (Path(run_dir) / "config.json").exists():
        return resume_run(run_dir)
    return create_run(cfg, run_dir, argv=argv)


def event_log(run_dir: Path) -> list[dict[str, Any]]:
    """The phases a run went through (events.jsonl)."""
    path = Path(run_dir) / "events.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []
