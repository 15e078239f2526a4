"""What a run did, read from its last checkpoint's replay buffer, in windows of env steps.

Per member and window: the mean training reward (the reward the run learned from: a designed or shaped reward
where the method has one), the share of action components at the bounds (|a| > 0.99 in [-1, 1] units), the
mean action, and on MetaWorld the mean distance from the hand (obs[0:3]) to the object (obs[4:7]). Needs a
run folder with checkpoints (not a copied grid cell). Trains nothing: seconds.

Usage:
  python benchmarks/diagnostics/buffer_windows.py RUN_DIR [RUN_DIR ...] [--every 10000]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from qshaping.reward_shaping.heuristic_reward import SHAPED_SUFFIX
from qshaping.run import latest_checkpoint
from qshaping.tasks import get_task


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--every", type=int, default=10000, help="window length in env steps per member")
    args = p.parse_args()
    for run in args.runs:
        cfg = json.loads((run / "config.json").read_text())
        suite = get_task(cfg["task"].removesuffix(SHAPED_SUFFIX)).suite  # a reward-shaped run: its true task
        path = latest_checkpoint(run)
        if path is None:
            raise SystemExit(f"{run}: no checkpoint (a copied grid cell keeps none)")
        ck = torch.load(path, map_location="cpu", weights_only=False)
        step = int(ck["t"])
        b = ck["buffer"]
        n = int(b["size"])
        if n != step:
            raise SystemExit(f"{run}: the buffer holds {n} of {step} steps (it wrapped): windows need all of them")
        print(f"{run}: step {step}")
        for m in range(int(b["n_members"])):
            obs, act, rew = (np.asarray(b[k][m][:n], np.float64) for k in ("obs", "actions", "rewards"))
            for lo in range(0, n, args.every):
                sl = slice(lo, min(n, lo + args.every))
                a = act[sl]
                line = (f"  member {m} [{lo:,}-{sl.stop:,}): reward/step {rew[sl].mean():.3f}, "
                        f"|a|>0.99 {(np.abs(a) > 0.99).mean():.0%}, mean action {np.round(a.mean(0), 2).tolist()}")
                if suite == "metaworld":
                    line += f", hand-object {np.linalg.norm(obs[sl, 0:3] - obs[sl, 4:7], axis=1).mean():.3f} m"
                print(line)


if __name__ == "__main__":
    main()
