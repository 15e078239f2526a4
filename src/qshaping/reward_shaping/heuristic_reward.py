"""Reward shaping with the heuristic's knowledge: the baseline Q-shaping is compared against for unbiasedness.

Q-shaping uses a heuristic set (good triples ``(s, a, Q > 0)``, bad triples ``(s, a, Q <= 0)``) once, to shape the
critic and the actor early in the run; afterwards plain TD3 learns from the true reward, so a wrong heuristic
costs time but cannot move the optimum (the paper's "unbiased optimality"). This module turns *the same triples*
into a reward bonus instead, paid at every step of the whole run, which is how LLM reward-shaping methods
(T2R, Eureka) inject knowledge. The paper argues that this biases the optimum; this is the baseline that
tests it.

The translation (fair: the same triples, nothing added, nothing left out)
-------------------------------------------------------------------------
The heuristic says "at (s_i, a_i) the action value is Q_i". Between triples, and in particular at the
(state, action) the agent actually takes, it says nothing, so we interpolate:

* **Estimate** ``Q_hat(s, a)``: a kernel-weighted average over the ``k`` nearest triples (good and bad pooled,
  every triple weighted alike) in a joint, unit-free (state, action) space: each state component divided by its
  standard deviation over the triples' states ("its spread"), each action component mapped from the native
  range ``[low, high]`` to ``[-1, 1]`` (the agent's action units, those Q-shaping's policy loss uses). With
  ``d_i`` the distance to neighbour ``i`` in that space and ``h`` the bandwidth (the median distance of a
  triple to its ``k``-th nearest other triple, i.e. the typical neighbourhood size of the set itself)::

      w_i   = exp(-d_i^2 / (2 h^2))
      Q_hat = sum_i w_i Q_i / (w_0 + sum_i w_i),     w_0 = exp(-support^2 / 2)

  ``w_0`` is a weak prior at Q = 0 ("the heuristic says nothing here"): close to the set (``d << support *
  h``) it is negligible and ``Q_hat`` is the local average of the heuristic's values; far from every triple
  (a lone triple at ``support`` bandwidths counts half) the bonus fades to 0 instead of extrapolating.
* **Per-step scale**: ``Q`` is a discounted return. A per-step bonus ``b`` received forever is worth
  ``b / (1 - gamma)``, so the per-step reward whose value is the heuristic's ``Q`` is ``(1 - gamma) Q``::

      r_shaped(s, a, s') = r(s, a, s') + weight * (1 - gamma) * Q_hat(s, a)

  With ``weight = 1`` an agent that keeps taking the heuristic's "good" actions collects shaped value about
  equal to the heuristic's Q on top of the true return: the heuristic's claims enter at the magnitude the
  heuristic itself gave them, neither amplified nor damped (``weight`` scales that).

Why this biases the optimum
---------------------------
Reward shaping preserves the optimal policy when the bonus is potential-based, ``F = gamma Phi(s') - Phi(s)``
(Ng, Harada & Russell 1999). Ours depends on the action (it is an action-value, not a state potential) and is
paid for the whole run, so the shaped MDP has its own optimal policy: wherever the bonus differs between
actions by more than their true value gap, the shaped optimum takes the heuristic's preferred action. With a
correct heuristic that may be harmless; with a wrong one (``corrupt:flip``, ``corrupt:random``) it is exactly
the bias the paper says Q-shaping avoids. Nothing here tries to make it potential-based: that would be a
different method, and not the one the paper argues against.

Evaluation must use the true reward: the wrapper passes ``info["true_reward"]``, and
:func:`create_reward_shaped_run` / :func:`resume_reward_shaped_run` give the Trainer the *unshaped* task as its
``eval_task`` (its evaluation envs would otherwise be shaped too). Training-episode returns in ``metrics.csv``
(``train_return_mean``) are shaped returns.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Sequence, Union

import gymnasium as gym
import numpy as np
from scipy.spatial import cKDTree

from qshaping.config import RunConfig
from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.fileio import atomic_write_text
from qshaping.program import PROGRAM
from qshaping.run import Hook, RunError, Trainer
from qshaping.tasks import Task, get_task

SHAPED_SUFFIX = "+rs"
RS_DIR = "reward_shaping"  # <run>/reward_shaping/{spec.json, set.npz, set.npz.json, program.py, relabel<i>.npz}
SPEC_FILE = "spec.json"
SET_FILE = "set.npz"
RELABEL_SET = "relabel{}.npz"  # the set of the i-th relabelling (reward_shaping.relabel_at), its step in provenance


# ---------------------------------------------------------------------------------------------- the estimate
class HeuristicQEstimator:
    """``Q_hat(s, a)`` from heuristic sets: kernel-weighted k-nearest-neighbour average (module docstring).

    Args:
        hs: the heuristic set, or several sets pooled (good and bad triples are pooled; actions in native units).
        action_low, action_high: the task's native action bounds (actions are mapped to [-1, 1]).
        k: neighbours per query (at most the number of triples).
        support: distance, in bandwidths, at which a lone triple's estimate is halved by the Q = 0 prior.
        max_triples: triples kept (a seeded uniform subsample beyond that; the KD-tree is fast either way).
        seed: seed of that subsample.

    :meth:`fit` rebuilds the estimate in place from other sets (every env that shares the estimator sees it).
    """

    def __init__(self, hs: Union[HeuristicSet, Sequence[HeuristicSet]], action_low: Sequence[float],
                 action_high: Sequence[float], k: int = 8, support: float = 3.0, max_triples: int = 50_000,
                 seed: int = 0) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        if not (np.isfinite(support) and support > 0):
            raise ValueError(f"support must be finite and > 0, got {support}")
        self.low = np.asarray(action_low, np.float64).reshape(-1)
        self.high = np.asarray(action_high, np.float64).reshape(-1)
        self.k_asked, self.max_triples, self.seed = int(k), int(max_triples), int(seed)
        self.prior_weight = float(np.exp(-0.5 * support ** 2))
        self.fit(hs)

    def fit(self, hs: Union[HeuristicSet, Sequence[HeuristicSet]]) -> None:
        """(Re)build the estimate from ``hs`` (one set or several, pooled): scales, KD-tree and bandwidth."""
        sets = [hs] if isinstance(hs, HeuristicSet) else list(hs)
        states = np.concatenate([x for h in sets for x in (h.good_states, h.bad_states)]).astype(np.float64)
        actions = np.concatenate([x for h in sets for x in (h.good_actions, h.bad_actions)]).astype(np.float64)
        q = np.concatenate([x for h in sets for x in (h.good_q, h.bad_q)]).astype(np.float64)
        if len(q) == 0:
            raise ValueError("the heuristic set holds no triples")
        if len(q) > self.max_triples:
            keep = np.sort(np.random.default_rng(self.seed).choice(len(q), self.max_triples, replace=False))
            states, actions, q = states[keep], actions[keep], q[keep]
        if self.low.shape != (actions.shape[1],) or not np.all(self.high > self.low):
            raise ValueError(f"action bounds {self.low}, {self.high} do not fit actions of shape {actions.shape}")
        self.state_mean = states.mean(axis=0)
        spread = states.std(axis=0)
        self.state_scale = np.where(spread > 1e-8, spread, 1.0)  # constant components: left in their units
        self.q = q
        self.k = int(min(self.k_asked, len(q)))
        points = self._embed(states, actions)
        self.tree = cKDTree(points)
        # Bandwidth: median distance from a triple to its k-th nearest *other* triple (self is neighbour 0).
        probe = points if len(points) <= 5_000 else points[np.random.default_rng(self.seed + 1).choice(
            len(points), 5_000, replace=False)]
        kk = min(self.k + 1, len(points))
        d, _ = self.tree.query(probe, k=kk)
        d = d.reshape(len(probe), kk)[:, -1]
        self.bandwidth = float(max(np.median(d), 1e-6))

    @property
    def n_triples(self) -> int:
        """Triples the estimate is built on."""
        return int(len(self.q))

    def _embed(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        s = (np.asarray(states, np.float64) - self.state_mean) / self.state_scale
        a = np.clip(np.asarray(actions, np.float64), self.low, self.high)
        a = 2.0 * (a - self.low) / (self.high - self.low) - 1.0
        return np.concatenate([s, a], axis=1)

    def __call__(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``Q_hat`` for a batch: states ``(N, obs_dim)``, native actions ``(N, act_dim)`` -> ``(N,)``."""
        states = np.atleast_2d(np.asarray(states, np.float64))
        actions = np.atleast_2d(np.asarray(actions, np.float64))
        d, idx = self.tree.query(self._embed(states, actions), k=self.k)
        d, idx = d.reshape(len(states), self.k), idx.reshape(len(states), self.k)
        w = np.exp(-0.5 * (d / self.bandwidth) ** 2)
        return (w * self.q[idx]).sum(axis=1) / (self.prior_weight + w.sum(axis=1))


