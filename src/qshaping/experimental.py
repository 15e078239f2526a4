"""Research variants outside the main path: hooks built from ``RunConfig.experimental`` (``--set experimental.K=V``).

The main path (``qshaping train`` with its defaults) never reads this module's options; a variant lives here
until a measurement earns it a default, and one that did not help is deleted (its table stays in the research
log, notebook/, with the commit that ran it).
"""

from __future__ import annotations

from typing import Sequence

from qshaping.config import ExperimentalConfig
from qshaping.run import Hook, Trainer, UpdateControl


class CriticWarmup(Hook):
    """The first ``n`` TD updates move the critics (and all targets) only: every actor keeps its initial weights
    and its Adam takes no step. A control for Q-shaping's critic-only start (docs/results.md)."""

    name = "critic_warmup"

    def __init__(self, n: int) -> None:
        self.n = n

    def update_control(self, tr: Trainer) -> UpdateControl:
        return UpdateControl(train_actor=tr.agent.n_updates >= self.n)  # n_updates counts the updates before this one


def hooks_for(cfg: ExperimentalConfig) -> Sequence[Hook]:
    """The hooks of the variants that ``cfg`` switches on (none by default)."""
    return [CriticWarmup(cfg.actor_warmup)] if cfg.actor_warmup > 0 else []
