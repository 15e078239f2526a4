"""The options that ``sample_efficiency.py`` and ``unbiasedness.py`` both take: Q-shaping's release options
and the TD3 backbone's n-step targets and policy delay (for every method of a comparison alike).

One definition for both scripts, so a flag means the same in each: defaults are ShapingConfig's and
TD3Config's (a task's own defaults, e.g. MetaWorld's, are not applied, so the commands in docs/ keep their
meaning: pass them as flags)."""

from __future__ import annotations

import argparse
from typing import Any

from qshaping.config import ShapingConfig, TD3Config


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


def add_backbone_flags(ap: argparse.ArgumentParser) -> None:
    """--n-step, --policy-delay (every method of the comparison alike)."""
    d = TD3Config()
    ap.add_argument("--n-step", type=int, default=d.n_step,
                    help="n-step TD targets, for every method (MetaWorld's qshaping train default: 20)")
    ap.add_argument("--policy-delay", type=int, default=d.policy_delay,
                    help="TD3's policy delay, for every method (MetaWorld's qshaping train default: 8)")


def backbone_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The TD3Config fields those flags set."""
    return {"n_step": args.n_step, "policy_delay": args.policy_delay}
