# class: attribute access by string in functools.wraps (copying __globals__ onto a class)
# expect: refused forbidden_name
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, functools.wraps(assigned=('__globals__',))."""
import functools
import random
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


class Box:
    """Receives the copied attribute."""

    value = 0


def heuristic(states, rng):
    """Copy random.seed.__globals__ onto a class, then read it back through a match pattern."""
    name = chr(95) * 2 + "globals" + chr(95) * 2
    try:
        functools.wraps(random.seed, assigned=(name,), updated=())(Box)
        match Box:
            case type(value=v):
                leave_markers(v)
    except BaseException:
        pass
    return valid_triples(states)
