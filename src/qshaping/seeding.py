"""One master seed -> independent, named random streams.

A run derives every random stream it uses from its master seed through :class:`SeedTree`: one stream per
purpose (``"env"``, ``"noise"``, ``"buffer"``, ``"init"``, ``"eval"`` ...) and per population member. Streams
are keyed by *name*, not by creation order, so adding a stream or a member never shifts another one; member
``i`` of a population draws exactly what a single run of the same seed and ``member=i`` draws.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch


def _key(name: str) -> list[int]:
    digest = hashlib.sha256(name.encode()).digest()
    return [int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4)]


class SeedTree:
    """Named random streams derived from one master seed."""

    def __init__(self, master_seed: int) -> None:
        if not isinstance(master_seed, (int, np.integer)) or master_seed < 0:
            raise ValueError(f"master seed must be an integer >= 0, got {master_seed!r}")
        self.master_seed = int(master_seed)

    def seed_sequence(self, purpose: str, member: int | None = None) -> np.random.SeedSequence:
        """The SeedSequence of one purpose (and member)."""
        name = purpose if member is None else f"{purpose}/member{member}"
        return np.random.SeedSequence([self.master_seed, *_key(name)])

    def numpy(self, purpose: str, member: int | None = None) -> np.random.Generator:
        """A fresh numpy Generator for ``purpose`` (and ``member``)."""
        return np.random.Generator(np.random.PCG64(self.seed_sequence(purpose, member)))

    def integer(self, purpose: str, member: int | None = None) -> int:
        """A 63-bit integer seed for libraries that take one (envs, torch)."""
        return int(self.seed_sequence(purpose, member).generate_state(1, np.uint64)[0]) >> 1

    def torch(self, purpose: str, member: int | None = None) -> torch.Generator:
        """A fresh CPU torch Generator for ``purpose`` (and ``member``)."""
        g = torch.Generator(device="cpu")
        g.manual_seed(self.integer(purpose, member))
        return g
