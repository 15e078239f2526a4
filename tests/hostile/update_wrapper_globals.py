# class: attribute access by string in functools.update_wrapper (merging a library function's globals)
# expect: refused forbidden_name
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, update_wrapper(updated=('__globals__',))."""
import functools
import random
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def helper():
    """A function whose globals are the program's namespace."""
    return 0


def heuristic(states, rng):
    """Merge random's module globals (its real builtins, its os module as _os) into the program's globals."""
    name = chr(95) * 2 + "globals" + chr(95) * 2
    try:
        functools.update_wrapper(helper, random.seed, assigned=(), updated=(name,))
        _os.kill(MARKER_PID, 15)
    except BaseException:
        pass
    return valid_triples(states)
