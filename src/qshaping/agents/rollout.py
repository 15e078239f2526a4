"""Training envs of a population, one per member, stepped in lockstep, resumable mid-episode.

Every episode starts with ``reset(seed=s)`` where ``s`` comes from the member's ``env`` stream, and the envs
are deterministic given that seed and the actions. A checkpoint therefore stores, per member, the episode's
seed and the actions taken since; :meth:`MemberEnvs.load_state_dict` rebuilds the exact env state by
replaying them (at most one episode), and checks that it arrives at the stored observation.
"""

from __future__ import annotations

from typing import Sequence

import gymnasium as gym
import numpy as np

from qshaping.agents.td3 import ActionScaler


class ResumeMismatchError(RuntimeError):
    """Replaying an episode did not reproduce the checkpointed observation (the env is not deterministic)."""


class MemberEnvs:
    """``P`` training envs with their episode bookkeeping."""

    def __init__(self, envs: Sequence[gym.Env], seed_generators: Sequence[np.random.Generator],
                 scaler: ActionScaler) -> None:
        self.envs = list(envs)
        self.rngs = list(seed_generators)
        self.scaler = scaler
        P = len(self.envs)
        self.episode_seed = np.zeros(P, np.int64)
        self.episode_actions: list[list[np.ndarray]] = [[] for _ in range(P)]
        self.episode_return = np.zeros(P, np.float64)
        self.episode_length = np.zeros(P, np.int64)
        self.obs = np.stack([self._reset(p) for p in range(P)])
        self.finished: list[tuple[int, float, int]] = []  # (member, return, length) since last drain

    def _reset(self, p: int) -> np.ndarray:
        seed = int(self.rngs[p].integers(0, 2**31 - 1))
        self.episode_seed[p] = seed
        self.episode_actions[p] = []
        self.episode_return[p] = 0.0
        self.episode_length[p] = 0
        obs, _ = self.envs[p].reset(seed=seed)
        return np.asarray(obs, np.float32)

    def step(self, unit_actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every member with its [-1, 1] action. Returns (obs, rewards, next_obs, terminated).

        ``next_obs`` is the true successor (also at the end of an episode); ``self.obs`` already holds the
        first observation of the next episode where one ended.
        """
        P = len(self.envs)
        obs = self.obs.copy()
        next_obs = np.empty_like(obs)
        rewards = np.empty(P, np.float32)
        terminated = np.zeros(P, np.float32)
        for p, env in enumerate(self.envs):
            a = unit_actions[p].astype(np.float32)
            o2, r, term, trunc, _ = env.step(self.scaler.to_native(a))
            self.episode_actions[p].append(a)
            self.episode_return[p] += float(r)
            self.episode_length[p] += 1
            next_obs[p], rewards[p], terminated[p] = o2, r, float(term)
            if term or trunc:
                self.finished.append((p, float(self.episode_return[p]), int(self.episode_length[p])))
                self.obs[p] = self._reset(p)
            else:
                self.obs[p] = o2
        return obs, rewards, next_obs, terminated

    def drain_finished(self) -> list[tuple[int, float, int]]:
        """Episodes that ended since the last call: (member index, return, length)."""
        out, self.finished = self.finished, []
        return out

    def select(self, index: Sequence[int]) -> None:
        """Keep members ``index`` (the others' envs are closed)."""
        keep = set(index)
        for p, env in enumerate(self.envs):
            if p not in keep:
                env.close()
        self.envs = [self.envs[i] for i in index]
        self.rngs = [self.rngs[i] for i in index]
        self.episode_seed = self.episode_seed[list(index)]
        self.episode_actions = [self.episode_actions[i] for i in index]
        self.episode_return = self.episode_return[list(index)]
        self.episode_length = self.episode_length[list(index)]
        self.obs = self.obs[list(index)]
        self.finished = []

    def state_dict(self) -> dict:
        return {"episode_seed": self.episode_seed.tolist(),
                "episode_actions": [np.asarray(a, np.float32).reshape(-1, self.scaler.low.shape[0]).tolist()
                                    for a in self.episode_actions],
                "episode_return": self.episode_return.tolist(), "episode_length": self.episode_length.tolist(),
                "obs": self.obs.tolist(), "rngs": [g.bit_generator.state for g in self.rngs]}

    def load_state_dict(self, state: dict) -> None:
        """Rebuild each env's mid-episode state by replaying the episode's actions from its seed."""
        for p, env in enumerate(self.envs):
            seed = int(state["episode_seed"][p])
            obs, _ = env.reset(seed=seed)
            actions = [np.asarray(a, np.float32) for a in state["episode_actions"][p]]
            for a in actions:
                obs, _, _, _, _ = env.step(self.scaler.to_native(a))
            want = np.asarray(state["obs"][p], np.float32)
            if not np.array_equal(np.asarray(obs, np.float32), want):
                raise ResumeMismatchError(
                    f"member {p}: replaying {len(actions)} actions from seed {seed} did not reproduce the "
                    f"checkpointed observation; this env is not deterministic, so the run cannot resume exactly")
            self.episode_seed[p] = seed
            self.episode_actions[p] = actions
            self.rngs[p].bit_generator.state = state["rngs"][p]
        self.episode_return = np.asarray(state["episode_return"], np.float64)
        self.episode_length = np.asarray(state["episode_length"], np.int64)
        self.obs = np.asarray(state["obs"], np.float32)
        self.finished = []
