"""Q-shaping's phases on a population agent: Q-network shaping, policy-network shaping, annealed shaping.

Nothing here knows about tasks, LLMs or run folders: a phase receives the agent, the heuristic triples (raw
states, actions already in the agent's [-1, 1] units), a TD step to mix in, and per-member generators.
See ``qshaping.shaping.losses`` for the equations and docs/shaping.md for the choices and their evidence.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable, Optional, Sequence

import numpy as np
import torch

from qshaping.agents.td3 import PopulationTD3
from qshaping.config import ShapingConfig
from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.shaping.losses import filtered_pull_loss, policy_shaping_loss, q_shaping_loss


@dataclass(frozen=True)
class Triples:
    """Good and bad (s, a, Q) triples as float32 arrays, actions in [-1, 1] (shared by every member)."""

    good_s: np.ndarray
    good_a: np.ndarray
    good_q: np.ndarray
    bad_s: np.ndarray
    bad_a: np.ndarray
    bad_q: np.ndarray

    def union(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.concatenate([self.good_s, self.bad_s]), np.concatenate([self.good_a, self.bad_a]),
                np.concatenate([self.good_q, self.bad_q]))


def triples_from_set(hs: HeuristicSet, low: np.ndarray, high: np.ndarray) -> Triples:
    """A validated HeuristicSet (native actions) as Triples in the agent's [-1, 1] action units."""
    good_a, bad_a = hs.normalized_actions(low, high)
    return Triples(hs.good_states, good_a, hs.good_q, hs.bad_states, bad_a, hs.bad_q)


def _rows(n: int, batch: int, generators: Sequence[np.random.Generator]) -> np.ndarray:
    return np.stack([g.integers(0, n, size=batch) for g in generators])


def _batch(arrays: Sequence[np.ndarray], idx: np.ndarray) -> list[torch.Tensor]:
    return [torch.from_numpy(np.ascontiguousarray(a[idx])) for a in arrays]


class ShapingLosses:
    """Samples heuristic minibatches per member and evaluates Eq. 1 and Eq. 2 on them."""

    def __init__(self, agent: PopulationTD3, triples: Triples, cfg: ShapingConfig,
                 q_offset: Optional[np.ndarray] = None) -> None:
        """``q_offset`` (P, N): per-member baselines added to the heuristic Q (``advantage`` targets); computed
        from the current target networks when omitted."""
        self.agent, self.triples, self.cfg = agent, triples, cfg
        self.all_s, self.all_a, q = triples.union()
        self.q_offset = None
        if cfg.q_target == "advantage":
            self.q_offset = self.state_values(self.all_s) if q_offset is None else np.asarray(q_offset, np.float32)
        self.all_q = np.broadcast_to(q, (agent.n_members, len(q))).astype(np.float32)
        if self.q_offset is not None:
            self.all_q = self.all_q + self.q_offset

    @torch.no_grad()
    def state_values(self, states: np.ndarray) -> np.ndarray:
        """V(s) = min_i Q'_i(s, mu'(s)) of the target networks, per member: (P, N)."""
        s = torch.from_numpy(np.broadcast_to(states, (self.agent.n_members, *states.shape)).copy())
        a = self.agent.policy(s, target=True)
        return torch.stack(self.agent.q_values(s, a, target=True)).min(dim=0).values.numpy()

    def q_loss(self, generators: Sequence[np.random.Generator]) -> torch.Tensor:
        """Eq. 1 on one minibatch of good and bad triples per member: (P,)."""
        idx = _rows(len(self.all_s), self.cfg.batch_size, generators)
        s, a = _batch([self.all_s, self.all_a], idx)
        q = torch.from_numpy(np.take_along_axis(self.all_q, idx, axis=1))
        return q_shaping_loss(self.agent, s, a, q)

    def policy_loss(self, generators: Sequence[np.random.Generator], q_balance: float = 0.0) -> torch.Tensor:
        """Eq. 2 (clipped push-away) on one minibatch of good and one of bad triples per member: (P,).

        ``q_balance`` = alpha > 0 scales the loss by ``mean |Q1(s, mu(s))| / alpha`` on the good states
        (detached), TD3+BC's balance (Fujimoto & Gu 2021): next to the DPG loss ``-Q`` it then weighs the
        same whatever the task's Q scale.
        """
        t, B = self.triples, self.cfg.batch_size
        gs, ga = _batch([t.good_s, t.good_a], _rows(len(t.good_s), B, generators))
        if len(t.bad_s):
            bs, ba = _batch([t.bad_s, t.bad_a], _rows(len(t.bad_s), B, generators))
        else:
            bs = torch.zeros(self.agent.n_members, 0, t.good_s.shape[1])
            ba = torch.zeros(self.agent.n_members, 0, t.good_a.shape[1])
        c = self.cfg
        mu = self.agent.policy(gs)
        loss = policy_shaping_loss(self.agent, gs, ga, bs, ba, c.lambda1, c.lambda2, c.bad_margin, mu_good=mu)
        if q_balance > 0:
            with torch.no_grad():
                scale = self.agent.q1_value(gs, mu.detach()).abs().mean(dim=1) / q_balance
            loss = loss * scale
        return loss

    def filtered_pull(self, generators: Sequence[np.random.Generator]) -> torch.Tensor:
        """The Q-filtered pull toward good actions (``losses.filtered_pull_loss``) on one minibatch: (P,)."""
        t = self.triples
        gs, ga = _batch([t.good_s, t.good_a], _rows(len(t.good_s), self.cfg.batch_size, generators))
        loss, _ = filtered_pull_loss(self.agent, gs, ga, self.cfg.anneal_q_balance)
        return loss