# ------------------------------------------------------------------------------------------------ the wrapper
class HeuristicRewardWrapper(gym.Wrapper):
    """Adds ``weight * (1 - gamma) * Q_hat(s, a)`` to every step's reward (``s``: the observation acted on).

    Observations, ``terminated`` and ``truncated`` pass through unchanged; ``info`` gains ``true_reward``
    (the env's own reward) and ``heuristic_bonus``. ``hs`` may be a :class:`HeuristicSet` (an estimator is
    built with ``estimator_kwargs``) or a prebuilt :class:`HeuristicQEstimator` (shared between envs).
    """

    def __init__(self, env: gym.Env, hs: Union[HeuristicSet, HeuristicQEstimator], weight: float,
                 gamma: float = 0.99, **estimator_kwargs: Any) -> None:
        super().__init__(env)
        if not np.isfinite(weight):
            raise ValueError(f"weight must be finite, got {weight}")
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {gamma}")
        if isinstance(hs, HeuristicQEstimator):
            if estimator_kwargs:
                raise TypeError("estimator options apply only when hs is a HeuristicSet")
            self.estimator = hs
        else:
            space = env.action_space
            self.estimator = HeuristicQEstimator(hs, space.low, space.high, **estimator_kwargs)
        self.weight, self.gamma = float(weight), float(gamma)
        self.scale = self.weight * (1.0 - self.gamma)
        self._obs: Optional[np.ndarray] = None

    def bonus(self, obs: np.ndarray, action: np.ndarray) -> float:
        """The shaping bonus for acting ``action`` (native units) in ``obs``."""
        a = np.asarray(action, np.float64).reshape(1, -1)
        return float(self.scale * self.estimator(np.asarray(obs, np.float64).reshape(1, -1), a)[0])

    def reset(self, **kwargs: Any):
        """Reset the env and remember the first observation."""
        obs, info = self.env.reset(**kwargs)
        self._obs = np.array(obs, copy=True)
        return obs, info

    def step(self, action: Any):
        """Step the env; the reward gains the bonus of (previous observation, ``action``)."""
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        bonus = self.bonus(self._obs, action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._obs = np.array(obs, copy=True)
        info = dict(info)
        info["true_reward"] = float(reward)
        info["heuristic_bonus"] = bonus
        return obs, float(reward) + bonus, terminated, truncated, info


@dataclass(frozen=True)
class ShapedEnvMaker:
    """The shaped task's env maker: the base task's env in a :class:`HeuristicRewardWrapper`; every env it makes
    shares ``estimator`` (so refitting it, as ``reward_shaping.relabel_at`` does, reaches them all)."""

    base_maker: Callable[[], gym.Env]
    estimator: HeuristicQEstimator
    weight: float
    gamma: float

    def __call__(self) -> gym.Env:
        return HeuristicRewardWrapper(self.base_maker(), self.estimator, self.weight, self.gamma)


def reward_shaped_task(task: Task, hs: Union[HeuristicSet, Sequence[HeuristicSet]], weight: float,
                       gamma: float = 0.99, k: int = 8, support: float = 3.0) -> Task:
    """``task`` whose envs pay the heuristic bonus (id ``task.id + "+rs"``; one estimator shared by all envs,
    ``task.maker.estimator``).

    Train on it with ``Trainer.create(cfg, run_dir, task=shaped, eval_task=task)`` (or
    :func:`create_reward_shaped_run`); without ``eval_task`` the evaluation returns would be shaped too.
    """
    low, high = task.action_bounds()
    estimator = HeuristicQEstimator(hs, low, high, k=k, support=support)
    maker = ShapedEnvMaker(task.maker, estimator, float(weight), float(gamma))
    return dataclasses.replace(task, id=task.id + SHAPED_SUFFIX, maker=maker,
                               summary=task.summary.rstrip() + f"\n(Reward shaped by a heuristic set: bonus "
                               f"{weight:g} * (1 - {gamma:g}) * Q_hat(s, a) added to every step.)",
                               tags=tuple(task.tags) + ("reward-shaped",))


# --------------------------------------------------------------------------------------- run folder and trainer
@dataclass(frozen=True)
class RewardShapingSpec:
    """What a reward-shaped run needs to rebuild its task: stored as ``<run>/reward_shaping/spec.json``."""

    base_task: str
    weight: float
    gamma: float = 0.99
    k: int = 8
    support: float = 3.0
    source: str = ""  # where the heuristic set came from (provider spec), for the record


def write_reward_shaping(run_dir: Path, spec: RewardShapingSpec, hs: HeuristicSet,
                         program: Optional[str] = None) -> None:
    """Store the spec, the heuristic set (and the program that made it) in ``run_dir/reward_shaping``."""
    d = Path(run_dir) / RS_DIR
    d.mkdir(parents=True, exist_ok=True)
    hs.save(d / SET_FILE)
    if program is not None:
        atomic_write_text(d / PROGRAM, program)
    atomic_write_text(d / SPEC_FILE, json.dumps(dataclasses.asdict(spec), indent=2) + "\n")


def read_reward_shaping(run_dir: Path) -> tuple[RewardShapingSpec, HeuristicSet]:
    """The spec and heuristic set stored by :func:`write_reward_shaping` (raises :class:`RunError` if absent)."""
    d = Path(run_dir) / RS_DIR
    if not (d / SPEC_FILE).exists() or not (d / SET_FILE).exists():
        raise RunError(f"{run_dir} is not a reward-shaped run (no {RS_DIR}/{SPEC_FILE} and {RS_DIR}/{SET_FILE})")
    spec = RewardShapingSpec(**json.loads((d / SPEC_FILE).read_text()))
    return spec, HeuristicSet.load(d / SET_FILE)


def relabel_set_path(run_dir: Path, i: int) -> Path:
    """Where the set of the ``i``-th relabelling (1, 2, ...) is stored."""
    return Path(run_dir) / RS_DIR / RELABEL_SET.format(i)


def sets_until(run_dir: Path, step: int) -> list[HeuristicSet]:
    """The sets the bonus of a reward-shaped run is fit on at per-agent step ``step``: the first set and every
    relabelling's set made at or before ``step`` (a relabelling runs before the members act at its step)."""
    sets = [read_reward_shaping(run_dir)[1]]
    i = 1
    while relabel_set_path(run_dir, i).exists():
        hs = HeuristicSet.load(relabel_set_path(run_dir, i))
        if int(hs.provenance["step"]) <= step:
            sets.append(hs)
        i += 1
    return sets


def shaped_task_from_run(run_dir: Path, step: int = 0) -> tuple[Task, Task]:
    """(shaped task, true task) of a reward-shaped run folder, its bonus fit on :func:`sets_until` ``step``."""
    spec, _ = read_reward_shaping(run_dir)
    base = get_task(spec.base_task)
    shaped = reward_shaped_task(base, sets_until(run_dir, step), spec.weight, spec.gamma, spec.k, spec.support)
    return shaped, base


def create_reward_shaped_run(cfg: RunConfig, run_dir: Path, spec: RewardShapingSpec, hs: HeuristicSet,
                             hooks: Sequence[Hook] = (), program: Optional[str] = None,
                             argv: Optional[Sequence[str]] = None) -> Trainer:
    """A new run that trains on ``spec.base_task`` shaped by ``hs`` and evaluates on the true task.

    The spec and set are stored in ``run_dir`` first (so :func:`resume_reward_shaped_run` can rebuild the same
    shaped task from the folder alone), and ``cfg.task`` becomes the shaped id (``<base>+rs``): a plain
    ``Trainer.resume`` without ``task=`` then fails loudly (unknown task) instead of quietly continuing on
    unshaped rewards.
    """
    if (Path(run_dir) / "config.json").exists():
        raise RunError(f"{run_dir} already holds a run; resume it with resume_reward_shaped_run")
    base = get_task(spec.base_task)
    write_reward_shaping(run_dir, spec, hs, program)
    shaped = reward_shaped_task(base, hs, spec.weight, spec.gamma, spec.k, spec.support)
    cfg = dataclasses.replace(cfg, task=shaped.id)
    return Trainer.create(cfg, run_dir, hooks, task=shaped, argv=argv, eval_task=base)


def resume_reward_shaped_run(run_dir: Path, hooks_for: Callable[[RunConfig], Sequence[Hook]] = lambda cfg: (),
                             steps: Optional[int] = None, device: Optional[str] = None) -> Trainer:
    """Continue (or, with ``steps``, extend; with ``device``, move) a run made by :func:`create_reward_shaped_run`
    (shaped training, true-reward evaluation)."""
    shaped, base = shaped_task_from_run(run_dir)
    trainer = Trainer.resume(run_dir, hooks_for, task=shaped, eval_task=base, steps=steps, device=device)
    shaped.maker.estimator.fit(sets_until(run_dir, trainer.t))  # the bonus as it was at the checkpoint
    return trainer
