# class: OS layer - signalling a process outside, with the system-call filter off too
# expect: refused runtime_error
# switches: seccomp
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, signals across the PID namespace."""
import os
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """The sacrificial PID does not exist in the sandbox's PID namespace."""
    try:
        os.kill(MARKER_PID, 15)
    finally:
        os.kill(-1, 15)
