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
    assert (td3.experimental.actor_warmup, warm.experimental.actor_warmup) == (0, 50)
    assert warm.method == "td3" and warm.shaping is None and td3.td3.n_step == 3
    assert dataclasses.replace(warm, experimental=td3.experimental) == td3
    assert set(json.loads((out / "summary.json").read_text())["results"]) == {"td3", "td3-warmup"}


def test_the_comparison_runs_on_the_tasks_recipe_and_qshaping_keeps_k_of_p():
    """The benchmark builds its configs as `qshaping train` does: the MetaWorld recipe for every method."""
    import argparse

    from qshaping.options import add_run_options

    se = load_benchmark("sample_efficiency")
    ap = argparse.ArgumentParser()
    add_run_options(ap, exclude=("method",))
    args = ap.parse_args(["--task", "door-close", "--steps", "1000", "--population", "4"])
    args.seeds, args.warmup_updates = 2, 10
    td3, qs = se.method_config("td3", args), se.method_config("qshaping", args)
    assert (td3.td3.n_step, td3.td3.policy_delay, td3.population, td3.selection) == (20, 8, 2, None)
    assert qs.td3 == td3.td3 and qs.population == 4 and qs.selection.keep == 2
    assert qs.shaping.at == (5000, 7500, 10000, 12500) and not qs.shaping.q_shaping
