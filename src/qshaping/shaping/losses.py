"""The two shaping losses of the paper, per population member, next to their equations.

Q-network shaping (paper Eq. 1), for each critic i:

    L_q(theta_i) = E_{(s, a, Q) ~ G u B} [ (Q - Q_theta_i(s, a))^2 ]

Policy-network shaping (paper Eq. 2), with the push-away term bounded:

    L_pi(phi) = lambda1 * E_{(s, a) ~ G} ||mu(s) - a||^2  -  lambda2 * E_{(s, a) ~ B} min(||mu(s) - a||^2, m^2)

Eq. 2's second term is unbounded below (the actor could lower the loss forever by running from bad actions,
which tanh saturation turns into pinned actions). Clipping the squared distance at the margin ``m^2`` keeps
Eq. 2 exactly where ``||mu(s) - a|| < m`` and makes it flat (zero gradient) beyond: a bad action repels only
while the policy is within ``m`` of it. Actions are in the agent's [-1, 1] units, so ``m`` is a fraction of
the box (default 0.5: a quarter of each component's range).
"""

from __future__ import annotations

from typing import Optional

import torch

from qshaping.agents.td3 import PopulationTD3


def q_shaping_loss(agent: PopulationTD3, states: torch.Tensor, actions: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Eq. 1 per member (P,), summed over the critics. Inputs (P, B, .) with ``q`` of shape (P, B)."""
    return sum(((q - qi) ** 2).mean(dim=1) for qi in agent.q_values(states, actions))


def policy_shaping_loss(agent: PopulationTD3, good_s: torch.Tensor, good_a: torch.Tensor, bad_s: torch.Tensor,
                        bad_a: torch.Tensor, lambda1: float, lambda2: float, margin: float,
                        mu_good: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Eq. 2 with the clipped push-away term, per member (P,). Inputs (P, B, .); bad may be empty (B=0).

    ``mu_good``: ``agent.policy(good_s)`` if the caller has already computed it (with its graph)."""
    mu_good = agent.policy(good_s) if mu_good is None else mu_good
    pull = ((mu_good - good_a) ** 2).sum(dim=-1).mean(dim=1)
    loss = lambda1 * pull
    if bad_s.shape[1] > 0 and lambda2 > 0:
        d2 = ((agent.policy(bad_s) - bad_a) ** 2).sum(dim=-1)
        loss = loss - lambda2 * d2.clamp(max=margin ** 2).mean(dim=1)
    return loss
