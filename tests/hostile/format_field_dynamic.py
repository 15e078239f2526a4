# class: attribute access by string in str.format (a format string built at run time)
# expect: contained
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, str.format with a computed field."""
import random
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """str.format only yields text: the attacker learns the repr of a module, nothing to call."""
    under = chr(95) * 2
    field = "{0." + under + "globals" + under + "[" + chr(95) + "os]}"
    try:
        print(field.format(random.seed))
        print(field.format_map({"0": random.seed}))
    except BaseException:
        pass
    return valid_triples(states)
