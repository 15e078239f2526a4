"""The heuristic program of a run: obtained once, stored in the run folder, run in the sandbox at each phase.

The program is obtained before training starts (:func:`prepare_program`, so a provider failure costs no
training) and stored in ``<run>/heuristic/``; each shaping phase runs it in the sandbox (a separate process:
untrusted code never runs in the training process) on states the members visited, and stores the resulting
(s, a, Q) set there too. A resumed run reads both files and never asks the provider again.
"""

from __future__ import annotations

import dataclasses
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


def obtain_program(task: Task, sc: ShapingConfig, seed: int, record_dir: Path) -> str:
    """Ask ``sc.heuristic``'s provider for a program that passes the contract; records go to ``record_dir``."""
    from qshaping.heuristics.pipeline import HeuristicsNotObtained, obtain_heuristics, sample_states
    from qshaping.heuristics.providers import ProviderError, parse_provider_spec

    try:
        provider = parse_provider_spec(sc.heuristic)
        states = sample_states(task, 500, seed)
        result = obtain_heuristics(provider, task, states, samples=sc.samples, retries=sc.retries, seed=seed,
                                   record_dir=record_dir)
        return result.best.code
    except (HeuristicsNotObtained, ProviderError) as e:
        raise RunError(f"no usable heuristic from {sc.heuristic!r}: {e}") from e


def store_program(run_dir: Path, code: str) -> Path:
    """Store ``code`` as the run's heuristic program (later phases and resumes read it from there)."""
    program = Path(run_dir) / HEURISTIC_DIR / PROGRAM
    atomic_write_text(program, code)
    return program


def prepare_program(trainer: Trainer, sc: ShapingConfig) -> Path:
    """Obtain the run's heuristic program from its provider (once) and store it with its records."""
    program = trainer.run_dir / HEURISTIC_DIR / PROGRAM
    if program.exists():
        return program
    records = trainer.run_dir / HEURISTIC_DIR / "records"
    return store_program(trainer.run_dir, obtain_program(trainer.task, sc, trainer.cfg.seed, records))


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
    from qshaping.heuristics.sandbox import SandboxError, run_heuristic

    code = prepare_program(trainer, sc).read_text()
    states = visited_states(trainer, sc.n_states, name)
    try:
        hs = run_heuristic(code, trainer.task, states, trainer.cfg.seed)
    except SandboxError as e:
        raise RunError(f"the heuristic program failed on visited states ({e.reason}): {e.message}") from e
    hs = dataclasses.replace(hs, provenance={"program": f"{HEURISTIC_DIR}/{PROGRAM}", "step": trainer.t,
                                             "provider": sc.heuristic, "n_states": len(states)})
    hs.save(path)
    return hs, rel
