"""benchmarks/replay_segments.py: per-stretch means read from a checkpoint's replay buffer."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import load_benchmark


def _checkpoint(run, rewards: torch.Tensor, obs: torch.Tensor, pos: int = 0, capacity: int | None = None):
    (run / "checkpoints").mkdir(parents=True)
    n = rewards.shape[1]
    buf = {"pos": pos, "size": n, "capacity": capacity or n, "obs": obs, "rewards": rewards}
    torch.save({"buffer": buf}, run / "checkpoints" / "ckpt-1.pt")
    (run / "checkpoints" / "latest.json").write_text(json.dumps({"checkpoint": "ckpt-1.pt"}))


def test_stretches_are_read_in_step_order_with_the_distance_between_slices(tmp_path):
    rs = load_benchmark("diagnostics/replay_segments")
    rewards = torch.stack([torch.arange(6.0), 10 * torch.arange(6.0)])  # member 1 earns 10x member 0
    obs = torch.zeros(2, 6, 4)
    obs[..., 2] = 3.0  # slice 0:2 is at the origin, slice 2:4 at (3, 4): distance 5
    obs[..., 3] = 4.0
    _checkpoint(tmp_path / "run", rewards, obs, capacity=10)
    rows = rs.segment_table(rs.load_replay(tmp_path / "run"), [0, 2, 5, 9], (slice(0, 2), slice(2, 4)))
    assert [(r["from"], r["to"]) for r in rows] == [(0, 2), (2, 5), (5, 6)]  # the last stretch is cut at the data
    np.testing.assert_allclose(rows[0]["reward_per_step"], [0.5, 5.0])
    np.testing.assert_allclose(rows[1]["reward_per_step"], [3.0, 30.0])
    assert all(r["distance"] == pytest.approx(5.0) for r in rows)


def test_a_wrapped_buffer_is_refused(tmp_path):
    rs = load_benchmark("diagnostics/replay_segments")
    _checkpoint(tmp_path / "run", torch.zeros(1, 4), torch.zeros(1, 4, 2), pos=1)
    with pytest.raises(SystemExit, match="wrapped"):
        rs.load_replay(tmp_path / "run")
