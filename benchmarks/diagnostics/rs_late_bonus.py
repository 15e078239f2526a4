"""What a reward-shaping run's bonus pays at the end of training, at the states the run itself visited.

``--method reward-shaping`` pays TD3 ``weight * (1 - gamma) * Q_hat(s, a)``, a k-nearest-neighbour estimate
built from the heuristic's triples on the states of the first ``learning_starts`` random steps (and of each
relabelling, ``reward_shaping.relabel_at``), falling to a Q = 0 prior far from them. This script reads a
finished run folder (its ``reward_shaping/`` sets and its last checkpoint's replay buffer, so it must not be a
copied grid cell, which has no checkpoints), rebuilds the bonus as it was at that checkpoint, takes each
member's last ``--states`` transitions, and prints

  * how far those (state, action) points are from the nearest labelled triple, in bandwidths,
  * the per-step bonus at the actions the run took, at all-zero actions, at uniform random actions, and the
    mean true reward there (the buffer's reward minus the bonus at the taken action),
  * how saturated the run's actions are (share of components with |a| > 0.99) and their mean.

A bonus that is small against the true reward there no longer steers the run: it is TD3 on those states.
Trains nothing: seconds.

Usage:
  python benchmarks/diagnostics/rs_late_bonus.py RUN_DIR [RUN_DIR ...] [--states 3000] [--seed 0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from qshaping.reward_shaping import shaped_task_from_run
from qshaping.run import latest_checkpoint


def last_transitions(buffer: dict, member: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The member's last ``n`` (obs, action, reward) rows of a checkpointed circular replay buffer."""
    pos, size, cap = int(buffer["pos"]), int(buffer["size"]), int(buffer["capacity"])
    n = min(n, size)
    idx = (np.arange(pos - n, pos) % cap) if size == cap else np.arange(size - n, size)
    pick = lambda k: np.asarray(buffer[k][member])[idx]  # noqa: E731
    return pick("obs").astype(np.float64), pick("actions").astype(np.float64), pick("rewards").astype(np.float64)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--states", type=int, default=3000, help="last transitions per member")
    p.add_argument("--seed", type=int, default=0, help="seed of the random actions")
    args = p.parse_args()
    rng = np.random.default_rng(args.seed)
    for run in args.runs:
        path = latest_checkpoint(run)
        if path is None:
            raise SystemExit(f"{run}: no checkpoint (a copied grid cell keeps none)")
        ck = torch.load(path, map_location="cpu", weights_only=False)
        step = int(ck["t"])
        shaped, base = shaped_task_from_run(run, step)
        est, (low, high) = shaped.maker.estimator, base.action_bounds()
        scale = shaped.maker.weight * (1.0 - shaped.maker.gamma)
        print(f"{run}: step {step}, {est.n_triples} triples, bandwidth {est.bandwidth:.3f}, "
              f"bonus = {scale:g} * Q_hat")
        for m in range(int(ck["buffer"]["n_members"])):
            s, a, r = last_transitions(ck["buffer"], m, args.states)
            d, _ = est.tree.query(est._embed(s, a), k=1)
            taken = scale * est(s, a)
            zero = scale * est(s, np.zeros_like(a))
            rand = scale * est(s, rng.uniform(low, high, a.shape))
            print(f"  member {m}: last {len(s)} states; nearest triple {np.median(d) / est.bandwidth:.1f} "
                  f"bandwidths (median); bonus/step taken {taken.mean():+.4f}, zero {zero.mean():+.4f}, "
                  f"random {rand.mean():+.4f}; true reward/step {(r - taken).mean():.3f}; "
                  f"|a|>0.99 {(np.abs(a) > 0.99).mean():.0%}, mean action {np.round(a.mean(0), 2).tolist()}")


if __name__ == "__main__":
    main()
