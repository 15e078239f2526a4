"""Research variants outside the main path: hooks built from ``RunConfig.experimental`` (``--set experimental.K=V``).

The main path (``qshaping train`` with its defaults) never reads this module's options; a variant lives here
until a measurement earns it a default, and one that did not help is deleted (its table stays in the research
log, notebook/, with the commit that ran it).
"""

from __future__ import annotations

from typing import Optional, Sequence

from qshaping.config import ExperimentalConfig
from qshaping.run import Hook, RunError, Trainer, UpdateControl


class CriticWarmup(Hook):
    """The first ``n`` TD updates move the critics (and all targets) only: every actor keeps its initial weights
    and its Adam takes no step. A control for Q-shaping's critic-only start (docs/results.md)."""

    name = "critic_warmup"

    def __init__(self, n: int) -> None:
        self.n = n

    def update_control(self, tr: Trainer) -> UpdateControl:
        return UpdateControl(train_actor=tr.agent.n_updates >= self.n)  # n_updates counts the updates before this one


class GateClockCap(Hook):
    """The gated anneal's clocks never run past ``shaping.anneal_steps`` (Q-shaping's own clock does, so a late
    drop below the gate brings Eq. 2 back only after the clock has run back that far: docs/results.md).
    Runs after the Q-shaping hook's ``after_step`` (experimental hooks come last); its state is the
    Q-shaping hook's clocks, saved with them."""

    name = "gate_clock_cap"

    def _qshaping(self, tr: Trainer) -> Optional[Hook]:
        return next((h for h in tr.hooks if h.name == "qshaping"), None)

    def prepare(self, tr: Trainer) -> None:
        gate = getattr(tr.cfg.shaping, "anneal_gate", 0.0)
        if self._qshaping(tr) is None or gate <= 0:
            raise RunError("experimental.gate_clock_cap needs --method qshaping with a gated anneal "
                           f"(shaping.anneal_gate > 0); this run: method {tr.cfg.method!r}, anneal_gate {gate}")

    def after_step(self, tr: Trainer, finished: Sequence[tuple[int, float, int]]) -> None:
        qs = self._qshaping(tr)
        cap = float(qs.cfg.anneal_steps)
        clocks = qs.state.gate_clock
        for m, c in clocks.items():
            if c > cap:
                clocks[m] = cap


def hooks_for(cfg: ExperimentalConfig) -> Sequence[Hook]:
    """The hooks of the variants that ``cfg`` switches on (none by default)."""
    hooks: list[Hook] = [CriticWarmup(cfg.actor_warmup)] if cfg.actor_warmup > 0 else []
    return hooks + ([GateClockCap()] if cfg.gate_clock_cap else [])
