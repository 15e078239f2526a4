"""What a task is: everything the agent, the heuristic prompt and the experiments need to know about one env.

A :class:`Task` is plain data plus a maker. The env it makes has a float32 ``Box`` observation space and a
``Box`` action space in the task's *native* units (the agent rescales its [-1, 1] actions itself, and heuristic
programs speak native units, the ones the task description and configuration file use). Every episode is
started with ``env.reset(seed=...)`` and is then fully determined by that seed and the actions taken: run
folders resume mid-episode by replaying the actions (see ``qshaping.agents.envs``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import gymnasium as gym
import numpy as np


class TaskError(ValueError):
    """An unknown task id, or a task that cannot be built here."""


@dataclass(frozen=True)
class Task:
    """One supported task.

    Attributes:
        id: the name users type (``Pendulum-v1``, ``door-close``, ``QuadX-Hover-v4``, ``gym:ID``).
        suite: ``gymnasium``, ``metaworld`` or ``pyflyt``.
        maker: builds one env (no arguments); seeding happens through ``reset(seed=...)``.
        obs_dim, act_dim: sizes of the (flattened) observation and action vectors.
        obs_descriptions: one plain-language line per observation index (``len == obs_dim``).
        act_descriptions: one line per action component (``len == act_dim``), with its native range.
        summary: the task's goal, reward and episode end in plain language (the paper's "introduction").
        config_source: returns the text of the task's configuration file (MuJoCo XML, MetaWorld task source,
            PyFlyt env source), read from the installed package.
        success_key: ``info`` key that marks success (MetaWorld: ``"success"``), or None.
        default_steps: per-agent env step budget for experiments on this machine.
        q_scale: a plausible magnitude of discounted returns (gamma 0.99) on this task; heuristic Q values
            are expected within a few multiples of it.
        max_episode_steps: episode length limit (truncation).
        recipe: the name of the task family's defaults in ``qshaping.recipes`` (``classic`` or ``metaworld``).
    """

    id: str
    suite: str
    maker: Callable[[], gym.Env]
    obs_dim: int
    act_dim: int
    obs_descriptions: Sequence[str]
    act_descriptions: Sequence[str]
    summary: str
    config_source: Callable[[], str]
    success_key: Optional[str]
    default_steps: int
    q_scale: float
    max_episode_steps: int
    tags: Sequence[str] = field(default_factory=tuple)
    recipe: str = "classic"

    def make(self) -> gym.Env:
        """Build a fresh env; checks its spaces against the task's declared sizes."""
        env = self.maker()
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(obs_space, gym.spaces.Box) or obs_space.shape != (self.obs_dim,):
            raise TaskError(f"task {self.id}: observation space {obs_space} is not a Box of shape ({self.obs_dim},)")
        if not isinstance(act_space, gym.spaces.Box) or act_space.shape != (self.act_dim,):
            raise TaskError(f"task {self.id}: action space {act_space} is not a Box of shape ({self.act_dim},)")
        return env

    def description(self) -> str:
        """The task's plain-language introduction: summary, then every observation index and action component."""
        lines = [f"Task {self.id} ({self.suite}).", self.summary.strip(), "", f"Observation ({self.obs_dim} values):"]
        lines += [f"  obs[{i}]: {d}" for i, d in enumerate(self.obs_descriptions)]
        lines += ["", f"Action ({self.act_dim} values):"]
        lines += [f"  action[{i}]: {d}" for i, d in enumerate(self.act_descriptions)]
        return "\n".join(lines)

    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Native (low, high) action bounds, as float32 arrays."""
        env = self.make()
        try:
            return env.action_space.low.astype(np.float32), env.action_space.high.astype(np.float32)
        finally:
            env.close()
