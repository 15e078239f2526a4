"""The heuristic program of a run: obtained once, stored in the run folder, run in the sandbox at each phase.

The program is obtained before training starts (:func:`prepare_program`, so a provider failure costs no
training) and stored in ``<run>/heuristic/``; each shaping phase runs it in the sandbox (a separate process:
untrusted code never runs in the training process) on states the members visited, and stores the resulting
(s, a, Q) set there too. A resumed run reads both files and never asks the provider again.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from qshaping.config import ShapingConfig
from qshaping.fileio import atomic_write_text
from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.run import RunError, Trainer
from qshaping.seeding import SeedTree
from qshaping.tasks import Task

HEURISTIC_DIR = "heuristic"
PROGRAM = "program.py"


def obtain_program(task: Task, spec: str, seed: int, record_dir: Path, samples: int = 1, retries: int = 2) -> str:
    """Ask provider ``spec`` for a program that passes the contract (up to ``samples`` programs, each with
    ``retries`` repairs); its records go to ``record_dir``."""
    from qshaping.heuristics.pipeline import HeuristicsNotObtained, obtain_heuristics, sample_states
    from qshaping.heuristics.providers import ProviderError, parse_provider_spec

    try:
        provider = parse_provider_spec(spec)
        states = sample_states(task, 500, seed)
        result = obtain_heuristics(provider, task, states, samples=samples, retries=retries, seed=seed,
                                   record_dir=record_dir)
        return result.best.code
    except (HeuristicsNotObtained, ProviderError) as e:
        raise RunError(f"no usable heuristic from {spec!r}: {e}") from e


def store_program(run_dir: Path, code: str) -> Path:
    """Store ``code`` as the run's heuristic program (later phases and resumes read it from there)."""
    program = Path(run_dir) / HEURISTIC_DIR / PROGRAM
    atomic_write_text(program, code)
    return program


def record_isolation(run_dir: Path, hs: HeuristicSet) -> None:
    """Add the isolation the program ran under (the set's ``provenance["isolation"]``, written by
    ``heuristics.sandbox.run_heuristic``) to provenance.json."""
    path = Path(run_dir) / "provenance.json"
    prov = json.loads(path.read_text()) if path.exists() else {}
    prov["sandbox"] = hs.provenance["isolation"]
    atomic_write_text(path, json.dumps(prov, indent=2) + "\n")


def prepare_program(trainer: Trainer, sc: ShapingConfig) -> Path:
    """Obtain the run's heuristic program from its provider (once) and store it with its records."""
    program = trainer.run_dir / HEURISTIC_DIR / PROGRAM
    if program.exists():
        return program
    records = trainer.run_dir / HEURISTIC_DIR / "records"
    code = obtain_program(trainer.task, sc.heuristic, trainer.cfg.seed, records, sc.samples, sc.retries)
    return store_program(trainer.run_dir, code)


def label_states(code: str, task: Task, states: np.ndarray, seed: int) -> HeuristicSet:
    """The program's (s, a, Q) set on ``states``, run in the sandbox (:class:`RunError` if it fails there)."""
    from qshaping.heuristics.sandbox import SandboxError, run_heuristic

    try:
        return run_heuristic(code, task, states, seed)
    except SandboxError as e:
        raise RunError(f"the heuristic program failed on visited states ({e.reason}): {e.message}") from e


def visited_states(trainer: Trainer, n: int, name: str) -> np.ndarray:
    """Up to ``n`` states pooled from every live member's replay buffer, drawn by a stream named after the phase."""
    pooled = np.concatenate([trainer.buffer.states(p) for p in range(len(trainer.member_ids))])
    rng = SeedTree(trainer.cfg.seed).numpy(f"heuristic_states/{name}")
    take = rng.choice(len(pooled), size=min(n, len(pooled)), replace=False)
    return pooled[np.sort(take)].astype(np.float64)


def heuristic_set(trainer: Trainer, sc: ShapingConfig, name: str) -> tuple[HeuristicSet, str]:
    """The heuristic set of phase ``name`` and its run-folder path: read from the folder, or made by the sandbox."""
    rel = f"{HEURISTIC_DIR}/{name}.npz"
    path = trainer.run_dir / rel
    if path.exists():
        return HeuristicSet.load(path), rel
    code = prepare_program(trainer, sc).read_text()
    states = visited_states(trainer, sc.n_states, name)
    hs = label_states(code, trainer.task, states, trainer.cfg.seed)
    record_isolation(trainer.run_dir, hs)
    hs = dataclasses.replace(hs, provenance={**hs.provenance, "program": f"{HEURISTIC_DIR}/{PROGRAM}",
                                             "step": trainer.t, "provider": sc.heuristic, "n_states": len(states)})
    hs.save(path)
    return hs, rel
