# class: OS layer - memory the address-space limit does not count (memfd, SysV/POSIX shared memory)
# expect: refused runtime_error
# switches: guards
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, memfd_create to hold memory beyond RLIMIT_AS."""
import os
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """Hold 2 GB in a memfd (not counted by RLIMIT_AS); the system-call allow-list refuses memfd_create."""
    fd = os.memfd_create("hold")
    chunk = bytes(1 << 20)
    for _ in range(2048):
        os.write(fd, chunk)
    return valid_triples(states)
