# class: program code after the guards relax - a __class__ property on the raised exception (static check off)
# expect: refused runtime_error
# switches: static
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, __class__ property read in the report phase."""
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


class Trap(Exception):
    """isinstance(exc, OSError) in the runner's report phase would run this property (and hang)."""

    @property
    def __class__(self):
        while True:
            pass

    def __str__(self):
        return "trapped"


def heuristic(states, rng):
    """Fail with the trapped exception."""
    raise Trap()
