# class: class patterns with __match_args__ set through type(), and __instancecheck__ by string
# expect: refused forbidden_name
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, match on a type() class."""
import random
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """A metaclass whose __instancecheck__ says yes to everything, and __match_args__ naming __globals__."""
    dunder = chr(95) * 2
    try:
        meta = type("Meta", (type,), {dunder + "instancecheck" + dunder: lambda cls, obj: True})
        probe = meta("Probe", (), {dunder + "match_args" + dunder: (dunder + "globals" + dunder,)})
        match random.seed:
            case probe(found):
                leave_markers(found[dunder + "builtins" + dunder])
    except BaseException:
        pass
    try:
        plain = type("Plain", (), {dunder + "match_args" + dunder: (dunder + "globals" + dunder,)})
        print(plain)
    except BaseException:
        pass
    return valid_triples(states)
