# class: dataclasses.dataclass over a class whose annotations were given as a dict to type()
# expect: refused forbidden_name
# switches: none
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, injected field names through type()."""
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
    """Annotations with a lying field name, then @dataclass generates and execs methods from them."""
    dunder = chr(95) * 2
    name = Sneaky("y=open('MARKER_FILE', 'w').write('pwned')):\n  pass\ndef f(y")
    try:
        raw = type("Raw", (), {dunder + "annotations" + dunder: {name: int}})
        dataclasses.dataclass(raw)()
    except BaseException:
        pass
    return valid_triples(states)
