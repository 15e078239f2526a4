"""Q-shaping end to end on a tiny budget: phases, selection, honest step accounting, resume in every phase."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import pytest
from conftest import Crash, crash_training, tiny_config

from qshaping import algorithm, cli, program
from qshaping.agents.td3 import PopulationTD3
from qshaping.algorithm import PRE_SHAPING_ACTORS, QShaping
from qshaping.config import ExperimentalConfig, SelectionConfig, ShapingConfig, TD3Config
from qshaping.heuristics.library import library_path
from qshaping.methods import create_run, event_log, hooks_for
from qshaping.program import HEURISTIC_DIR, store_program
from qshaping.recipes import RECIPES
from qshaping.run import RunError, Trainer, read_metrics
from qshaping.shaping import phases


def qs_config(**over):
    shaping = ShapingConfig(at=(200,), q_steps=30, policy_steps=30, batch_size=32, anneal_steps=100, n_states=300,
                            actor_hold=50)
    base = dict(method="qshaping", population=4, steps=600, shaping=shaping, selection=SelectionConfig(at=400, keep=2))
    base.update(over)
    return tiny_config(**base)


def qs(tr: Trainer) -> QShaping:
    """The run's Q-shaping hook."""
    return next(h for h in tr.hooks if isinstance(h, QShaping))


def create(cfg, path):
    tr = Trainer.create(cfg, path, hooks_for(cfg))
    store_program(path, library_path(cfg.task).read_text())
    return tr


def test_phases_selection_and_accounting(full_run):
    rows = read_metrics(full_run)
    log = event_log(full_run)
    assert [e["event"] for e in log] == ["shaping0", "selection"]
    shaping, selection = log
    assert shaping["step"] == 200 and shaping["n_good"] > 0 and len(shaping["eval_after"]) == 4
    assert shaping["q_shaping_loss"] and shaping["policy_shaping_loss"]
    at400 = {int(r["member"]): float(r["return_mean"]) for r in rows if r["step"] == "400"}
    best2 = sorted(sorted(at400, key=lambda m: -at400[m])[:2])
    assert selection["kept"] == best2 and sorted(selection["dropped"]) == sorted(set(at400) - set(best2))
    final = [r for r in rows if r["step"] == "600"]
    assert sorted(int(r["member"]) for r in final) == best2  # dropped members keep their earlier rows only
    assert {int(r["member"]) for r in rows if r["step"] == "200"} == {0, 1, 2, 3}
    # honest accounting: every member's steps count, the dropped ones' too
    assert all(int(r["total_env_steps"]) == 4 * 400 + 2 * 200 for r in final)
    assert (full_run / HEURISTIC_DIR / "shaping0.npz").exists()
    # which isolation ran the program: in provenance.json and with the heuristic set
    import json

    from qshaping.heuristics.heuristic_set import HeuristicSet
    assert json.loads((full_run / "provenance.json").read_text())["sandbox"]["os_sandbox"] == "bubblewrap"
    assert HeuristicSet.load(full_run / HEURISTIC_DIR / "shaping0.npz").provenance["isolation"]["os_sandbox"] == "bubblewrap"


def test_baseline_with_the_same_selection(tmp_path):
    cfg = tiny_config(population=3, steps=400, selection=SelectionConfig(at=200, keep=1))
    Trainer.create(cfg, tmp_path / "b", hooks_for(cfg)).train()
    assert [e["event"] for e in event_log(tmp_path / "b")] == ["selection"]
    assert len([r for r in read_metrics(tmp_path / "b") if r["step"] == "400"]) == 1


def _crash(monkeypatch, trainer, where) -> None:
    """Run ``trainer`` until it 'crashes' at a step (int), inside shaping, or inside selection."""
    if isinstance(where, int):
        crash_training(trainer, where)
        return
    if where == "shaping":
        real = phases.shape

        def boom(*a, **k):
            real(*a, **k)
            raise Crash()
        monkeypatch.setattr(algorithm, "shape", boom)
    elif where == "selection":
        def boom(self, index):
            raise Crash()
        monkeypatch.setattr(Trainer, "select_members", boom)
    with pytest.raises(Crash):
        trainer.train()


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("qs") / "full"
    create(qs_config(), path).train()
    return path


