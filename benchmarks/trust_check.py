"""The trust check's verdicts: does it keep good programs and drop wrong ones?

For each task and program kind (the library program, and its flipped and random corruptions, as in
``unbiasedness.py``), a Q-shaping population of K members (seeds s..s+K-1) with ``qshaping train``'s
defaults (the task's recipe; any of its options as a flag here, e.g. --trust-episodes) is trained only until
every member has its verdict (or the hold ends); TD3 learns from the first shaping step. It prints each
member's verdict with its pre-shaping mean, the bar (mean + margin * std) and its shaped mean, and per
task the counts: library programs kept (should be K of K), corrupt programs dropped (should be K of K).

The runs are the first steps of the runs that ``sample_efficiency.py`` / ``unbiasedness.py`` make with the
same options and ``--trust-episodes``: runs are deterministic, so a verdict here is the verdict there.

Usage:
  python benchmarks/trust_check.py --tasks Pendulum-v1 window-close --seeds 5 [--seed 0]
      [--kinds library flip random] [--budget 30000] [--out DIR] [any `qshaping train` option]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import torch

from qshaping.algorithm import QShaping
from qshaping.methods import open_run
from qshaping.options import add_run_options, config_from_args
from qshaping.program import store_program
from qshaping.tasks import get_task
from unbiasedness import heuristic_program, heuristic_spec  # the script's folder is on sys.path


def verdicts(task_id: str, kind: str, args: argparse.Namespace, run_dir: Path) -> list[dict]:
    """Train one population until every member has a trust verdict; returns the ``trust`` events."""
    task = get_task(task_id)
    over = dict(task=task_id, method="qshaping", steps=args.budget, population=args.seeds, no_selection=True,
                **{"shaping.heuristic": heuristic_spec(kind)})
    first = min(config_from_args(args, **over).shaping.at)
    cfg = config_from_args(args, **over, **{"td3.learning_starts": getattr(args, "td3.learning_starts") or first})
    limit = first + cfg.shaping.actor_hold
    if run_dir.exists():
        shutil.rmtree(run_dir)  # a verdict run is cheap and never reused half-done
    tr = open_run(cfg, run_dir)
    store_program(run_dir, heuristic_program(task, kind))
    qs = next(h for h in tr.hooks if isinstance(h, QShaping))
    while len(qs.state.trusted) < args.seeds and tr.t < limit:
        tr.train(until=tr.t + 250)
    return [e for e in tr.event_log if e["event"] == "trust"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_options(ap, exclude=("task", "method", "population", "steps"))
    ap.add_argument("--tasks", nargs="+", default=["Pendulum-v1"])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--kinds", nargs="+", default=["library", "flip", "random"])
    ap.add_argument("--budget", type=int, default=30_000,
                    help="the runs' step budget (sets the replay capacity, as in the full runs)")
    ap.add_argument("--out", default="benchmarks/results/trust-check")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"trust check: K={args.seeds} seeds from {args.seed or 0}, budget {args.budget}; options given: "
          f"{ {k: v for k, v in vars(args).items() if '.' in k and v is not None} }", flush=True)
    summary = {}
    for task_id in args.tasks:
        for kind in args.kinds:
            t0 = time.time()
            events = verdicts(task_id, kind, args, out / f"{task_id}-{kind}")
            kept = sum(e["trusted"] for e in events)
            summary[f"{task_id}/{kind}"] = {"kept": kept, "verdicts": len(events), "events": events}
            for e in events:
                pre, bar = (f"{e[k]:9.1f}" if e[k] is not None else "     none" for k in ("pre_mean", "bar"))
                print(f"  {task_id:14s} {kind:8s} member {e['member']}: step {e['step']:>6} pre {pre} bar {bar} "
                      f"shaped {e['shaped_mean']:9.1f} -> {'kept' if e['trusted'] else 'dropped'}", flush=True)
            want = "kept" if kind == "library" else "dropped"
            n_want = kept if kind == "library" else len(events) - kept
            print(f"{task_id} {kind}: {n_want} of {args.seeds} {want} ({len(events)} verdicts, "
                  f"{time.time() - t0:.0f} s)", flush=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
