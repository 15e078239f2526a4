"""The report's probability of improvement: rliable's metric against ``stats.mann_whitney_improvement``.

Both run inside the same rliable stratified bootstrap on the same random score matrices (a grid's shape: 9
other methods, 4 tasks, 5 runs), one after the other in this process. Printed: each one's seconds, their
ratio, and whether the point estimates and intervals agree.

Usage:
  python benchmarks/report_statistics.py [--reps 500] [--pairs 9] [--tasks 4] [--runs 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from rliable import library as rly
from rliable import metrics

from qshaping.experiments.stats import mann_whitney_improvement


def main() -> None:
    """Time both statistics side by side and compare their outputs."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=500, help="bootstrap resamples (the report uses 2000)")
    ap.add_argument("--pairs", type=int, default=9, help="methods compared with the one under test")
    ap.add_argument("--tasks", type=int, default=4, help="tasks per score matrix")
    ap.add_argument("--runs", type=int, default=5, help="runs (seeds) per task")
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    pairs = {f"m{i}": (rng.normal(size=(a.runs, a.tasks)), rng.normal(size=(a.runs, a.tasks)))
             for i in range(a.pairs)}
    out = {}
    for name, fn in [("rliable", metrics.probability_of_improvement), ("vectorised", mann_whitney_improvement)]:
        np.random.seed(0)
        t = time.perf_counter()
        points, cis = rly.get_interval_estimates(pairs, fn, reps=a.reps)
        out[name] = (time.perf_counter() - t, points, cis)
        print(f"{name:11s} {out[name][0]:8.2f} s  ({a.pairs} pairs x {a.tasks} tasks x {a.runs} runs, "
              f"{a.reps} resamples)")
    same = all(np.allclose(out["rliable"][i][k], out["vectorised"][i][k]) for i in (1, 2) for k in pairs)
    print(f"ratio {out['rliable'][0] / out['vectorised'][0]:.1f}x; points and intervals equal: {same}")


if __name__ == "__main__":
    main()
