"""Sample-efficiency metrics: threshold, first and sustained hits, both accountings."""

from __future__ import annotations

import numpy as np

from qshaping.experiments.metrics import (Curve, comparison_threshold, first_hit, steps_to_threshold, sustained_hit,
                                         threshold)


def test_threshold_between_floor_and_peak():
    assert threshold(100.0) == 80.0
    assert threshold(-100.0, floor=-1100.0) == -300.0


def test_comparison_threshold_spans_every_method_mean_curve():
    x = np.array([0, 5000, 10000])
    means = {"td3": (x, np.array([-1200.0, -800.0, -300.0])), "qshaping": (x, np.array([-1100.0, -150.0, -140.0]))}
    assert comparison_threshold(means) == (-140.0, -1200.0, threshold(-140.0, -1200.0))


def test_first_and_sustained_hits():
    x = np.array([1, 2, 3, 4, 5])
    collapse = np.array([0, 90, 10, 85, 95])  # hits at 2, falls back, holds from 4
    assert first_hit(x, collapse, 80) == 2 and sustained_hit(x, collapse, 80) == 4
    assert first_hit(x, np.zeros(5), 80) is None and sustained_hit(x, np.zeros(5), 80) is None
    assert sustained_hit(x, np.array([0, 90, 90, 90, 10]), 80) is None  # below at the end: never sustained
    assert sustained_hit(x, np.full(5, 90), 80) == 1


def test_steps_to_threshold_uses_the_mean_curve_and_both_axes():
    steps = np.array([5_000, 10_000, 15_000, 20_000])
    cost = steps + np.array([5_000, 10_000, 15_000, 15_000])  # a population of 2 keeping 1 at 15k
    a = Curve(0, steps, cost, np.array([0.0, 100, 100, 100]), None)
    b = Curve(1, steps, cost, np.array([0.0, 40, 100, 100]), None)  # mean: 0, 70, 100, 100
    r = steps_to_threshold([a, b], 80.0)
    assert (r["first_steps"], r["sustained_steps"]) == (15_000, 15_000)
    assert (r["first_cost"], r["sustained_cost"]) == (30_000, 30_000)


def test_metaworld_expert_reference_runs_on_the_eval_protocol_and_refuses_other_suites():
    import pytest

    from qshaping.config import EvalConfig
    from qshaping.experiments.reference import expert_reference
    from qshaping.tasks import TaskError

    r = expert_reference("door-close", EvalConfig(episodes=1))
    assert r.policy == "metaworld.policies.SawyerDoorCloseV3Policy" and r.episodes == 1
    assert r.success_rate == 1.0 and r.return_mean > 1000  # the scripted controller closes the door
    with pytest.raises(TaskError, match="MetaWorld only"):
        expert_reference("Pendulum-v1")


def test_mann_whitney_improvement_equals_rliables_probability_of_improvement():
    from rliable import metrics

    from qshaping.experiments.stats import mann_whitney_improvement, probability_of_improvement

    rng = np.random.default_rng(0)
    for runs_x, runs_y, tasks in [(5, 5, 4), (3, 7, 2), (10, 4, 1)]:
        # rounded so that ties occur, within a task and across methods
        x, y = np.round(rng.normal(size=(runs_x, tasks)), 1), np.round(rng.normal(size=(runs_y, tasks)), 1)
        assert np.isclose(mann_whitney_improvement(x, y), metrics.probability_of_improvement(x, y), rtol=1e-12, atol=0)
        assert mann_whitney_improvement(x, x) == 0.5 == metrics.probability_of_improvement(x, x)
    x, y = np.ones((3, 2)), np.zeros((3, 2))
    assert mann_whitney_improvement(x, y) == 1.0 and mann_whitney_improvement(y, x) == 0.0
    p, lo, hi = probability_of_improvement({"a": x, "b": y}, "a", ["a", "b"], reps=50)["b"]
    assert p == lo == hi == 1.0
