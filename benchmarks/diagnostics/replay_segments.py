"""What a run's members did, read from the replay buffer of its latest checkpoint: per stretch of steps, the
mean reward per step of each member and, optionally, the mean distance between two slices of the observation.

Trains nothing and writes nothing (the checkpoint is only read). Every member's buffer holds its own
transitions in step order from step 0 (a budget no larger than the replay capacity), so buffer row t is the
transition of per-agent step t + 1.

Usage:
  python benchmarks/diagnostics/replay_segments.py RUN_DIR [RUN_DIR ...] --cuts 0 5000 6500 10000 15000 [--dist 0:3 4:7]
  (MetaWorld: observation 0:3 is the hand, 4:7 the first object, e.g. door-close's handle)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from qshaping.run import latest_checkpoint


def load_replay(run_dir: Path) -> dict[str, np.ndarray]:
    """The latest checkpoint's replay buffer of ``run_dir`` as arrays (P, N, ...), oldest transition first."""
    ckpt = latest_checkpoint(run_dir)
    if ckpt is None:
        raise SystemExit(f"{run_dir}: no checkpoint")
    buf = torch.load(ckpt, map_location="cpu", weights_only=False)["buffer"]
    if int(buf["size"]) == int(buf["capacity"]) and int(buf["pos"]) != 0:
        raise SystemExit(f"{run_dir}: the replay buffer has wrapped around; its rows are not in step order")
    n = int(buf["size"])
    return {k: np.asarray(buf[k][:, :n]) for k in ("obs", "rewards")}


def segment_table(replay: dict[str, np.ndarray], cuts: list[int],
                  dist: tuple[slice, slice] | None = None) -> list[dict]:
    """One row per stretch [cuts[i], cuts[i+1]): per-member mean reward, and the mean distance if asked."""
    rows = []
    for a, b in zip(cuts, cuts[1:]):
        r = replay["rewards"][:, a:b]
        if r.shape[1] == 0:
            break
        row = {"from": a, "to": a + r.shape[1], "reward_per_step": r.mean(axis=1)}
        if dist is not None:
            o = replay["obs"][:, a:b]
            row["distance"] = float(np.linalg.norm(o[..., dist[0]] - o[..., dist[1]], axis=-1).mean())
        rows.append(row)
    return rows


def _slice(text: str) -> slice:
    lo, hi = (int(v) for v in text.split(":"))
    return slice(lo, hi)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--cuts", type=int, nargs="+", required=True, help="stretch boundaries in per-agent steps")
    ap.add_argument("--dist", nargs=2, type=_slice, default=None, metavar=("A:B", "C:D"),
                    help="also print the mean distance between observation slices A:B and C:D")
    args = ap.parse_args()
    for run in args.runs:
        print(run)
        for row in segment_table(load_replay(Path(run)), args.cuts, args.dist):
            extra = f"  distance {row['distance']:.3f}" if "distance" in row else ""
            print(f"  {row['from']:>6}-{row['to']:<6} reward/step per member "
                  + " ".join(f"{v:.2f}" for v in row["reward_per_step"]) + extra)


if __name__ == "__main__":
    main()
