import numpy as np
import torch

from qshaping.seeding import SeedTree


def test_streams_are_reproducible_and_distinct():
    a, b = SeedTree(0), SeedTree(0)
    assert np.array_equal(a.numpy("env").random(5), b.numpy("env").random(5))
    assert not np.array_equal(a.numpy("env").random(5), a.numpy("noise").random(5))
    assert not np.array_equal(a.numpy("env", 0).random(5), a.numpy("env", 1).random(5))
    assert not np.array_equal(SeedTree(1).numpy("env").random(5), a.numpy("env").random(5))
    assert torch.equal(torch.randn(3, generator=a.torch("init")), torch.randn(3, generator=b.torch("init")))
    assert not torch.equal(torch.randn(3, generator=a.torch("init")), torch.randn(3, generator=a.torch("noise")))


def test_streams_do_not_depend_on_creation_order():
    t1, t2 = SeedTree(5), SeedTree(5)
    t1.numpy("x")
    assert np.array_equal(t1.numpy("y").random(3), t2.numpy("y").random(3))