def shape(agent: PopulationTD3, triples: Triples, cfg: ShapingConfig, generators: Sequence[np.random.Generator],
          td_loss: Optional[Callable[[], torch.Tensor]] = None) -> tuple[dict[str, list[float]], Optional[np.ndarray]]:
    """Run one shaping phase in place: ``q_steps`` of Eq. 1, then ``policy_steps`` of Eq. 2.

    ``td_loss`` returns the per-member TD loss on a fresh replay minibatch; in ``mixed`` mode each Eq. 1 step
    minimises ``td_loss + q_weight * Eq. 1`` so the critic keeps meeting its TD targets while it is shaped.
    Returns loss curves (member means, every 50th step) for the run's event log, and the per-member Q
    baselines used for ``advantage`` targets (None for ``literal``), which annealing must reuse.
    """
    losses = ShapingLosses(agent, triples, cfg)
    log: dict[str, list[float]] = {"q_shaping_loss": [], "td_loss": [], "policy_shaping_loss": []}
    if cfg.q_shaping:
        for k in range(cfg.q_steps):
            lq = losses.q_loss(generators)
            total = cfg.q_weight * lq
            ltd = None
            if cfg.q_mode == "mixed" and td_loss is not None:
                ltd = td_loss()
                total = total + ltd
            agent.critic_opt.zero_grad(set_to_none=True)
            total.sum().backward()
            agent.critic_opt.step()
            if k % 50 == 0 or k == cfg.q_steps - 1:
                log["q_shaping_loss"].append(float(lq.detach().mean()))
                if ltd is not None:
                    log["td_loss"].append(float(ltd.detach().mean()))
    if cfg.policy_shaping:
        for k in range(cfg.policy_steps):
            lp = losses.policy_loss(generators)
            agent.actor_opt.zero_grad(set_to_none=True)
            lp.sum().backward()
            agent.actor_opt.step()
            if k % 50 == 0 or k == cfg.policy_steps - 1:
                log["policy_shaping_loss"].append(float(lp.detach().mean()))
    if cfg.sync_targets:
        agent.sync_targets()
    return log, losses.q_offset


class AnnealedShaping:
    """Eq. 1 and Eq. 2 kept in the TD3 losses after a shaping phase, with weight 1 -> 0 over ``anneal_steps``."""

    def __init__(self, agent: PopulationTD3, triples: Triples, cfg: ShapingConfig, start: int,
                 q_offset: Optional[np.ndarray] = None) -> None:
        self.losses = ShapingLosses(agent, triples, cfg, q_offset)
        self.cfg, self.start = cfg, start

    def weight(self, t: int) -> float:
        if self.cfg.anneal_steps <= 0:
            return 0.0
        return max(0.0, 1.0 - (t - self.start) / self.cfg.anneal_steps)

    def extras(self, t: int, generators: Sequence[np.random.Generator], clock: Optional[np.ndarray] = None,
               members: Optional[np.ndarray] = None
               ) -> tuple[Optional[Callable[[], torch.Tensor]], Optional[Callable[[], torch.Tensor]]]:
        """(critic_extra, actor_extra) callables for ``PopulationTD3.update`` at step ``t`` (None when off).

        ``clock`` (P,): per-member annealing clocks (steps since shaping, as gated annealing counts them)
        instead of ``t - start``; each member's terms then weigh ``1 - clock / anneal_steps``.
        ``members`` (P,) booleans: where False, the member's terms weigh 0 (it failed the trust check)."""
        if clock is None and (members is None or members.all()):
            w = self.weight(t)
            if w <= 0:
                return None, None
        else:
            done = np.full(len(members), t - self.start, np.float32) if clock is None else np.asarray(clock, np.float32)
            w = np.clip(1.0 - done / max(self.cfg.anneal_steps, 1), 0, 1)
            if members is not None:
                w = np.where(members, w, np.float32(0.0))
            if not bool((w > 0).any()):
                return None, None
            w = torch.from_numpy(w)
        c = self.cfg
        critic = (lambda: w * c.q_weight * self.losses.q_loss(generators)) if c.q_shaping and c.anneal_q else None
        actor = None
        if c.policy_shaping:
            term = self.losses.filtered_pull if c.q_filter else partial(self.losses.policy_loss,
                                                                         q_balance=c.anneal_q_balance)
            actor = lambda: w * term(generators)  # noqa: E731
        return critic, actor


def rank_members(returns: np.ndarray, success: Optional[np.ndarray]) -> list[int]:
    """Member positions best first: by success rate (where the task has one), then return; ties by position."""
    P = len(returns)
    key = [((-float(success[i]) if success is not None else 0.0), -float(returns[i]), i) for i in range(P)]
    return [k[2] for k in sorted(key)]
