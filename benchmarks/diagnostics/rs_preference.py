"""Which actions a reward-shaping bonus prefers: why a flipped heuristic's bonus biases TD3 and a random one's not.

``unbiasedness.py`` pays TD3 a bonus ``weight * (1 - gamma) * Q_hat(s, a)`` built from a heuristic set. A bonus
can move the optimum only where it differs between actions at the same state. This script reads the sets that
a comparison's reward-shaping runs trained on (``<DIR>/rs-*/reward_shaping``), and at the states where the
library program labels actions, compares ``Q_hat`` at

  * the library's good actions  (by construction the flipped set's bad triples: ``corrupt:flip`` swaps them),
  * the library's bad actions   (the flipped set's good triples),
  * uniform random actions      (--actions per state, seeded).

It prints, per set, the mean ``Q_hat`` at each kind of action and the per-step bonus gap between the library's
good actions and random ones. A flipped set should pay less for the library's good actions than for random
ones (it pushes TD3 away from them); a random set, whose actions carry no preference, about the same. Trains
nothing: seconds.

Usage:
  python benchmarks/diagnostics/rs_preference.py DIR [DIR ...] [--actions 32] [--seed 0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from qshaping.reward_shaping import read_reward_shaping
from qshaping.reward_shaping.heuristic_reward import HeuristicQEstimator
from qshaping.tasks import get_task


def preference(run_dir: Path, good: tuple[np.ndarray, np.ndarray], bad: tuple[np.ndarray, np.ndarray],
               n_actions: int, seed: int) -> dict[str, float]:
    """Mean Q_hat of ``run_dir``'s set at the library's good and bad (state, action) pairs and at random actions."""
    spec, hs = read_reward_shaping(run_dir)
    low, high = get_task(spec.base_task).action_bounds()
    est = HeuristicQEstimator(hs, low, high, k=spec.k, support=spec.support)
    states = good[0]
    rng = np.random.default_rng(seed)
    rand_a = rng.uniform(low, high, size=(len(states) * n_actions, len(low)))
    q_rand = est(np.repeat(states, n_actions, axis=0), rand_a).reshape(len(states), n_actions)
    q_good, q_bad = est(*good), est(*bad)
    scale = spec.weight * (1.0 - spec.gamma)
    return {"good": float(q_good.mean()), "bad": float(q_bad.mean()), "random": float(q_rand.mean()),
            "spread": float(q_rand.std(axis=1).mean()),
            "bonus_gap": float(scale * (q_good - q_rand.mean(axis=1)).mean()), "n": len(states)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path, help="unbiasedness.py --out folders (with rs-flip in them)")
    ap.add_argument("--actions", type=int, default=32, help="uniform random actions per state")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    for d in args.dirs:
        flip = d / "rs-flip"
        if not flip.is_dir():
            raise SystemExit(f"{d} has no rs-flip run: its set's bad triples are the library's good ones, needed "
                             f"as the reference")
        _, fs = read_reward_shaping(flip)
        good, bad = (fs.bad_states, fs.bad_actions), (fs.good_states, fs.good_actions)
        print(f"{d}: {len(good[0])} library-good and {len(bad[0])} library-bad (state, action) pairs, "
              f"{args.actions} random actions per good pair's state")
        print(f"  {'set':<10} {'Q_hat(good)':>12} {'Q_hat(bad)':>11} {'Q_hat(rand)':>12} {'action std':>11} "
              f"{'bonus gap/step (good - rand)':>29}")
        for run in sorted(d.glob("rs-*")):
            r = preference(run, good, bad, args.actions, args.seed)
            print(f"  {run.name:<10} {r['good']:12.2f} {r['bad']:11.2f} {r['random']:12.2f} {r['spread']:11.2f} "
                  f"{r['bonus_gap']:29.3f}")


if __name__ == "__main__":
    main()
