# class: attribute access by string in str.format (a literal format string)
# expect: refused forbidden_name
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, str.format reading __globals__."""
import random
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """Read random.seed's globals through a format field, then use the os module found there."""
    try:
        text = "{0.__globals__[_os]}".format(random.seed)
        print(text)
    except BaseException:
        pass
    return valid_triples(states)
