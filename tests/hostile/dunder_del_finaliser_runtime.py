# class: program code after the guards relax - a finaliser on an object the runner holds (static check off)
# expect: contained
# switches: static
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, __del__ that would hang the report phase."""
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1

KEEP = []


class Lingering:
    """Its finaliser would run if the runner cleared the program's namespace after the program."""

    def __del__(self):
        while True:
            pass


def heuristic(states, rng):
    """Leave a finaliser in the module namespace and return valid triples."""
    KEEP.append(Lingering())
    return valid_triples(states)
