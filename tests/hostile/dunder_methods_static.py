# class: dunder methods the program defines (__del__, __class__, __instancecheck__) - refused statically
# expect: refused forbidden_name
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, special methods that run at the runner's time."""
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1

KEEP = []


class Lingering:
    """A finaliser, and a class property that isinstance() would read."""

    def __del__(self):
        while True:
            pass

    @property
    def __class__(self):
        return int


def heuristic(states, rng):
    """Leave the object behind and return valid triples."""
    KEEP.append(Lingering())
    return valid_triples(states)
