"""The Q-shaping release options that ``sample_efficiency.py`` and ``unbiasedness.py`` both take.

One definition for both scripts, so a flag means the same in each: defaults are ShapingConfig's (a task's
own defaults are not applied, so the commands in docs/ keep their meaning)."""

from __future__ import annotations

import argparse
from typing import Any

from qshaping.config import ShapingConfig


def add_anchor_and_trust_flags(ap: argparse.ArgumentParser) -> None:
    """--anneal-q-balance, --anneal-gate, --trust-episodes, --trust-margin."""
    d = ShapingConfig()
    ap.add_argument("--anneal-q-balance", type=float, default=d.anneal_q_balance,
                    help="scale the annealed Eq. 2 by mean|Q| / ALPHA (TD3+BC balance; 0: off)")
    ap.add_argument("--anneal-gate", type=float, default=d.anneal_gate,
                    help="performance-gated annealing (fraction of the hold's return; 0: off)")
    ap.add_argument("--trust-episodes", type=int, default=d.trust_episodes,
                    help="trust check after N episodes under the shaped actor (0: off)")
    ap.add_argument("--trust-margin", type=float, default=d.trust_margin,
                    help="the trust check's margin (std of the returns before shaping)")


def anchor_and_trust_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The ShapingConfig fields those flags set."""
    return {"anneal_q_balance": args.anneal_q_balance, "anneal_gate": args.anneal_gate,
            "trust_episodes": args.trust_episodes, "trust_margin": args.trust_margin}