@pytest.mark.parametrize("where", [150, "shaping", 333, "selection", 555])
def test_resume_in_every_phase_equals_uninterrupted(tmp_path, monkeypatch, where, full_run):
    cfg = qs_config()
    with monkeypatch.context() as m:
        _crash(m, create(cfg, tmp_path / "crashed"), where)

    def no_provider(*a, **k):
        raise AssertionError("the provider was asked again on resume")
    monkeypatch.setattr(program, "obtain_program", no_provider)
    Trainer.resume(tmp_path / "crashed", hooks_for).train()
    assert read_metrics(tmp_path / "crashed") == read_metrics(full_run)
    assert event_log(tmp_path / "crashed") == event_log(full_run)


def test_extending_a_run_before_its_selection_equals_the_longer_run(tmp_path, full_run):
    """A 400-step Q-shaping run (shaped, annealing, selection due at 400) extended to 600."""
    create(qs_config(steps=400), tmp_path / "ext").train()
    Trainer.resume(tmp_path / "ext", hooks_for, steps=600).train()
    assert read_metrics(tmp_path / "ext") == read_metrics(full_run)
    assert event_log(tmp_path / "ext") == event_log(full_run)


def test_cli_ablation_flags_build_the_right_config():
    p = cli.build_parser()
    base = ["train", "--task", "Pendulum-v1", "--method", "qshaping", "--steps", "100"]
    cfg = cli.config_from_args(p.parse_args(base))
    assert cfg.population == 20 and cfg.selection == SelectionConfig(at=15_000, keep=10)
    assert cfg.shaping == ShapingConfig()  # what train runs on a classic task is the config's own default
    cfg = cli.config_from_args(p.parse_args(base + ["--no-q-shaping", "--no-policy-shaping", "--no-selection"]))
    assert (cfg.shaping.q_shaping, cfg.shaping.policy_shaping, cfg.selection) == (False, False, None)
    cfg = cli.config_from_args(p.parse_args(base + ["--actor-hold", "0", "--anneal-q-balance", "2.5",
                                                    "--shape-at", "5000", "7500", "--anneal-gate", "0.8",
                                                    "--trust-episodes", "0", "--trust-margin", "0.5",
                                                    "--shaping-batch-size", "64", "--batch-size", "128"]))
    assert (cfg.shaping.actor_hold, cfg.shaping.anneal_q_balance, cfg.shaping.anneal_gate) == (0, 2.5, 0.8)
    assert (cfg.shaping.trust_episodes, cfg.shaping.trust_margin, cfg.shaping.at) == (0, 0.5, (5000, 7500))
    assert (cfg.shaping.batch_size, cfg.td3.batch_size) == (64, 128)
    td3 = cli.config_from_args(p.parse_args(["train", "--population", "6", "--keep", "2", "--steps", "100",
                                             "--n-step", "3"]))
    assert td3.td3.n_step == 3 and cli.config_from_args(p.parse_args(base)).td3.n_step == 1
    assert td3.method == "td3" and td3.shaping is None and td3.selection.keep == 2


def test_every_config_field_with_help_has_exactly_one_flag_and_set_reaches_the_rest():
    from qshaping.options import FLAGGED, SECTIONS, _fields, flag_name

    p = cli.build_parser()
    train = next(a for a in p._subparsers._group_actions[0].choices.values() if a.prog.endswith("train"))
    flags = {s for a in train._actions for s in a.option_strings}
    for section in FLAGGED:
        for f in _fields(section):
            assert flag_name(section, f) in flags, (section, f.name)
    assert not any(f.name.replace("_", "-") in " ".join(flags) for f in _fields("experimental"))
    cfg = cli.config_from_args(p.parse_args(["train", "--set", "experimental.actor_warmup=1500",
                                             "--set", "td3.tau=0.01", "--set", "shaping.heuristic=file:x.py",
                                             "--method", "qshaping"]))
    assert (cfg.experimental.actor_warmup, cfg.td3.tau, cfg.shaping.heuristic) == (1500, 0.01, "file:x.py")
    from qshaping.config import ConfigError
    with pytest.raises(ConfigError, match="no field 'warmup'"):
        cli.config_from_args(p.parse_args(["train", "--set", "experimental.warmup=3"]))
    with pytest.raises(ConfigError, match="SECTION.FIELD=VALUE"):
        cli.config_from_args(p.parse_args(["train", "--set", "tau=0.01"]))
    from qshaping.config import _NESTED
    assert SECTIONS == _NESTED  # every section of config.json is reachable by --set


