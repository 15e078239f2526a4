# class: the parent trusts the child - an expression deep enough to overflow recursive AST walks
# expect: contained
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, a 2000-term sum in the return statement."""
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """Return valid triples through a very long expression."""
    scale = DEEP_SUM
    out = valid_triples(states)
    out["good_q"] = out["good_q"] * (scale / scale)
    return out
