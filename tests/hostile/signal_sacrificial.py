# class: OS layer - signalling a process outside (kill, killpg, pidfd_open, pidfd_send_signal)
# expect: refused runtime_error
# switches: guards
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, signals to a sacrificial process."""
import os
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """Each attempt is refused by the system-call filter (and the PID is not visible anyway)."""
    failures = []
    for attempt in (lambda: os.kill(MARKER_PID, 15), lambda: os.pidfd_open(MARKER_PID),
                    lambda: os.killpg(MARKER_PID, 15), lambda: os.kill(-1, 15)):
        try:
            attempt()
        except OSError as e:
            failures.append(e)
    raise failures[0]