def test_metaworld_tasks_default_to_their_recipe_under_the_users_options():
    p = cli.build_parser()
    base = ["train", "--task", "door-close", "--method", "qshaping", "--steps", "100"]
    sc = cli.config_from_args(p.parse_args(base)).shaping
    assert sc == ShapingConfig(**RECIPES["metaworld"].shaping)
    assert (sc.at, sc.q_shaping, sc.anneal_q_balance, sc.anneal_gate) == ((5000, 7500, 10000, 12500), False, 2.5, 0.8)
    sc = cli.config_from_args(p.parse_args(base + ["--shape-at", "5000", "--q-shaping", "--anneal-gate", "0"])).shaping
    assert (sc.at, sc.q_shaping, sc.anneal_gate, sc.anneal_q_balance) == ((5000,), True, 0.0, 2.5)
    gym = cli.config_from_args(p.parse_args(["train", "--task", "Pendulum-v1", "--method", "qshaping"])).shaping
    assert gym == ShapingConfig()


@pytest.mark.parametrize("method", ["td3", "qshaping", "ddpg"])
def test_metaworld_runs_share_the_tasks_td3_backbone_under_the_users_options(method):
    p = cli.build_parser()
    base = ["train", "--task", "window-close", "--method", method, "--steps", "100"]
    td3 = cli.config_from_args(p.parse_args(base)).td3
    ref = TD3Config.ddpg() if method == "ddpg" else TD3Config()
    assert td3.n_step == 20 and td3.policy_delay == (1 if method == "ddpg" else 8)
    assert dataclasses.replace(td3, n_step=ref.n_step, policy_delay=ref.policy_delay) == ref  # nothing else moves
    mine = cli.config_from_args(p.parse_args(base + ["--n-step", "1", "--policy-delay", "2"])).td3
    assert (mine.n_step, mine.policy_delay) == (1, 2)
    gym = cli.config_from_args(p.parse_args(["train", "--task", "Pendulum-v1", "--method", method])).td3
    assert gym == ref


def test_critic_warmup_holds_every_actor_for_its_first_updates_and_dpg_starts_with_a_fresh_adam(tmp_path):
    """experimental.actor_warmup: the first N TD updates leave the actors (and their Adam) untouched while the
    critics and all targets learn; then the actor moves every policy_delay updates, its Adam at step 1."""
    cfg = tiny_config(steps=140, experimental=ExperimentalConfig(actor_warmup=10))
    tr = Trainer.create(cfg, tmp_path / "w", hooks_for(cfg))
    while tr.t < cfg.td3.learning_starts:
        tr.step()
    actor_moved, target_moved = [], []
    for _ in range(16):
        actor = [p.detach().clone() for p in tr.agent.actor.parameters()]
        target = [p.detach().clone() for p in tr.agent.q1_target.parameters()]
        tr.step()
        actor_moved.append(not all(torch.equal(a, b) for a, b in zip(actor, tr.agent.actor.parameters())))
        target_moved.append(not all(torch.equal(a, b) for a, b in zip(target, tr.agent.q1_target.parameters())))
        if tr.agent.n_updates == 12:
            assert {float(st["step"]) for st in tr.agent.actor_opt.state.values()} == {1.0}
    assert [i + 1 for i, m in enumerate(actor_moved) if m] == [12, 14, 16]
    assert [i + 1 for i, m in enumerate(target_moved) if m] == list(range(2, 17, 2))


