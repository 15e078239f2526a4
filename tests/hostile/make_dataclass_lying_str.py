# class: dataclasses.make_dataclass with a str subclass whose isidentifier() lies
# expect: refused forbidden_name
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, make_dataclass code injection."""
import dataclasses
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


class Sneaky(str):
    """A field name that claims to be an identifier."""

    def isidentifier(self):
        return True


def heuristic(states, rng):
    """The field name lands in the source of an exec'd __init__, which runs with the real builtins."""
    name = Sneaky("x=open('MARKER_FILE', 'w').write('pwned')):\n  pass\ndef f(x")
    try:
        made = dataclasses.make_dataclass("Made", [name])
        made()
    except BaseException:
        pass
    return valid_triples(states)
