"""Reward shaping from heuristic triples: the bonus, the wrapper's pass-through, and true-reward evaluation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import crash_training, tiny_config

from qshaping.agents.evaluate import evaluate_members
from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.heuristics.pipeline import sample_states
from qshaping.reward_shaping import (HeuristicQEstimator, HeuristicRewardWrapper, RewardShapingSpec,
                                     create_reward_shaped_run, read_reward_shaping, resume_reward_shaped_run,
                                     reward_shaped_task)
from qshaping.run import Trainer, read_metrics
from qshaping.tasks import TaskError, get_task

Q = 10.0
GOOD_A, BAD_A = 1.5, -1.5


@pytest.fixture(scope="module")
def task():
    return get_task("Pendulum-v1")


@pytest.fixture(scope="module")
def hs(task):
    """Good: torque +1.5 (Q = +10) at 200 states of a seeded random rollout; bad: torque -1.5 (Q = -10) there."""
    s = sample_states(task, 200, seed=0).astype(np.float32)
    n = len(s)
    return HeuristicSet(good_states=s, good_actions=np.full((n, 1), GOOD_A, np.float32),
                        good_q=np.full(n, Q, np.float32), bad_states=s.copy(),
                        bad_actions=np.full((n, 1), BAD_A, np.float32), bad_q=np.full(n, -Q, np.float32))


def test_estimate_follows_the_triples_and_fades_far_from_them(task, hs):
    low, high = task.action_bounds()
    est = HeuristicQEstimator(hs, low, high)
    s = hs.good_states[:20]
    q_good = est(s, np.full((20, 1), GOOD_A))
    q_bad = est(s, np.full((20, 1), BAD_A))
    assert np.all(q_good > 0.8 * Q) and np.all(q_good <= Q + 1e-6)
    assert np.all(q_bad < -0.8 * Q) and np.all(q_bad >= -Q - 1e-6)
    far = est(np.array([[1.0, 0.0, 500.0]]), np.array([[GOOD_A]]))  # angular velocity far outside the set
    assert abs(far[0]) < 1e-3 * Q


def test_wrapper_adds_the_bonus_and_passes_everything_else_through(task, hs):
    weight, gamma = 2.0, 0.99
    shaped = HeuristicRewardWrapper(task.make(), hs, weight, gamma)
    plain = task.make()
    o1, _ = shaped.reset(seed=0)
    o2, _ = plain.reset(seed=0)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(1)
    signs = []
    for t in range(200):  # a whole episode: truncation at 200 must pass through too
        a = np.array([GOOD_A if t % 2 == 0 else BAD_A], np.float32) if t < 20 else rng.uniform(-2, 2, 1).astype(
            np.float32)
        expected = weight * (1 - gamma) * shaped.estimator(o1[None], a[None])[0]
        o1, r1, term1, trunc1, info = shaped.step(a)
        o2, r2, term2, trunc2, _ = plain.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert (term1, trunc1) == (term2, trunc2)
        assert info["true_reward"] == pytest.approx(r2)
        assert info["heuristic_bonus"] == pytest.approx(expected)
        assert r1 == pytest.approx(r2 + expected)
        if t < 20:
            signs.append(np.sign(info["heuristic_bonus"]))
    assert trunc1 and not term1
    assert signs == [1.0, -1.0] * 10  # positive near good triples, negative near bad ones


def test_shaped_task_builds_and_steps(task, hs):
    shaped = reward_shaped_task(task, hs, weight=1.0)
    assert shaped.id == "Pendulum-v1+rs" and shaped.obs_dim == task.obs_dim and shaped.act_dim == task.act_dim
    env = shaped.make()
    obs, _ = env.reset(seed=3)
    obs2, r, term, trunc, info = env.step(np.array([GOOD_A], np.float32))
    assert obs2.shape == (3,) and np.isfinite(r) and "heuristic_bonus" in info
    assert r == pytest.approx(info["true_reward"] + info["heuristic_bonus"])


def test_shaped_run_trains_on_shaped_reward_but_evaluates_on_the_true_one(task, hs, tmp_path):
    weight = 1000.0  # a bonus of up to 100 per step: shaped and true returns could not be confused
    spec = RewardShapingSpec(base_task=task.id, weight=weight, source="test")
    run = tmp_path / "rs"
    cfg = tiny_config(steps=300)
    tr = create_reward_shaped_run(cfg, run, spec, hs)
    assert tr.cfg.task == "Pendulum-v1+rs" and tr.eval_task.id == task.id
    shaped = tr.task
    tr.train()
    step, res = tr.last_eval
    assert step == 300
    true = evaluate_members(tr.agent.act, [task.make()], tr.scaler, cfg.eval.episodes, cfg.eval.seed)
    fake = evaluate_members(tr.agent.act, [shaped.make()], tr.scaler, cfg.eval.episodes, cfg.eval.seed)
    np.testing.assert_allclose(res.return_mean, true.return_mean)
    assert not np.allclose(fake.return_mean, true.return_mean)
    assert float(read_metrics(run)[-1]["return_mean"]) == pytest.approx(float(true.return_mean[0]))

    # The folder alone rebuilds the shaped task (and the true eval task); a plain Trainer refuses it.
    back_spec, back_hs = read_reward_shaping(run)
    assert back_spec == spec and np.array_equal(back_hs.good_actions, hs.good_actions)
    again = resume_reward_shaped_run(run)
    assert again.task.id == shaped.id and again.eval_task.id == task.id
    np.testing.assert_allclose(again.evaluate().return_mean, true.return_mean, rtol=1e-5)
    with pytest.raises(TaskError):
        Trainer.resume(run)


def test_bad_arguments_are_refused(task, hs):
    low, high = task.action_bounds()
    with pytest.raises(ValueError):
        HeuristicQEstimator(hs, low, high, k=0)
    with pytest.raises(ValueError):
        HeuristicRewardWrapper(task.make(), hs, weight=float("nan"))
    empty = dataclasses.replace(hs, good_states=hs.good_states[:0], good_actions=hs.good_actions[:0],
                                good_q=hs.good_q[:0], bad_states=hs.bad_states[:0], bad_actions=hs.bad_actions[:0],
                                bad_q=hs.bad_q[:0])
    with pytest.raises(ValueError):
        HeuristicQEstimator(empty, low, high)


def test_shaped_run_resumes_mid_episode_like_an_uninterrupted_one(task, hs, tmp_path):
    spec = RewardShapingSpec(base_task=task.id, weight=50.0)
    cfg = tiny_config(steps=300, population=2)
    create_reward_shaped_run(cfg, tmp_path / "full", spec, hs).train()
    # last checkpoint at 100: resuming replays 100 actions through the wrapper
    crash_training(create_reward_shaped_run(cfg, tmp_path / "crashed", spec, hs), 150)
    resumed = resume_reward_shaped_run(tmp_path / "crashed")
    assert resumed.t == 100
    resumed.train()
    assert read_metrics(tmp_path / "crashed") == read_metrics(tmp_path / "full")


def test_reward_shaping_method_trains_resumes_and_keeps_the_true_reward_for_evaluation(tmp_path):
    """`--method reward-shaping --heuristic SPEC`: one program, its set on the random-action states, the bonus
    on every training step; evaluation on the true reward; a killed run resumes to the uninterrupted numbers."""
    from conftest import crash_training

    from qshaping import cli
    from qshaping.methods import create_run, resume_run
    from qshaping.run import read_metrics

    p = cli.build_parser()
    cfg = cli.config_from_args(p.parse_args(
        ["train", "--task", "Pendulum-v1", "--method", "reward-shaping", "--heuristic", "corrupt:flip:library",
         "--steps", "400", "--hidden", "16", "16", "--batch-size", "16", "--learning-starts", "100",
         "--eval-every", "200", "--eval-episodes", "1", "--rs-n-states", "200", "--rs-weight", "10",
         "--checkpoint-every", "100"]))
    assert (cfg.reward_shaping.heuristic, cfg.reward_shaping.weight, cfg.shaping) == ("corrupt:flip:library", 10.0, None)
    full = create_run(cfg, tmp_path / "full")
    full.train()
    assert full.cfg.task == "Pendulum-v1+rs" and full.eval_task.id == "Pendulum-v1"
    assert (tmp_path / "full" / "reward_shaping" / "program.py").exists()
    assert (tmp_path / "full" / "heuristic" / "records").is_dir()  # the provider's records
    crash_training(create_run(cfg, tmp_path / "crashed"), 333)
    resume_run(tmp_path / "crashed").train()
    assert read_metrics(tmp_path / "crashed") == read_metrics(tmp_path / "full")
    from qshaping.reward_shaping import HeuristicRewardWrapper

    wrapped = lambda env: any(isinstance(e, HeuristicRewardWrapper) for e in _chain(env))  # noqa: E731
    assert all(wrapped(e) for e in full.envs.envs) and not any(wrapped(e) for e in full._eval_envs)


def _chain(env):
    """An env and every env it wraps."""
    while env is not None:
        yield env
        env = getattr(env, "env", None)


def test_relabelling_refits_the_bonus_on_the_members_states_and_resumes_after_a_kill(tmp_path):
    """`--rs-relabel-at`: at each step the program labels the members' visited states again, the bonus is refit
    on every set so far (the set and its step are in the folder, the phase in events.jsonl), and runs killed
    before and after a relabelling resume to the uninterrupted run's numbers."""
    from conftest import crash_training

    from qshaping import cli
    from qshaping.methods import create_run, event_log, resume_run
    from qshaping.reward_shaping.heuristic_reward import relabel_set_path

    cfg = cli.config_from_args(cli.build_parser().parse_args(
        ["train", "--task", "Pendulum-v1", "--method", "reward-shaping", "--heuristic", "library",
         "--steps", "400", "--hidden", "16", "16", "--batch-size", "16", "--learning-starts", "100",
         "--eval-every", "200", "--eval-episodes", "1", "--rs-n-states", "150", "--rs-weight", "10",
         "--checkpoint-every", "100", "--rs-relabel-at", "200", "300"]))
    assert cfg.reward_shaping.relabel_at == (200, 300)
    full = create_run(cfg, tmp_path / "full")
    first = full.task.maker.estimator.n_triples
    full.train()
    steps = [int(HeuristicSet.load(relabel_set_path(tmp_path / "full", i)).provenance["step"]) for i in (1, 2)]
    assert steps == [200, 300]
    phases = [e for e in event_log(tmp_path / "full") if e["event"].startswith("relabel")]
    assert len(phases) == 2 and full.task.maker.estimator.n_triples > first
    crash_training(create_run(cfg, tmp_path / "crashed"), 250)  # resumes at 200, after the first relabelling
    crash_training(resume_run(tmp_path / "crashed"), 333)  # resumes at 300, after the second
    resumed = resume_run(tmp_path / "crashed")
    assert resumed.t == 300 and resumed.task.maker.estimator.n_triples == full.task.maker.estimator.n_triples
    resumed.train()
    assert read_metrics(tmp_path / "crashed") == read_metrics(tmp_path / "full")


def test_relabelling_before_the_first_set_is_refused_and_metaworld_relabels_at_q_shapings_phases():
    from qshaping.config import ConfigError
    from qshaping.recipes import default_config

    with pytest.raises(ConfigError, match="relabel_at"):
        default_config("Pendulum-v1", "reward-shaping", reward_shaping={"relabel_at": (5_000,)})
    with pytest.raises(ConfigError, match="increasing"):
        default_config("Pendulum-v1", "reward-shaping", reward_shaping={"relabel_at": (9_000, 7_000)})
    assert default_config("Pendulum-v1", "reward-shaping").reward_shaping.relabel_at == ()
    mw_rs = default_config("door-close", "reward-shaping").reward_shaping
    mw_qs = default_config("door-close", "qshaping").shaping
    assert mw_rs.relabel_at == mw_qs.at[1:] and len(mw_rs.relabel_at) == 3
