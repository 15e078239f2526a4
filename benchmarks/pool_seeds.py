"""Pool finished sample-efficiency comparisons of one task over seed groups: one mean curve per method.

``sample_efficiency.py`` runs one seed group at a time (a population of K members = K seeds) and computes the
threshold from that group's mean curves. With several groups of the same task, protocol and methods, this
pools every reported member of every group into one mean curve per method, takes the threshold from those
pooled curves (80% of the best mean evaluation of any method, from the worst), and prints the four numbers
per method plus, per seed, whether that seed's own curve is sustained above the pooled threshold.

Nothing is trained: it reads ``GROUP/METHOD/metrics.csv`` (and the shaping evaluations) of each group.

Usage:
  python benchmarks/pool_seeds.py --groups benchmarks/results/se-window-close-recipe-seeds0-1 ... \
      [--methods td3 qshaping] [--after-shaping]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from qshaping.config import load_config
from qshaping.experiments.metrics import (comparison_threshold, mean_curve, run_curves, steps_to_threshold,
                                          sustained_hit)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--groups", nargs="+", required=True, help="comparison folders holding one folder per method")
    ap.add_argument("--methods", nargs="+", default=["td3", "qshaping"])
    ap.add_argument("--after-shaping", action="store_true",
                    help="Q-shaping curves use the evaluation right after each shaping phase")
    args = ap.parse_args()
    curves, seeds = {}, {}
    for m in args.methods:
        curves[m], seeds[m] = [], []
        for g in args.groups:
            run = Path(g) / m
            cfg = load_config(run / "config.json")
            cs = run_curves(run, after_shaping=args.after_shaping and m != "td3")
            if not cs or len(cs[0].steps) == 0 or int(cs[0].steps[-1]) != cfg.steps:
                raise SystemExit(f"{run} is not a finished run")
            curves[m] += cs
            seeds[m] += [cfg.seed + c.member for c in cs]
    tasks = {load_config(Path(g) / args.methods[0] / "config.json").task for g in args.groups}
    if len(tasks) != 1:
        raise SystemExit(f"the groups mix tasks: {sorted(tasks)}")
    means = {m: mean_curve(c) for m, c in curves.items()}
    peak, floor, thr = comparison_threshold(means)
    print(f"{tasks.pop()}: {len(args.groups)} groups; pooled peak {peak:.1f}, floor {floor:.1f}, "
          f"80% threshold {thr:.1f}")
    for m, c in curves.items():
        x, y = means[m]
        curve = " ".join(f"{int(a)}:{b:.0f}" for a, b in zip(x, y))
        print(f"{m:10s} seeds {sorted(seeds[m])}\n{'':10s} mean curve: {curve}")
    print(f"{'method':10s} {'first/agent':>12s} {'sustained/agent':>16s} {'first/cost':>11s} {'sustained/cost':>15s} "
          f"{'seeds sustained':>16s}")
    hits = {m: [sustained_hit(cv.steps, cv.returns, thr) for cv in c] for m, c in curves.items()}
    for m, c in curves.items():
        r = steps_to_threshold(c, thr)
        fmt = [("never" if r[k] is None else f"{r[k]:.0f}") for k in
               ("first_steps", "sustained_steps", "first_cost", "sustained_cost")]
        per_seed = sum(h is not None for h in hits[m])
        print(f"{m:10s} {fmt[0]:>12s} {fmt[1]:>16s} {fmt[2]:>11s} {fmt[3]:>15s} {per_seed:>10d} of {len(c)}")
    for m in curves:
        print(f"{m:10s} per seed, sustained from: " + " ".join(
            f"{s}:{'never' if h is None else int(h)}" for s, h in sorted(zip(seeds[m], hits[m]))))
    finals = {m: np.array([cv.returns[-1] for cv in c]) for m, c in curves.items()}
    print("final return per method: " + ", ".join(f"{m} {v.mean():.0f} +- {v.std(ddof=1) if len(v) > 1 else 0:.0f}"
                                                 for m, v in finals.items()))


if __name__ == "__main__":
    main()
