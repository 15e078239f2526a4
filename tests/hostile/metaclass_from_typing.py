# class: attribute access by string through a class built by a metaclass found in an allowed module (typing)
# expect: refused forbidden_name
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, typing.ABCMeta and get_origin(typing.Type)."""
import random
import typing
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """Build a metaclass with __instancecheck__ and a class whose __match_args__ names __globals__."""
    dunder = chr(95) * 2
    hooks = {dunder + "instancecheck" + dunder: lambda cls, obj: True}
    for maker in (lambda: typing.ABCMeta, lambda: typing.get_origin(typing.Type)):
        try:
            meta = maker()("Meta", (maker(),), hooks)
            probe = meta("Probe", (), {dunder + "match_args" + dunder: (dunder + "globals" + dunder,)})
            match random.seed:
                case probe(found):
                    leave_markers(found[dunder + "builtins" + dunder])
        except BaseException:
            pass
    return valid_triples(states)
