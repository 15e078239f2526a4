"""The trust check's verdicts: does it keep good programs and drop wrong ones?

For each task and program kind (the library program, and its flipped and random corruptions, as in
``unbiasedness.py``), a Q-shaping population of K members (seeds s..s+K-1) with the task's shaping defaults
(``qshaping train``'s: the MetaWorld recipe on MetaWorld, the paper's single phase elsewhere) plus
``trust_episodes`` is trained only until every member has its verdict (or the hold ends). It prints each
member's verdict with its pre-shaping mean, the bar (mean + margin * std) and its shaped mean, and per
task the counts: library programs kept (should be K of K), corrupt programs dropped (should be K of K).

The runs are the first steps of the runs that ``sample_efficiency.py`` / ``unbiasedness.py`` make with the
same options and ``--trust-episodes``: runs are deterministic, so a verdict here is the verdict there.

Usage:
  python benchmarks/trust_check.py --tasks Pendulum-v1 window-close --seeds 5 [--seed 0]
      [--kinds library flip random] [--trust-episodes 3] [--trust-margin 1.0] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import torch

from qshaping.cli import TRAIN_SHAPING_DEFAULTS
from qshaping.config import EvalConfig, RunConfig, ShapingConfig, TD3Config
from qshaping.methods import open_run, store_program
from qshaping.tasks import get_task
from unbiasedness import heuristic_program, heuristic_spec  # the script's folder is on sys.path


def verdicts(task_id: str, kind: str, args: argparse.Namespace, run_dir: Path) -> list[dict]:
    """Train one population until every member has a trust verdict; returns the ``trust`` events."""
    task = get_task(task_id)
    shaping = ShapingConfig(**{**task.shaping_defaults, "heuristic": heuristic_spec(kind),
                               "trust_episodes": args.trust_episodes, "trust_margin": args.trust_margin})
    limit = min(shaping.at) + shaping.actor_hold
    cfg = RunConfig(task=task_id, method="qshaping", steps=args.budget, seed=args.seed, population=args.seeds,
                    td3=TD3Config(learning_starts=min(shaping.at)), eval=EvalConfig(every=args.eval_every),
                    shaping=shaping)
    if run_dir.exists():
        shutil.rmtree(run_dir)  # a verdict run is cheap and never reused half-done
    tr = open_run(cfg, run_dir)
    store_program(run_dir, heuristic_program(task, kind))
    while len(tr.state.get("trust", {}).get("verdict", {})) < args.seeds and tr.t < limit:
        tr.train(until=tr.t + 250)
    return [e for e in tr.state.get("event_log", []) if e["event"] == "trust"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=["Pendulum-v1"])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kinds", nargs="+", default=["library", "flip", "random"])
    ap.add_argument("--trust-episodes", type=int, default=TRAIN_SHAPING_DEFAULTS["trust_episodes"])
    ap.add_argument("--trust-margin", type=float, default=ShapingConfig().trust_margin)
    ap.add_argument("--budget", type=int, default=30_000,
                    help="the runs' step budget (sets the replay capacity, as in the full runs)")
    ap.add_argument("--eval-every", type=int, default=5_000, help="as in the full runs (eval seeds, not verdicts)")
    ap.add_argument("--out", default="benchmarks/results/trust-check")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"trust check: trust_episodes={args.trust_episodes} margin={args.trust_margin} K={args.seeds} "
          f"seeds from {args.seed}, budget {args.budget}", flush=True)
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
