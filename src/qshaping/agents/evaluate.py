"""Deterministic evaluation of every member on its own eval env, with fixed episode seeds.

Eval episode ``k`` of every evaluation starts from ``reset(seed=eval_seed + k)`` for every member, so members
and evaluations are compared on the same starts, and evaluation never touches training envs or streams.
Success (where the task has a success key) counts an episode as solved if ``info[key]`` was true at any step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import gymnasium as gym
import numpy as np

from qshaping.agents.td3 import ActionScaler


@dataclass(frozen=True)
class EvalResult:
    """Per-member evaluation statistics (arrays of length P)."""

    return_mean: np.ndarray
    return_std: np.ndarray
    success_rate: Optional[np.ndarray]
    length_mean: np.ndarray
    env_steps: int  # eval env steps spent, all members together


def evaluate_members(act: Callable[[np.ndarray], np.ndarray], envs: Sequence[gym.Env], scaler: ActionScaler,
                     episodes: int, seed: int, success_key: Optional[str] = None) -> EvalResult:
    """Run ``episodes`` deterministic episodes per member, members in lockstep.

    ``act`` maps one observation per member (P, obs_dim) to [-1, 1] actions (P, act_dim).
    """
    P = len(envs)
    returns = np.zeros((P, episodes))
    lengths = np.zeros((P, episodes))
    success = np.zeros((P, episodes), bool)
    steps = 0
    for k in range(episodes):
        obs = np.stack([np.asarray(env.reset(seed=seed + k)[0], np.float32) for env in envs])
        alive = np.ones(P, bool)
        while alive.any():
            actions = act(obs)
            for p in np.flatnonzero(alive):
                o2, r, term, trunc, info = envs[p].step(scaler.to_native(actions[p]))
                steps += 1
                returns[p, k] += float(r)
                lengths[p, k] += 1
                if success_key is not None and info.get(success_key, False):
                    success[p, k] = True
                obs[p] = o2
                if term or trunc:
                    alive[p] = False
    return EvalResult(return_mean=returns.mean(axis=1), return_std=returns.std(axis=1),
                      success_rate=success.mean(axis=1) if success_key is not None else None,
                      length_mean=lengths.mean(axis=1), env_steps=steps)
