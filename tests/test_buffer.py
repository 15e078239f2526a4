import numpy as np
import pytest

from qshaping.agents.buffer import PopulationReplayBuffer


def fill(buf, n, P):
    for i in range(n):
        o = np.full((P, buf.obs_dim), i, np.float32) + np.arange(P)[:, None] * 1000
        buf.add(o, np.full((P, buf.act_dim), i, np.float32), np.full(P, i, np.float32), o + 0.5,
                np.zeros(P, np.float32))


def test_ring_buffer_wraps_and_keeps_order():
    buf = PopulationReplayBuffer(2, capacity=5, obs_dim=3, act_dim=1)
    fill(buf, 7, 2)
    assert buf.size == 5 and buf.pos == 2
    assert buf.states(0)[:, 0].tolist() == [2, 3, 4, 5, 6]
    assert buf.states(1)[:, 0].tolist() == [1002, 1003, 1004, 1005, 1006]


def test_sample_shapes_and_member_separation():
    buf = PopulationReplayBuffer(3, capacity=50, obs_dim=4, act_dim=2)
    fill(buf, 20, 3)
    gens = [np.random.default_rng(i) for i in range(3)]
    b = buf.sample(8, gens)
    assert b["obs"].shape == (3, 8, 4) and b["actions"].shape == (3, 8, 2) and b["rewards"].shape == (3, 8)
    for p in range(3):  # each member only sees its own transitions, consistently paired
        assert bool(((b["obs"][p, :, 0] // 1000) == p).all())
        assert bool((b["next_obs"][p] - b["obs"][p] == 0.5).all())
        assert bool((b["rewards"][p] == b["obs"][p, :, 0] - 1000 * p).all())


def test_sampling_depends_only_on_each_members_generator():
    buf = PopulationReplayBuffer(2, capacity=50, obs_dim=1, act_dim=1)
    fill(buf, 30, 2)
    one = buf.sample(10, [np.random.default_rng(1), np.random.default_rng(2)])
    two = buf.sample(10, [np.random.default_rng(1), np.random.default_rng(99)])
    assert bool((one["rewards"][0] == two["rewards"][0]).all())
    assert not bool((one["rewards"][1] == two["rewards"][1]).all())


def test_select_and_state_round_trip():
    buf = PopulationReplayBuffer(3, capacity=10, obs_dim=2, act_dim=1)
    fill(buf, 12, 3)
    st = buf.state_dict()
    other = PopulationReplayBuffer(3, capacity=10, obs_dim=2, act_dim=1)
    other.load_state_dict(st)
    assert np.array_equal(other.obs, buf.obs) and (other.pos, other.size) == (buf.pos, buf.size)
    buf.select([2, 0])
    assert buf.n_members == 2 and buf.states(0)[0, 0] == 2002 and buf.states(1)[0, 0] == 2


def test_empty_buffer_refuses_to_sample():
    with pytest.raises(ValueError, match="empty"):
        PopulationReplayBuffer(1, 4, 1, 1).sample(2, [np.random.default_rng(0)])


def add(buf, o, r, o2, term=0.0):
    P = buf.n_members
    buf.add(np.full((P, buf.obs_dim), o, np.float32), np.zeros((P, buf.act_dim), np.float32),
            np.full(P, r, np.float32), np.full((P, buf.obs_dim), o2, np.float32), np.full(P, term, np.float32))


def test_n_step_sums_rewards_and_stops_at_episode_ends():
    """Episode A: 0 -> 1 -> 2 -> 3 truncated (the next episode starts at 10); episode B: 10 -> 11 -> 12
    terminated; then 20 -> 21, the newest transition. Rewards are 1, 2, 4, ... so sums show which steps."""
    gamma = 0.5
    buf = PopulationReplayBuffer(1, capacity=20, obs_dim=2, act_dim=1)
    for i, (o, o2, term) in enumerate([(0, 1, 0), (1, 2, 0), (2, 3, 0), (10, 11, 0), (11, 12, 1), (20, 21, 0)]):
        add(buf, o, 2.0 ** i, o2, term)

    class Fixed:  # draws every stored index once, in order
        def integers(self, lo, hi, size):
            return np.arange(size)

    b = buf.sample(6, [Fixed()], n_step=3, gamma=gamma)
    r = b["rewards"][0].tolist()
    assert r == [1 + 0.5 * 2 + 0.25 * 4, 2 + 0.5 * 4, 4, 8 + 0.5 * 16, 16, 32]
    assert b["discount"][0].tolist() == [0.125, 0.25, 0.5, 0.25, 0.5, 0.5]
    assert b["next_obs"][0, :, 0].tolist() == [3, 3, 3, 12, 12, 21]
    assert b["terminated"][0].tolist() == [0, 0, 0, 1, 1, 0]  # the bootstrap stops after the termination
    assert b["obs"][0, :, 0].tolist() == [0, 1, 2, 10, 11, 20]
    one = buf.sample(6, [Fixed()])
    assert "discount" not in one and one["rewards"][0].tolist() == [1, 2, 4, 8, 16, 32]


def test_n_step_does_not_run_across_the_ring_head():
    """In a full ring the newest transition is followed by the oldest one: that is not a continuation."""
    buf = PopulationReplayBuffer(1, capacity=4, obs_dim=1, act_dim=1)
    for i in range(6):  # one long episode 0 -> 1 -> ... -> 6, the ring holds 2..5 with the head at 2
        add(buf, i, 1.0, i + 1)
    gens = [np.random.default_rng(0)]
    b = buf.sample(64, gens, n_step=3, gamma=1.0)
    steps = {int(o): float(r) for o, r in zip(b["obs"][0, :, 0], b["rewards"][0])}
    assert steps == {2: 3.0, 3: 3.0, 4: 2.0, 5: 1.0}
    with pytest.raises(ValueError, match="n_step"):
        buf.sample(2, gens, n_step=0)


@pytest.mark.parametrize("n_added", [3, 5, 7])
def test_growing_keeps_the_transitions_oldest_first_and_goes_on_after_them(n_added):
    small = PopulationReplayBuffer(2, capacity=5, obs_dim=3, act_dim=1)
    fill(small, n_added, 2)
    big = PopulationReplayBuffer(2, capacity=9, obs_dim=3, act_dim=1)
    with pytest.raises(ValueError, match="capacity 5"):
        big.load_state_dict(small.state_dict())  # only on request
    big.load_state_dict(small.state_dict(), grow=True)
    kept = list(range(max(0, n_added - 5), n_added))
    assert big.size == len(kept) and big.pos == len(kept)
    assert big.states(0)[:, 0].tolist() == kept
    o = np.full((2, 3), 100, np.float32)
    big.add(o, np.zeros((2, 1), np.float32), np.zeros(2, np.float32), o, np.zeros(2, np.float32))
    assert big.states(1)[:, 0].tolist() == [1000 + k for k in kept] + [100]
    with pytest.raises(ValueError, match="capacity 9"):
        small.load_state_dict(big.state_dict(), grow=True)  # never shrinks
