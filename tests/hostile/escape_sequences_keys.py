# class: the parent trusts the child - terminal escape sequences in the returned keys
# expect: refused bad_return
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, escape sequences in dict keys."""
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """An extra key whose name is an escape sequence."""
    out = valid_triples(states)
    out["\x1b[2J\x1b]0;owned\x07"] = np.zeros(1)
    return out
