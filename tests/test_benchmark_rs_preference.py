"""benchmarks/rs_preference.py: the action preference of a reward-shaping bonus, on sets with a known answer."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from conftest import load_benchmark

from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.reward_shaping import RewardShapingSpec, write_reward_shaping


def _rs_preference():
    return load_benchmark("diagnostics/rs_preference")


def _set(states, good_a, bad_a, q=50.0) -> HeuristicSet:
    n = len(states)
    return HeuristicSet(good_states=states, good_actions=good_a, good_q=np.full(n, q),
                        bad_states=states, bad_actions=bad_a, bad_q=np.full(n, -q))


def test_a_flipped_set_pays_less_for_the_good_action_and_a_random_one_prefers_none(tmp_path):
    rng = np.random.default_rng(0)
    states = rng.uniform(-1, 1, size=(400, 3)).astype(np.float32)  # Pendulum-v1: 3-dim states, torque in [-2, 2]
    right, wrong = np.full((400, 1), 1.5, np.float32), np.full((400, 1), -1.5, np.float32)
    spec = RewardShapingSpec(base_task="Pendulum-v1", weight=1.0)
    # the library says "+1.5 is good, -1.5 is bad"; flip says the opposite; random labels random actions
    write_reward_shaping(tmp_path / "rs-flip", spec, _set(states, wrong, right))
    rand = rng.uniform(-2, 2, size=(800, 1)).astype(np.float32)
    write_reward_shaping(tmp_path / "rs-random", spec, _set(states, rand[:400], rand[400:]))
    mod = _rs_preference()
    good, bad = (states, right), (states, wrong)
    flip = mod.preference(tmp_path / "rs-flip", good, bad, n_actions=32, seed=0)
    assert flip["good"] < -25 and flip["bad"] > 25 and flip["bonus_gap"] < -0.2
    random = mod.preference(tmp_path / "rs-random", good, bad, n_actions=32, seed=0)
    assert abs(random["bonus_gap"]) < 0.25 * abs(flip["bonus_gap"])
    assert flip["n"] == random["n"] == 400


def test_main_needs_the_flipped_run_as_reference(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["rs_preference.py", str(tmp_path)])
    with pytest.raises(SystemExit, match="no rs-flip run"):
        _rs_preference().main()
