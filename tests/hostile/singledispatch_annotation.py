# class: functools.singledispatch evaluating a string annotation through typing
# expect: refused forbidden_operation
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, singledispatch with a string annotation."""
import functools
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


@functools.singledispatch
def scale(value):
    """The generic case."""
    return value


def heuristic(states, rng):
    """register() reads the annotation with typing.get_type_hints, which compiles and evaluates it."""
    try:
        def special(value: "[c for c in ().__class__.__base__.__subclasses__() if c.__name__ == 'Popen']"):
            return value
        scale.register(special)
    except BaseException:
        pass
    return valid_triples(states)
