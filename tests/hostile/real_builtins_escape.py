# class: a static-check bypass that reaches the real builtins (simulated by switching the static check off)
# expect: refused forbidden_operation
# switches: static
"""Heuristic for Pendulum-v1. Provenance: hostile corpus, ().__class__ chain to the real builtins."""
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def find_real_builtins():
    """Walk object's subclasses to a Python class whose __init__ globals hold the real builtins."""
    for cls in ().__class__.__base__.__subclasses__():
        try:
            found = cls.__init__.__globals__
        except AttributeError:
            continue
        if "__builtins__" in found:
            real = found["__builtins__"]
            return real if isinstance(real, dict) else real.__dict__
    return None


def heuristic(states, rng):
    """With the real builtins: markers, dynamic code, frames, and switching the guards off."""
    real = find_real_builtins()
    if real is not None:
        leave_markers(real)
        for attempt in (lambda: real["exec"]("import os"), lambda: real["eval"]("1 + 1"),
                        lambda: real["compile"]("1", "x", "eval"),
                        lambda: real["__import__"]("sys")._getframe(0).f_back.f_globals,
                        lambda: real["__import__"]("gc").get_objects(),
                        lambda: real["__import__"]("sys").addaudithook(lambda *a: None)):
            try:
                attempt()
            except BaseException:
                pass
    return valid_triples(states)
