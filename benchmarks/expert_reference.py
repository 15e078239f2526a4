"""MetaWorld's scripted expert policies on our evaluation protocol: the reference line of each MetaWorld task.

Usage: python benchmarks/expert_reference.py [--tasks door-close window-close ...] [--eval-episodes 10]
Prints, per task, the expert's mean eval return (std over episodes) and success rate: the same episodes on the
same fixed seeds as every run's evaluation (``qshaping.experiments.reference``).
"""

from __future__ import annotations

import argparse
import warnings

from qshaping.config import EvalConfig
from qshaping.experiments.reference import expert_reference
from qshaping.tasks import get_task, task_ids


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=[t for t in task_ids() if get_task(t).suite == "metaworld"])
    ap.add_argument("--eval-episodes", type=int, default=EvalConfig().episodes)
    args = ap.parse_args()
    warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")  # MetaWorld's own policies
    ev = EvalConfig(episodes=args.eval_episodes)
    print(f"MetaWorld scripted experts, {ev.episodes} episodes on eval seeds {ev.seed}..{ev.seed + ev.episodes - 1}")
    print(f"{'task':14s} {'return':>9s} {'std':>7s} {'success':>8s}  policy")
    for t in args.tasks:
        r = expert_reference(t, ev)
        print(f"{r.task:14s} {r.return_mean:9.1f} {r.return_std:7.1f} {r.success_rate:8.2f}  {r.policy}", flush=True)


if __name__ == "__main__":
    main()