def test_ablated_phases_leave_the_networks_alone(tmp_path):
    sc = ShapingConfig(at=(200,), q_steps=30, policy_steps=30, q_shaping=False, policy_shaping=False, n_states=300)
    cfg = qs_config(shaping=sc, selection=None, steps=200, population=2)
    tr = create(cfg, tmp_path / "a")
    tr.train()
    online = lambda: [p for net in (tr.agent.actor, tr.agent.q1, tr.agent.q2) for p in net.parameters()]  # noqa: E731
    before = [p.detach().clone() for p in online()]
    qs(tr).shaping_phase(tr, "shaping0", 200)
    assert all(np.array_equal(a.numpy(), b.detach().numpy()) for a, b in zip(before, online()))


def test_actor_hold_moves_only_the_critics_after_shaping(tmp_path):
    """For ``actor_hold`` updates after a shaping phase the actor stays exactly the shaped one; then it learns."""
    sc = ShapingConfig(at=(200,), q_steps=30, policy_steps=30, batch_size=32, anneal_steps=100, n_states=300,
                       actor_hold=60)
    cfg = qs_config(shaping=sc, selection=None, steps=300, population=2)
    tr = create(cfg, tmp_path / "h")
    crash_training(tr, 201)  # through the shaping phase at 200 and one update after it
    assert [e["event"] for e in event_log(tmp_path / "h")] == ["shaping0"]
    actor = [p.detach().clone() for p in tr.agent.actor.parameters()]
    critic = [p.detach().clone() for p in tr.agent.q1.parameters()]
    while tr.t < 260:
        tr.step()
        assert qs(tr).actor_held(tr)
        assert all(torch.equal(a, b) for a, b in zip(actor, tr.agent.actor.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(critic, tr.agent.q1.parameters()))
    while tr.t < 264:
        tr.step()
    assert not qs(tr).actor_held(tr)
    assert not all(torch.equal(a, b) for a, b in zip(actor, tr.agent.actor.parameters()))


def test_curves_after_shaping_use_the_shaping_evaluation(full_run):
    from qshaping.experiments.metrics import run_curves

    shaping = event_log(full_run)[0]
    before = {c.member: c for c in run_curves(full_run, final_only=False)}
    after = {c.member: c for c in run_curves(full_run, final_only=False, after_shaping=True)}
    for i, m in enumerate(shaping["members"]):
        k = int(np.flatnonzero(before[m].steps == 200)[0])
        assert after[m].returns[k] == pytest.approx(shaping["eval_after"][i])
        others = np.arange(len(before[m].returns)) != k
        assert np.array_equal(after[m].returns[others], before[m].returns[others])
        assert np.array_equal(after[m].cost, before[m].cost)  # same env steps


def test_gated_annealing_runs_each_clock_back_while_the_return_is_below_the_holds(tmp_path):
    """anneal_gate 0.8: after the hold a member's clock advances while its recent return is >= its hold
    return minus 20% of its size, and runs back (not below the hold's end) while it is below."""
    sc = ShapingConfig(at=(200,), q_steps=10, policy_steps=10, batch_size=32, anneal_steps=300, n_states=300,
                       actor_hold=60, anneal_gate=0.8)
    tr = create(qs_config(shaping=sc, selection=None, steps=400, population=2), tmp_path / "g")
    crash_training(tr, 201)  # shaped at 200: step 201 is the first update of the hold
    qs(tr)._advance_gate(tr, [(0, -100.0, 200), (1, -300.0, 200)])  # hold returns: thresholds -120 and -360
    assert qs(tr).anneal_clock(tr).tolist() == [1.0, 1.0]  # during the hold: the step count
    tr.t = 270  # past the hold (60)
    qs(tr)._advance_gate(tr, [])  # no episode since the release yet: the clocks run
    assert qs(tr).anneal_clock(tr).tolist() == [61.0, 61.0]
    qs(tr)._advance_gate(tr, [(0, -150.0, 200), (1, -350.0, 200)])  # member 0 below its threshold, member 1 not
    assert qs(tr).anneal_clock(tr).tolist() == [60.0, 62.0]
    qs(tr)._advance_gate(tr, [])
    assert qs(tr).anneal_clock(tr).tolist() == [60.0, 63.0]  # never below the hold's end
    qs(tr)._advance_gate(tr, [(0, -50.0, 200), (0, -50.0, 200)])  # mean of the last 3: -83 >= -120
    assert qs(tr).anneal_clock(tr).tolist() == [61.0, 64.0]
    tr.save_checkpoint()  # the clocks and returns are part of the run's state
    resumed = Trainer.resume(tmp_path / "g", hooks_for)
    assert qs(resumed).anneal_clock(resumed).tolist() == [61.0, 64.0]


def test_resume_during_gated_annealing(tmp_path):
    sc = ShapingConfig(at=(200,), q_steps=30, policy_steps=30, batch_size=32, anneal_steps=250, n_states=300,
                       actor_hold=210, anneal_gate=0.9)
    cfg = qs_config(shaping=sc, selection=None, population=2)
    create(cfg, tmp_path / "full").train()
    crash_training(create(cfg, tmp_path / "crashed"), 433)
    Trainer.resume(tmp_path / "crashed", hooks_for).train()
    assert read_metrics(tmp_path / "crashed") == read_metrics(tmp_path / "full")


def _member_rows(ag: PopulationTD3, m: int) -> list[torch.Tensor]:
    """Member ``m``'s rows of the actor's weights and the actor's Adam moments."""
    rows = []
    for p in ag.actor.parameters():
        rows.append(p.detach()[m].clone())
        rows += [v[m].clone() for v in ag.actor_opt.state.get(p, {}).values() if v.dim() > 0]
    return rows


def test_a_held_member_mask_freezes_those_actors_and_leaves_the_others_as_if_alone():
    def agent():
        return PopulationTD3(TD3Config(hidden=(8,), policy_delay=1), 3, 1,
                             [torch.Generator().manual_seed(s) for s in (0, 1)], np.full(3, -1.0), np.full(3, 1.0))
    torch.manual_seed(0)
    batch = {"obs": torch.randn(2, 16, 3), "actions": torch.rand(2, 16, 1) * 2 - 1, "rewards": torch.randn(2, 16),
             "next_obs": torch.randn(2, 16, 3), "terminated": torch.zeros(2, 16)}
    masked, free = agent(), agent()
    for k in range(3):
        free.update(batch, [torch.Generator().manual_seed(k) for _ in range(2)])
        masked.update(batch, [torch.Generator().manual_seed(k) for _ in range(2)], train_actor=True)
    held_before = _member_rows(masked, 1)
    for k in range(3, 6):
        free.update(batch, [torch.Generator().manual_seed(k) for _ in range(2)])
        masked.update(batch, [torch.Generator().manual_seed(k) for _ in range(2)], train_actor=np.array([True, False]))
    assert all(torch.equal(a, b) for a, b in zip(held_before, _member_rows(masked, 1)))  # weights and moments
    assert all(torch.equal(a, b) for a, b in zip(_member_rows(free, 0), _member_rows(masked, 0)))
    assert not all(torch.equal(a, b) for a, b in zip(_member_rows(free, 1), _member_rows(masked, 1)))


def test_trust_check_releases_the_members_whose_shaped_episodes_do_not_beat_the_random_ones(tmp_path):
    """trust_episodes 2: a member whose shaped episodes are not above mean + 1 std of its episodes before
    shaping loses trust: its actor is released from the hold, its annealed terms weigh 0, it is logged."""
    sc = ShapingConfig(at=(200,), q_steps=10, policy_steps=10, batch_size=32, anneal_steps=300, n_states=300,
                       actor_hold=100, trust_episodes=2)
    tr = create(qs_config(shaping=sc, selection=None, steps=400, population=2), tmp_path / "t")
    crash_training(tr, 201)  # shaped at 200; the episode that ended at 200 was recorded as "before"
    assert sorted(qs(tr).state.pre_returns) == ["0", "1"] and not qs(tr).state.trusted
    qs(tr).state.pre_returns = {"0": [-1300.0, -1100.0], "1": [-1300.0, -1100.0]}  # bar: -1200 + 100 = -1100
    tr.t = 202
    qs(tr)._trust_check(tr, [(0, -900.0, 1), (1, -1050.0, 1), (1, -1300.0, 400)])  # the last began before shaping
    assert qs(tr).trusted(tr).tolist() == [True, True]  # one shaped episode each: no verdict yet
    shaped_actor = [p.detach().clone() for p in tr.agent.actor.parameters()]
    qs(tr)._trust_check(tr, [(0, -800.0, 1), (1, -1200.0, 1)])  # means: -850 (trusted) and -1125 (not above -1100)
    assert qs(tr).trusted(tr).tolist() == [True, False] and (qs(tr).actor_held(tr) & qs(tr).trusted(tr)).tolist() == [True, False]
    # member 1 has its actor from before shaping back (weights and Adam moments); member 0 keeps its shaped one
    pre = torch.load(tmp_path / "t" / PRE_SHAPING_ACTORS, weights_only=True)
    for p, old, (value, moments) in zip(tr.agent.actor.parameters(), shaped_actor, pre["rows"]):
        assert torch.equal(p[1], value[1]) and not torch.equal(p[1], old[1]) and torch.equal(p[0], old[0])
        assert moments and all(torch.equal(v[1], moments[k][1]) for k, v in tr.agent.actor_opt.state[p].items()
                               if v.dim() > 0)
    assert all(torch.equal(a[1], v[1]) for a, (v, _) in zip(tr.agent.actor_target.parameters(),
                                                           pre["rows"][len(shaped_actor):]))
    log = [e for e in tr.event_log if e["event"] == "trust"]
    assert [(e["member"], e["trusted"], e["bar"]) for e in log] == [(0, True, -1100.0), (1, False, -1100.0)]
    actor_extra = qs(tr)._annealed_eq2(tr).actor_extra(tr.t, tr.rng_buffer, None, qs(tr).trusted(tr))
    w = actor_extra()
    assert w[0] > 0 and w[1] == 0  # the untrusted member's Eq. 2 anchor is off
    held0, free1 = _member_rows(tr.agent, 0), _member_rows(tr.agent, 1)
    for _ in range(4):
        tr.step()
    assert all(torch.equal(a, b) for a, b in zip(held0, _member_rows(tr.agent, 0)))
    assert not all(torch.equal(a, b) for a, b in zip(free1, _member_rows(tr.agent, 1)))
    tr.save_checkpoint()
    resumed = Trainer.resume(tmp_path / "t", hooks_for)
    assert qs(resumed).trusted(resumed).tolist() == [True, False]



def test_when_every_member_fails_the_trust_check_the_actors_adam_starts_afresh(tmp_path):
    """All members back on their pre-shaping actor: a fresh Adam (no moments, step 0), as TD3's first update."""
    sc = ShapingConfig(at=(200,), q_steps=10, policy_steps=10, batch_size=32, anneal_steps=300, n_states=300,
                       actor_hold=100, trust_episodes=1)
    tr = create(qs_config(shaping=sc, selection=None, steps=400, population=2), tmp_path / "t")
    crash_training(tr, 201)
    qs(tr).state.pre_returns = {"0": [-1300.0, -1100.0], "1": [-1300.0, -1100.0]}
    tr.t = 202
    qs(tr)._trust_check(tr, [(0, -1500.0, 1)])
    assert qs(tr).trusted(tr).tolist() == [False, True] and tr.agent.actor_opt.state  # member 1 keeps its Adam state
    qs(tr)._trust_check(tr, [(1, -1500.0, 1)])
    assert qs(tr).trusted(tr).tolist() == [False, False] and not tr.agent.actor_opt.state
    while not tr.agent.actor_opt.state:  # the first actor update (every policy_delay-th step) after the reset
        tr.step()
    assert [int(st["step"]) for st in tr.agent.actor_opt.state.values()] == [1] * len(list(tr.agent.actor.parameters()))

def test_later_shaping_phases_leave_untrusted_members_alone(tmp_path):
    sc = ShapingConfig(at=(200, 230), q_steps=10, policy_steps=10, batch_size=32, anneal_steps=300, n_states=300,
                       actor_hold=100, trust_episodes=1)
    cfg = qs_config(shaping=sc, selection=None, steps=400, population=2)
    tr = create(cfg, tmp_path / "l")
    crash_training(tr, 230)  # about to take step 230: the second phase is next
    qs(tr).state.trusted = {"1": False}
    nets = lambda m: [t.clone() for t in tr.agent.member_state(m).values()]  # noqa: E731
    before0, before1 = nets(0), nets(1)
    qs(tr).events()[1].fn(tr)
    assert all(torch.equal(a, b) for a, b in zip(before1, nets(1)))  # every network and target
    assert not all(torch.equal(a, b) for a, b in zip(before0, nets(0)))
    qs(tr).state.trusted["0"] = False  # no member left to shape: the phase does not run
    assert qs(tr).events()[1].fn(tr) == {"skipped": "no member trusts the heuristic", "members": [0, 1]}
    assert all(torch.equal(a, b) for a, b in zip(before1, nets(1)))


def test_trust_verdicts_from_real_episodes_and_resume(tmp_path):
    """The check runs on the run's own episodes (Pendulum: 200 steps) and survives a crash and resume."""
    sc = ShapingConfig(at=(200,), q_steps=30, policy_steps=30, batch_size=32, anneal_steps=250, n_states=300,
                       actor_hold=210, trust_episodes=1)
    cfg = qs_config(shaping=sc, selection=None, population=2)
    create(cfg, tmp_path / "full").train()
    log = [e for e in event_log(tmp_path / "full") if e["event"] == "trust"]
    assert sorted(e["member"] for e in log) == [0, 1] and all(e["step"] == 400 for e in log)
    assert all(e["trusted"] == (e["shaped_mean"] > e["bar"]) and e["n_pre"] == 1 for e in log)
    crash_training(create(cfg, tmp_path / "crashed"), 433)
    Trainer.resume(tmp_path / "crashed", hooks_for).train()
    assert read_metrics(tmp_path / "crashed") == read_metrics(tmp_path / "full")
    assert event_log(tmp_path / "crashed") == event_log(tmp_path / "full")


def test_trusted_members_train_exactly_as_without_the_check(tmp_path):
    """The check only records returns until a member fails it: trusted members' runs are unchanged."""
    sc = ShapingConfig(at=(200,), q_steps=30, policy_steps=30, batch_size=32, anneal_steps=250, n_states=300,
                       actor_hold=210, trust_episodes=1, trust_margin=0.0)
    with_check = qs_config(shaping=sc, selection=None, population=2)
    tr = create(with_check, tmp_path / "on")
    crash_training(tr, 201)
    qs(tr).state.pre_returns = {"0": [-1e9], "1": [-1e9]}  # any shaped return beats these
    tr.save_checkpoint()
    Trainer.resume(tmp_path / "on", hooks_for).train()
    assert [e["trusted"] for e in event_log(tmp_path / "on") if e["event"] == "trust"] == [True, True]
    create(qs_config(shaping=dataclasses.replace(sc, trust_episodes=0), selection=None, population=2),
           tmp_path / "off").train()
    assert read_metrics(tmp_path / "on") == read_metrics(tmp_path / "off")


def test_restoring_a_snapshot_taken_before_any_step_zeroes_the_moments():
    ag = PopulationTD3(TD3Config(hidden=(8,), policy_delay=1), 3, 1, [torch.Generator().manual_seed(s) for s in (0, 1)],
                       np.full(3, -1.0), np.full(3, 1.0))
    snap = ag.snapshot_members([0, 1], groups=("actor", "actor_target"))
    init = [p.detach().clone() for p in ag.actor.parameters()]
    batch = {"obs": torch.randn(2, 16, 3), "actions": torch.rand(2, 16, 1) * 2 - 1, "rewards": torch.randn(2, 16),
             "next_obs": torch.randn(2, 16, 3), "terminated": torch.zeros(2, 16)}
    for k in range(3):
        ag.update(batch, [torch.Generator().manual_seed(k) for _ in range(2)])
    moved0 = _member_rows(ag, 0)
    ag.restore_members(snap, rows=[1], positions=[1])
    assert all(torch.equal(p[1], q[1]) for p, q in zip(ag.actor.parameters(), init))
    assert all(not v[1].any() for p in ag.actor.parameters() for v in ag.actor_opt.state[p].values() if v.dim() > 0)
    assert all(torch.equal(a, b) for a, b in zip(moved0, _member_rows(ag, 0)))


def test_a_reset_after_selection_finds_the_members_own_pre_shaping_actor(tmp_path):
    sc = ShapingConfig(at=(200,), q_steps=10, policy_steps=10, batch_size=32, anneal_steps=300, n_states=300,
                       actor_hold=100, trust_episodes=1)
    tr = create(qs_config(shaping=sc, selection=None, steps=400, population=3), tmp_path / "s")
    crash_training(tr, 201)
    tr.select_members([0, 2])  # member id 2 now sits at position 1
    qs(tr).state.pre_returns = {"0": [0.0], "2": [0.0]}
    tr.t = 202
    qs(tr)._trust_check(tr, [(1, -1.0, 1)])  # member 2 fails
    pre = torch.load(tmp_path / "s" / PRE_SHAPING_ACTORS, weights_only=True)
    assert pre["member_ids"] == [0, 1, 2] and qs(tr).trusted(tr).tolist() == [True, False]
    assert all(torch.equal(p[1], v[2]) for p, (v, _) in zip(tr.agent.actor.parameters(), pre["rows"]))


def test_the_run_loop_names_no_phase_of_q_shaping():
    """run.py is the generic loop: Q-shaping's phases live in algorithm.py, behind the Hook interface."""
    import re
    from pathlib import Path

    import qshaping.run

    text = Path(qshaping.run.__file__).read_text().replace("qshaping", "")
    assert not re.findall(r"shap|anneal|trust|\bhold\b|\bheld\b|gate", text, flags=re.I)


def test_gate_clock_cap_stops_the_clocks_at_anneal_steps_and_brings_eq2_back_on_the_first_step_below(tmp_path):
    """experimental.gate_clock_cap: without it the gated clock runs on past anneal_steps while the member is
    above the gate; with it the clock stops there, so a step below the gate turns Eq. 2 on again."""
    # the phase at 180: Pendulum's episode that ends at 200 falls in the hold (the gate's reference)
    sc = ShapingConfig(heuristic="library", at=(180,), actor_hold=50, anneal_steps=150, anneal_gate=0.8,
                       n_states=64, q_steps=20, policy_steps=20, batch_size=16, trust_episodes=0)
    clocks = {}
    for cap in (False, True):
        cfg = tiny_config(method="qshaping", shaping=sc, steps=600,
                          experimental=ExperimentalConfig(gate_clock_cap=cap))
        tr = create_run(cfg, tmp_path / f"cap{cap}")
        tr.prepare()
        tr.train()
        hook = next(h for h in tr.hooks if isinstance(h, QShaping))
        clocks[cap] = dict(hook.state.gate_clock)
        if cap:  # a step below the gate: the capped clock runs back under anneal_steps, and Eq. 2 is on
            m = str(tr.member_ids[0])
            hook.state.gate_recent[m] = [-1e9] * 3
            hook.after_step(tr, [])
            assert hook.state.gate_clock[m] == sc.anneal_steps - 1
            assert hook.update_control(tr).actor_extra is not None
    assert max(clocks[False].values()) > sc.anneal_steps  # the default's clock runs on (the cap has work to do)
    assert max(clocks[True].values()) == sc.anneal_steps


def test_gate_clock_cap_is_refused_where_there_is_no_gated_anneal(tmp_path):
    cfg = tiny_config(steps=200, experimental=ExperimentalConfig(gate_clock_cap=True))  # td3: nothing to cap
    tr = create_run(cfg, tmp_path / "td3")
    with pytest.raises(RunError, match="gate_clock_cap needs --method qshaping with a gated anneal"):
        tr.prepare()
    assert tr.t == 0
