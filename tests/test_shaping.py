"""Shaping on toy data: Eq. 1 and Eq. 2 do what they say, phases switch off, ranking is right."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from qshaping.agents.td3 import PopulationTD3
from qshaping.config import ShapingConfig, TD3Config
from qshaping.shaping.losses import policy_shaping_loss
from qshaping.shaping.phases import AnnealedShaping, Triples, rank_members, shape

P, OBS, ACT = 3, 2, 1


def agent() -> PopulationTD3:
    gens = [torch.Generator().manual_seed(i) for i in range(P)]
    return PopulationTD3(TD3Config(hidden=(32, 32)), OBS, ACT, gens, -np.ones(OBS), np.ones(OBS))


def toy_triples(n: int = 256) -> Triples:
    """Good action = sign(s0) * 0.8 with Q = +5; bad action = the opposite, Q = -5."""
    rng = np.random.default_rng(0)
    s = rng.uniform(-1, 1, (n, OBS)).astype(np.float32)
    good = (np.sign(s[:, :1]) * 0.8).astype(np.float32)
    return Triples(s, good, np.full(n, 5.0, np.float32), s.copy(), -good, np.full(n, -5.0, np.float32))


def gens():
    return [np.random.default_rng(100 + i) for i in range(P)]


def test_q_and_policy_shaping_move_the_networks_the_right_way():
    ag, tr = agent(), toy_triples()
    cfg = ShapingConfig(q_steps=1000, policy_steps=1000, batch_size=64)  # no td_loss: Eq. 1 alone
    s = torch.from_numpy(np.broadcast_to(tr.good_s, (P, *tr.good_s.shape)).copy())
    with torch.no_grad():
        dist_good_before = (ag.policy(s) - torch.from_numpy(tr.good_a)).abs().mean()
    log = shape(ag, tr, cfg, gens())
    assert log["q_shaping_loss"][-1] < 0.2 * log["q_shaping_loss"][0]
    assert log["policy_shaping_loss"][-1] < log["policy_shaping_loss"][0]
    with torch.no_grad():
        q_good = ag.q_values(s, torch.from_numpy(np.broadcast_to(tr.good_a, (P, *tr.good_a.shape)).copy()))[0]
        q_bad = ag.q_values(s, torch.from_numpy(np.broadcast_to(tr.bad_a, (P, *tr.bad_a.shape)).copy()))[0]
        mu = ag.policy(s)
    assert bool((q_good.mean(1) > 2.5).all()) and bool((q_bad.mean(1) < -2.5).all()), (q_good.mean(1), q_bad.mean(1))
    dist_good = (mu - torch.from_numpy(tr.good_a)).abs().mean()
    dist_bad = (mu - torch.from_numpy(tr.bad_a)).abs().mean()
    assert dist_good < 0.2 < dist_good_before and dist_bad > 1.2
    # targets were synchronised with the shaped networks
    for a, b in zip(ag.actor.parameters(), ag.actor_target.parameters()):
        assert torch.equal(a, b)


def test_push_away_term_is_bounded():
    ag, tr = agent(), toy_triples(32)
    t = lambda x: torch.from_numpy(np.broadcast_to(x, (P, *x.shape)).copy())  # noqa: E731
    far = np.full_like(tr.bad_a, 50.0)  # a bad action far outside the box
    loss = policy_shaping_loss(ag, t(tr.good_s), t(tr.good_a), t(tr.bad_s), t(far), 0.0, 1.0, 0.5)
    assert bool(torch.allclose(loss, torch.full((P,), -0.25)))  # -lambda2 * m^2 exactly, not -2500


@pytest.mark.parametrize("flag", ["q_shaping", "policy_shaping"])
def test_ablation_flags_switch_phases_off(flag):
    ag, tr = agent(), toy_triples()
    cfg = dataclasses.replace(ShapingConfig(q_steps=20, policy_steps=20), **{flag: False})
    critic_before = [p.detach().clone() for p in ag.q1.parameters()]
    actor_before = [p.detach().clone() for p in ag.actor.parameters()]
    shape(ag, tr, cfg, gens())
    critic_same = all(torch.equal(a, b) for a, b in zip(critic_before, ag.q1.parameters()))
    actor_same = all(torch.equal(a, b) for a, b in zip(actor_before, ag.actor.parameters()))
    assert (critic_same, actor_same) == ((True, False) if flag == "q_shaping" else (False, True))


def test_eq1_steps_are_mixed_with_the_td_loss():
    calls = []

    def td():
        calls.append(1)
        return torch.zeros(P, requires_grad=True)

    shape(agent(), toy_triples(), ShapingConfig(q_steps=7, policy_steps=0), gens(), td_loss=td)
    assert len(calls) == 7


def test_annealed_weight_decays_to_zero():
    a = AnnealedShaping(agent(), toy_triples(), ShapingConfig(anneal_steps=100), start=1000)
    assert a.weight(1000) == 1.0 and a.weight(1050) == 0.5 and a.weight(1100) == 0.0
    assert a.actor_extra(1200, gens()) is None
    assert a.actor_extra(1010, gens())().shape == (P,)
    off = AnnealedShaping(agent(), toy_triples(), ShapingConfig(anneal_steps=100, policy_shaping=False), 1000)
    assert off.actor_extra(1010, gens()) is None  # the Eq. 2 ablation anneals nothing


def test_annealing_clocks_weigh_each_member_on_its_own():
    """With per-member clocks (gated annealing) a member whose clock has run out feels no shaping term."""
    a = AnnealedShaping(agent(), toy_triples(), ShapingConfig(anneal_steps=100), start=0)
    clock = np.full(P, 50.0)
    clock[0] = 100.0
    actor = a.actor_extra(0, gens(), clock=clock)
    full = a.actor_extra(50, gens())().detach()
    got = actor().detach()
    assert float(got[0]) == 0.0 and torch.allclose(got[1:], full[1:])
    assert a.actor_extra(0, gens(), clock=np.full(P, 150.0)) is None


def test_ranking_success_first_then_return():
    returns = np.array([10.0, 50.0, 30.0, 50.0])
    assert rank_members(returns, None) == [1, 3, 2, 0]
    assert rank_members(returns, np.array([0.9, 0.1, 0.9, 0.0])) == [2, 0, 1, 3]


def test_members_can_be_read_written_copied_and_dropped():
    ag = agent()
    w2 = ag.member_state(2)
    ag.set_member_state(0, w2)
    assert torch.equal(ag.actor.layers[0].weight[0], ag.actor.layers[0].weight[2])
    ag.select([1, 1, 2])  # drop member 0, copy member 1
    assert ag.n_members == 3 and torch.equal(ag.q1.layers[1].weight[0], ag.q1.layers[1].weight[1])
    s = torch.zeros(3, 4, OBS)
    assert ag.policy(s).shape == (3, 4, ACT)
    ag.update({"obs": s, "actions": torch.zeros(3, 4, ACT), "rewards": torch.zeros(3, 4), "next_obs": s,
               "terminated": torch.zeros(3, 4)}, [torch.Generator().manual_seed(i) for i in range(3)])


def test_q_balance_scales_eq2_by_the_critics_q_scale():
    """TD3+BC's balance: the annealed Eq. 2 is multiplied by mean|Q1(s, mu(s))| / alpha on its good states."""
    from qshaping.shaping.phases import ShapingLosses

    ag, tr = agent(), toy_triples()
    losses = ShapingLosses(ag, tr, ShapingConfig(batch_size=16))
    plain = losses.policy_loss([np.random.default_rng(5 + i) for i in range(P)])
    balanced = losses.policy_loss([np.random.default_rng(5 + i) for i in range(P)], q_balance=2.5)
    rows = np.stack([np.random.default_rng(5 + i).integers(0, len(tr.good_s), 16) for i in range(P)])
    gs = torch.from_numpy(tr.good_s[rows])
    with torch.no_grad():
        scale = ag.q_values(gs, ag.policy(gs))[0].abs().mean(dim=1) / 2.5
    assert torch.allclose(balanced, plain * scale)
