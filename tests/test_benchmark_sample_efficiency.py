"""benchmarks/sample_efficiency.py: the td3-warmup control is TD3 with a critic warm-up, and nothing else."""

from __future__ import annotations

import dataclasses
import json
import sys

from conftest import load_benchmark


def test_td3_warmup_is_td3_with_the_critic_warm_up_only(tmp_path, monkeypatch):
    from qshaping.config import load_config

    se = load_benchmark("sample_efficiency")
    out = tmp_path / "cmp"
    argv = ["sample_efficiency.py", "--task", "Pendulum-v1", "--steps", "300", "--seeds", "1", "--hidden", "16",
            "--learning-starts", "100", "--eval-every", "150", "--eval-episodes", "1", "--methods", "td3",
            "td3-warmup", "--warmup-updates", "50", "--n-step", "3", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    se.main()
    td3, warm = load_config(out / "td3" / "config.json"), load_config(out / "td3-warmup" / "config.json")
    assert (td3.td3.actor_warmup, warm.td3.actor_warmup) == (0, 50)
    assert warm.method == "td3" and warm.shaping is None and td3.td3.n_step == 3
    assert dataclasses.replace(warm, td3=dataclasses.replace(warm.td3, actor_warmup=0)) == td3
    assert set(json.loads((out / "summary.json").read_text())["results"]) == {"td3", "td3-warmup"}
