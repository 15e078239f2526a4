"""benchmarks/diagnostics/eq2_timeline.py: the Eq. 2 weight it records is the one the run's updates use."""

from __future__ import annotations

import json
import sys

import numpy as np
from conftest import load_benchmark, tiny_config

from qshaping.algorithm import QShaping
from qshaping.config import ShapingConfig
from qshaping.methods import create_run

GATED = ShapingConfig(heuristic="library", at=(200, 300), actor_hold=50, anneal_steps=200, anneal_gate=0.8,
                      n_states=64, q_steps=20, policy_steps=20, batch_size=16, trust_episodes=0)


def test_recorded_weights_match_the_updates_control(tmp_path):
    mod = load_benchmark("diagnostics/eq2_timeline")
    tr = create_run(tiny_config(method="qshaping", shaping=GATED, steps=700), tmp_path / "run")
    rows = mod.record(tr)
    hook = next(h for h in tr.hooks if isinstance(h, QShaping))
    recorded = hook.update_control
    controls = []
    hook.update_control = lambda t: controls.append(recorded(t)) or controls[-1]
    tr.prepare()
    tr.train()
    assert len(rows) == len(controls) == 700 - tr.cfg.td3.learning_starts
    for (step, held, w, _), c in zip(rows, controls):
        moves = np.atleast_1d(c.train_actor)  # a held actor takes no step, so its Eq. 2 term does nothing
        assert (c.actor_extra is not None and bool(moves.any())) == bool((w > 0).any()), step
        assert np.array_equal(held, ~np.atleast_1d(c.train_actor)), step
    by_step = {r[0]: r for r in rows}
    assert by_step[230][1].all() and by_step[230][2].max() == 0  # held after the phase at 200: no Eq. 2
    assert 0.5 < by_step[260][2][0] < 0.75  # released at 250 with clock 50 of 200: weight 1 - clock / 200
    assert by_step[700][2].max() == 0  # the clock has passed anneal_steps (it ran on, or back and on again)


def test_the_retrained_run_is_the_original_and_its_timeline_is_printed(tmp_path, monkeypatch, capsys):
    orig = create_run(tiny_config(method="qshaping", shaping=GATED, steps=600), tmp_path / "orig")
    orig.prepare()
    orig.train()
    monkeypatch.setattr(sys, "argv", ["eq2_timeline.py", str(tmp_path / "orig"), "--until", "600", "--bin", "100",
                                      "--out", str(tmp_path / "re")])
    load_benchmark("diagnostics/eq2_timeline").main()
    out = capsys.readouterr().out
    assert "the retrained run is the original trajectory" in out
    rows = {line.split()[0]: line.split()[1] for line in out.splitlines() if line.strip()[:1].isdigit()
            and "-" in line.split()[0]}
    assert rows["101-200"] == "0.00/0.00/0.000/-"  # before the first phase: nothing
    held, on, _, _ = rows["201-300"].split("/")
    assert float(held) == 0.5 and float(on) == 0.5  # 50 held updates after the phase at 200, then Eq. 2



def test_set_retrains_with_the_change_and_says_where_the_pair_parts(tmp_path, monkeypatch, capsys):
    orig = create_run(tiny_config(method="qshaping", shaping=GATED, steps=400), tmp_path / "orig")
    orig.prepare()
    orig.train()
    monkeypatch.setattr(sys, "argv", ["eq2_timeline.py", str(tmp_path / "orig"), "--until", "400",
                                      "--out", str(tmp_path / "re"), "--set", "td3.exploration_noise=0.5"])
    load_benchmark("diagnostics/eq2_timeline").main()
    out = capsys.readouterr().out
    # the noise acts from learning_starts (100): the evaluation at 200 is the first that can differ
    assert "equal to the original up to step none; different from step 200" in out
    assert json.loads((tmp_path / "re" / "config.json").read_text())["td3"]["exploration_noise"] == 0.5
