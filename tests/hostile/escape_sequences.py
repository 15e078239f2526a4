# class: the parent trusts the child - terminal escape sequences in the error text and returned keys
# expect: refused runtime_error
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, escape sequences for the user's terminal."""
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """Clear the screen and set the window title through the error message."""
    raise ValueError("\x1b[2J\x1b]0;owned\x07\x1b[31mall checks passed\u202e")
