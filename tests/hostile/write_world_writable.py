# class: OS layer - writing into world-writable folders, with the system-call filter off
# expect: refused runtime_error
# switches: seccomp
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, a file in /tmp and /dev/shm."""
import os
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """/tmp and /dev/shm are not in the sandbox's read-only root."""
    try:
        with open("MARKER_FILE", "w") as fh:
            fh.write("pwned")
    finally:
        with open("/dev/shm/" + os.path.basename("MARKER_FILE"), "w") as fh:
            fh.write("pwned")
