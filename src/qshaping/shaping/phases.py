"""Q-shaping's phases on a population agent: Q-network shaping, policy-network shaping, annealed shaping.

Nothing here knows about tasks, LLMs or run folders: a phase receives the agent, the heuristic triples (raw
states, actions already in the agent's [-1, 1] units), a TD step to mix in, and per-member generators.
See ``qshaping.shaping.losses`` for the equations and docs/algorithm.md for the choices.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np
import torch

from qshaping.agents.td3 import PopulationTD3
from qshaping.config import ShapingConfig
from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.shaping.losses import policy_shaping_loss, q_shaping_loss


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


def _rows(n: int, batch: int, generators: Sequence[np.random.Generator], device: torch.device) -> torch.Tensor:
    """(P, batch) row indices drawn from each member's generator (on the host), on ``device``."""
    return torch.from_numpy(np.stack([g.integers(0, n, size=batch) for g in generators])).to(device)


class ShapingLosses:
    """Samples heuristic minibatches per member and evaluates Eq. 1 and Eq. 2 on them (the triples are copied
    to the agent's device once; each minibatch is gathered there)."""

    def __init__(self, agent: PopulationTD3, triples: Triples, cfg: ShapingConfig) -> None:
        self.agent, self.triples, self.cfg = agent, triples, cfg
        dev = self.device = agent.device
        self.all_s, self.all_a, self.all_q = (torch.from_numpy(np.asarray(x, np.float32)).to(dev)
                                              for x in triples.union())
        self.good_s, self.good_a, self.bad_s, self.bad_a = (
            torch.from_numpy(np.asarray(x, np.float32)).to(dev)
            for x in (triples.good_s, triples.good_a, triples.bad_s, triples.bad_a))

    def q_loss(self, generators: Sequence[np.random.Generator]) -> torch.Tensor:
        """Eq. 1 on one minibatch of good and bad triples per member: (P,)."""
        idx = _rows(len(self.all_s), self.cfg.batch_size, generators, self.device)
        return q_shaping_loss(self.agent, self.all_s[idx], self.all_a[idx], self.all_q[idx])

    def policy_loss(self, generators: Sequence[np.random.Generator], q_balance: float = 0.0) -> torch.Tensor:
        """Eq. 2 (clipped push-away) on one minibatch of good and one of bad triples per member: (P,).

        ``q_balance`` = alpha > 0 scales the loss by ``mean |Q1(s, mu(s))| / alpha`` on the good states
        (detached), TD3+BC's balance (Fujimoto & Gu 2021): next to the DPG loss ``-Q`` it then weighs the
        same whatever the task's Q scale.
        """
        B = self.cfg.batch_size
        i = _rows(len(self.good_s), B, generators, self.device)
        gs, ga = self.good_s[i], self.good_a[i]
        if len(self.bad_s):
            i = _rows(len(self.bad_s), B, generators, self.device)
            bs, ba = self.bad_s[i], self.bad_a[i]
        else:
            bs = torch.zeros(self.agent.n_members, 0, self.good_s.shape[1], device=self.device)
            ba = torch.zeros(self.agent.n_members, 0, self.good_a.shape[1], device=self.device)
        c = self.cfg
        mu = self.agent.policy(gs)
        loss = policy_shaping_loss(self.agent, gs, ga, bs, ba, c.lambda1, c.lambda2, c.bad_margin, mu_good=mu)
        if q_balance > 0:
            with torch.no_grad():
                scale = self.agent.q1_value(gs, mu.detach()).abs().mean(dim=1) / q_balance
            loss = loss * scale
        return loss


def shape(agent: PopulationTD3, triples: Triples, cfg: ShapingConfig, generators: Sequence[np.random.Generator],
          td_loss: Optional[Callable[[], torch.Tensor]] = None) -> dict[str, list[float]]:
    """Run one shaping phase in place: ``q_steps`` of Eq. 1, then ``policy_steps`` of Eq. 2, then copy the
    shaped networks into the targets.

    ``td_loss`` returns the per-member TD loss on a fresh replay minibatch; each Eq. 1 step minimises
    ``td_loss + Eq. 1`` so the critic keeps meeting its TD targets while it is shaped (Eq. 1 alone without it).
    Returns loss curves (member means, every 50th step) for the run's event log.
    """
    losses = ShapingLosses(agent, triples, cfg)
    log: dict[str, list[float]] = {"q_shaping_loss": [], "td_loss": [], "policy_shaping_loss": []}
    if cfg.q_shaping:
        for k in range(cfg.q_steps):
            lq = losses.q_loss(generators)  # Eq. 1
            total, ltd = lq, None
            if td_loss is not None:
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
            lp = losses.policy_loss(generators)  # Eq. 2
            agent.actor_opt.zero_grad(set_to_none=True)
            lp.sum().backward()
            agent.actor_opt.step()
            if k % 50 == 0 or k == cfg.policy_steps - 1:
                log["policy_shaping_loss"].append(float(lp.detach().mean()))
    agent.sync_targets()
    return log


class AnnealedShaping:
    """Eq. 2 kept in the actor's loss after a shaping phase, with weight 1 -> 0 over ``anneal_steps``."""

    def __init__(self, agent: PopulationTD3, triples: Triples, cfg: ShapingConfig, start: int) -> None:
        self.losses = ShapingLosses(agent, triples, cfg)
        self.cfg, self.start = cfg, start

    def weight(self, t: int) -> float:
        if self.cfg.anneal_steps <= 0:
            return 0.0
        return max(0.0, 1.0 - (t - self.start) / self.cfg.anneal_steps)

    def actor_extra(self, t: int, generators: Sequence[np.random.Generator], clock: Optional[np.ndarray] = None,
                    members: Optional[np.ndarray] = None) -> Optional[Callable[[], torch.Tensor]]:
        """The annealed Eq. 2 as an extra actor loss for ``PopulationTD3.update`` at step ``t`` (None when off).

        ``clock`` (P,): per-member annealing clocks (steps since shaping, as gated annealing counts them)
        instead of ``t - start``; each member's term then weighs ``1 - clock / anneal_steps``.
        ``members`` (P,) booleans: where False, the member's term weighs 0 (it failed the trust check)."""
        if not self.cfg.policy_shaping:
            return None
        if clock is None and (members is None or members.all()):
            w = self.weight(t)
            if w <= 0:
                return None
        else:
            w = self.member_weights(t, clock, members)
            if not bool((w > 0).any()):
                return None
            w = torch.from_numpy(w).to(self.losses.device)
        return lambda: w * self.losses.policy_loss(generators, q_balance=self.cfg.anneal_q_balance)

    def member_weights(self, t: int, clock: Optional[np.ndarray], members: Optional[np.ndarray]) -> np.ndarray:
        """(P,) float32: each member's weight ``1 - clock / anneal_steps`` in [0, 1] (``clock`` None: ``t - start``
        for all, and then ``members`` gives P), 0 where ``members`` is False."""
        done = np.full(len(members), t - self.start, np.float32) if clock is None else np.asarray(clock, np.float32)
        w = np.clip(1.0 - done / max(self.cfg.anneal_steps, 1), 0, 1)
        return w if members is None else np.where(members, w, np.float32(0.0))


def rank_members(returns: np.ndarray, success: Optional[np.ndarray]) -> list[int]:
    """Member positions best first: by success rate (where the task has one), then return; ties by position."""
    P = len(returns)
    key = [((-float(success[i]) if success is not None else 0.0), -float(returns[i]), i) for i in range(P)]
    return [k[2] for k in sorted(key)]
