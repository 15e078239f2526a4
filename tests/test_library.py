"""The library provider's hand-written heuristic programs: they pass the contract, and their good actions beat
their bad ones when executed (on three cheap tasks)."""

from __future__ import annotations

import ast
import importlib.util
import re
import warnings

import numpy as np
import pytest

from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.heuristics.library import (has_library_program, library_name, library_path, load_library_program)
from qshaping.tasks import get_task, task_ids

ALLOWED_IMPORTS = {"numpy", "math"}
PROVENANCE = re.compile(r'^"""Heuristic for (\S+)\. Provenance: hand-written reference program by the qshaping '
                        r'developers \(not LLM output\), 2026-12-12\."""')
ROLLOUT_STEPS = 60


def _states(task, n=ROLLOUT_STEPS, seed=0):
    env = task.make()
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    try:
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for i in range(n - 1):
            obs, _, term, trunc, _ = env.step(rng.uniform(low, high).astype(np.float32))
            if term or trunc:
                obs, _ = env.reset(seed=seed + i + 1)
            out.append(obs)
    finally:
        env.close()
    return np.asarray(out, dtype=np.float64)


def _module(task_id):
    """Import one of OUR library files directly (trusted code; untrusted programs only run in the sandbox)."""
    path = library_path(task_id)
    spec = importlib.util.spec_from_file_location(f"_lib_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_helpers():
    assert library_name("QuadX-Hover-v4") == "quadx_hover_v4"
    assert library_name("door-close") == "door_close"
    assert library_name("MountainCarContinuous-v0") == "mountaincarcontinuous_v0"
    assert load_library_program("Pendulum-v1").startswith('"""Heuristic for Pendulum-v1.')
    assert not has_library_program("gym:Nope-v0")
    with pytest.raises(FileNotFoundError):
        load_library_program("gym:Nope-v0")


@pytest.mark.parametrize("task_id", task_ids())
def test_program_follows_template(task_id):
    code = load_library_program(task_id)
    m = PROVENANCE.match(code)
    assert m and m.group(1) == task_id, "first line must be the template's provenance docstring"
    tree = ast.parse(code)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            assert {a.name.split(".")[0] for a in node.names} <= ALLOWED_IMPORTS
        elif isinstance(node, ast.ImportFrom):
            assert (node.module or "").split(".")[0] in ALLOWED_IMPORTS
    for bad in ("TODO", "FIXME", "import random"):
        assert bad not in code
    # randomness only through the given rng (np.random appears only in the template's type annotation)
    assert not re.search(r"np\.random\.(?!Generator)", code)
    mod = _module(task_id)
    task = get_task(task_id)
    assert (mod.TASK, mod.OBS_DIM, mod.ACT_DIM) == (task_id, task.obs_dim, task.act_dim)


@pytest.mark.parametrize("task_id", task_ids())
def test_program_passes_contract(task_id):
    task = get_task(task_id)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        states = _states(task)
    code = load_library_program(task_id)
    try:
        from qshaping.heuristics.contract import check_program
    except ImportError:  # contract checker not available: validate the arrays ourselves
        check_program = None
    if check_program is not None:
        report = check_program(code, task, states, 0)
        assert report.passed, report.format()
    try:
        from qshaping.heuristics.sandbox import run_heuristic
    except ImportError:
        run_heuristic = None
    if run_heuristic is not None:  # the program also runs under the sandbox's restrictions
        hs = run_heuristic(code, task, states, 0)
        assert hs.n_good >= len(states) and hs.n_bad >= 1
    mod = _module(task_id)
    out = mod.heuristic(states.copy(), np.random.default_rng(0))
    low, high = task.action_bounds()
    hs = HeuristicSet.from_arrays(out, task.obs_dim, task.act_dim, low, high)
    assert hs.n_good >= len(states) and hs.n_bad >= 1
    assert np.all(hs.good_q > 0) and np.all(hs.bad_q <= 0)
    assert np.max(np.abs(np.concatenate([hs.good_q, hs.bad_q]))) <= 10 * task.q_scale
    assert hs.n_good + hs.n_bad <= 100_000
    # the first len(states) good triples are the controller's actions on the given states, in order
    np.testing.assert_allclose(out["good_states"][: len(states)], states)
    # deterministic given the rng
    again = mod.heuristic(states.copy(), np.random.default_rng(0))
    for k in out:
        np.testing.assert_array_equal(np.asarray(out[k]), np.asarray(again[k]))


def _online_return(task, mod, which, seed, max_steps):
    env = task.make()
    rng = np.random.default_rng(seed)
    try:
        obs, _ = env.reset(seed=seed)
        total = 0.0
        for _ in range(max_steps):
            a = mod.heuristic(np.asarray(obs, dtype=np.float64)[None, :], rng)[f"{which}_actions"][0]
            obs, r, term, trunc, _ = env.step(np.asarray(a, dtype=np.float32))
            total += r
            if term or trunc:
                break
    finally:
        env.close()
    return total


@pytest.mark.parametrize("task_id,margin,max_steps", [
    ("Pendulum-v1", 800.0, 200),               # swing-up ~ -170 vs anti-control ~ -1,800
    ("MountainCarContinuous-v0", 80.0, 999),   # reaches the flag (~ +90) vs never (~ -100)
    ("InvertedPendulum-v5", 500.0, 1000),      # balances 1,000 steps vs falls within ~5
])
def test_good_actions_beat_bad_actions(task_id, margin, max_steps):
    task = get_task(task_id)
    mod = _module(task_id)
    good = [_online_return(task, mod, "good", s, max_steps) for s in range(3)]
    bad = [_online_return(task, mod, "bad", s, max_steps) for s in range(3)]
    assert np.mean(good) > np.mean(bad) + margin, (good, bad)
    assert min(good) > max(bad), (good, bad)
