"""Aggregates across tasks with rliable (Agarwal et al. 2021): IQM, mean, median and optimality gap with
stratified bootstrap confidence intervals, probability of improvement, and performance profiles.

Input: per method a score matrix of shape ``(runs, tasks)`` of normalised scores
(:func:`qshaping.experiments.metrics.normalised`, with the preset's fixed reference values). rliable needs the
same number of runs on every task for a method: :func:`score_matrices` keeps the first ``min`` runs of each
task (it says how many were dropped) and only the tasks every method has.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

AGGREGATES = ("IQM", "Mean", "Median", "Optimality gap")


def score_matrices(scores: Mapping[str, Mapping[str, Sequence[float]]]) -> tuple[dict[str, np.ndarray], list[str],
                                                                               dict[str, int]]:
    """``{method: {task: [run scores]}}`` -> (``{method: (runs, tasks) array}``, the shared tasks, runs dropped
    per method to make every task's count equal)."""
    tasks = sorted(set.intersection(*(set(t for t, v in s.items() if len(v)) for s in scores.values())))
    out, dropped = {}, {}
    for m, s in scores.items():
        if not tasks:
            continue
        n = min(len(s[t]) for t in tasks)
        dropped[m] = sum(len(s[t]) - n for t in tasks)
        out[m] = np.array([[float(s[t][i]) for t in tasks] for i in range(n)])
    return out, tasks, dropped


def aggregate(matrices: Mapping[str, np.ndarray], reps: int = 2000, seed: int = 0
              ) -> dict[str, dict[str, tuple[float, float, float]]]:
    """``{method: {aggregate: (point, ci_low, ci_high)}}`` for :data:`AGGREGATES` (stratified bootstrap, 95%)."""
    from rliable import library as rly
    from rliable import metrics

    def fn(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x), metrics.aggregate_median(x),
                         metrics.aggregate_optimality_gap(x)])

    np.random.seed(seed)  # rliable's bootstrap draws from numpy's global generator
    points, cis = rly.get_interval_estimates(dict(matrices), fn, reps=reps)
    return {m: {a: (float(points[m][i]), float(cis[m][0, i]), float(cis[m][1, i])) for i, a in enumerate(AGGREGATES)}
            for m in matrices}


def mann_whitney_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's ``metrics.probability_of_improvement`` without its per-task scipy call: for each task the
    Mann-Whitney U statistic over all run pairs, P(x > y) + P(x = y) / 2, averaged over tasks. ``x``: (runs_x,
    tasks), ``y``: (runs_y, tasks). The same numbers (tested against rliable); the bootstrap calls it once per
    resample and pair of methods, and ``scipy.stats.mannwhitneyu`` per task made it most of the report's time."""
    d = x[:, None, :] - y[None, :, :]
    return float(np.mean((d > 0).mean(axis=(0, 1)) + 0.5 * (d == 0).mean(axis=(0, 1))))


def probability_of_improvement(matrices: Mapping[str, np.ndarray], method: str, others: Sequence[str],
                               reps: int = 2000, seed: int = 0) -> dict[str, tuple[float, float, float]]:
    """P(``method`` > other) on a random task and random runs, for each of ``others``: (point, low, high)."""
    from rliable import library as rly

    pairs = {o: (matrices[method], matrices[o]) for o in others if o in matrices and o != method}
    if not pairs:
        return {}
    np.random.seed(seed)
    points, cis = rly.get_interval_estimates(pairs, mann_whitney_improvement, reps=reps)
    return {o: (float(np.ravel(points[o])[0]), float(np.ravel(cis[o])[0]), float(np.ravel(cis[o])[1])) for o in pairs}


def performance_profiles(matrices: Mapping[str, np.ndarray], taus: np.ndarray, reps: int = 500, seed: int = 0
                         ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Score distributions (fraction of runs with a normalised score above each tau) with bootstrap bands."""
    from rliable import library as rly

    np.random.seed(seed)
    return rly.create_performance_profile(dict(matrices), taus, reps=reps)
