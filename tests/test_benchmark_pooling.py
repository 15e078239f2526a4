"""benchmarks/unbiasedness.py --pool: pooling finished comparisons over disjoint seed groups."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from conftest import load_benchmark


def _unbiasedness():
    return load_benchmark("unbiasedness")


def _comparison(path: Path, seed: int, finals: dict[str, list[float]], **args) -> Path:
    path.mkdir()
    base = {"task": "door-close", "steps": 30000, "seed": seed, "seeds": 2, "last": 1, "rs_weight": 1.0,
            "out": str(path), "methods": list(finals), "pool": None, **args}
    (path / "summary.json").write_text(json.dumps({"final": {m: {"per_seed": v} for m, v in finals.items()},
                                                   "args": base}))
    return path


def test_pool_concatenates_the_groups_and_tests_them_as_one(tmp_path, capsys):
    ub = _unbiasedness()
    a = _comparison(tmp_path / "a", 0, {"td3": [900.0, 1000.0], "rs-flip": [20.0, 30.0], "qs-flip": [950.0, 990.0]})
    b = _comparison(tmp_path / "b", 2, {"td3": [1100.0, 950.0], "rs-flip": [25.0, 40.0]})
    ub.pool([a, b], alpha=0.05)
    out = capsys.readouterr().out
    assert "pooled seeds [0, 1, 2, 3]" in out and "methods td3 rs-flip" in out
    assert "qs-flip" not in out  # only in one folder: not pooled
    assert "rs-flip     vs td3: significantly LOWER" in out and "CLAIM SUPPORTED" in out


def test_pool_refuses_overlapping_seeds_and_other_settings(tmp_path):
    ub = _unbiasedness()
    a = _comparison(tmp_path / "a", 0, {"td3": [1.0, 2.0]})
    b = _comparison(tmp_path / "b", 1, {"td3": [1.0, 2.0]})
    with pytest.raises(SystemExit, match="overlap"):
        ub.pool([a, b], alpha=0.05)
    c = _comparison(tmp_path / "c", 4, {"td3": [1.0, 2.0]}, rs_weight=10.0)
    with pytest.raises(SystemExit, match="rs_weight"):
        ub.pool([a, c], alpha=0.05)


def test_pool_reads_a_summary_older_than_the_backbone_flags_as_the_default_backbone(tmp_path):
    ub = _unbiasedness()
    old = _comparison(tmp_path / "old", 0, {"td3": [1.0, 2.0]})  # written before --n-step/--policy-delay existed
    same = _comparison(tmp_path / "same", 2, {"td3": [1.5, 2.5]}, n_step=1, policy_delay=2)
    ub.pool([old, same], alpha=0.05)
    other = _comparison(tmp_path / "other", 4, {"td3": [1.0, 2.0]}, n_step=20, policy_delay=8)
    with pytest.raises(SystemExit, match="n_step, policy_delay"):
        ub.pool([old, other], alpha=0.05)


def test_a_run_folder_with_another_configuration_is_refused_not_reused(tmp_path, monkeypatch):
    from qshaping.config import RunConfig, TD3Config
    from qshaping.run import Trainer

    ub = _unbiasedness()
    out = tmp_path / "cmp"
    other = RunConfig(task="Pendulum-v1", steps=400, population=1, td3=TD3Config(hidden=(16, 16), n_step=3))
    Trainer.create(other, out / "td3").close_writer()  # e.g. a TD3 run copied from another comparison
    argv = ["unbiasedness.py", "--task", "Pendulum-v1", "--steps", "400", "--seeds", "1", "--hidden", "16", "16",
            "--shape-at", "200", "--methods", "td3", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit, match="another configuration"):
        ub.main()
    assert (out / "td3" / "config.json").exists()
