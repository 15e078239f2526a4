"""Methods as schedules: which phases (events) a run has on top of the plain TD3 loop.

- ``td3`` / ``ddpg``: none, unless ``cfg.selection`` asks for best-K-of-P selection (the fair baseline for
  Q-shaping's selection).
- ``qshaping``: a shaping phase at every step of ``cfg.shaping.at`` (paper: once, after 5k exploration steps),
  then selection (paper: at 15k, keep 10 of 20) if ``cfg.selection`` is set.

The heuristic program is obtained once per run (:func:`prepare_heuristic`, before training starts, so a
provider failure costs no training) and stored in ``<run>/heuristic/``; each shaping phase runs it in the
sandbox on states the members visited and stores the resulting set there too. A resumed run reads both
files and never asks the provider again. Keeping this a function of ``config.json`` lets
``Trainer.resume`` rebuild the same schedule.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from qshaping.config import RunConfig, ShapingConfig
from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.run import Event, RunError, Trainer, atomic_write_text
from qshaping.seeding import SeedTree
from qshaping.shaping.phases import rank_members, shape, triples_from_set
from qshaping.tasks import Task

HEURISTIC_DIR = "heuristic"
PROGRAM = "program.py"


# -- the heuristic program of a run ----------------------------------------------------------------------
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
    program.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(program, code)
    return program


def prepare_heuristic(trainer: Trainer) -> Path:
    """Obtain the run's heuristic program from its provider (once) and store it with its records."""
    program = trainer.run_dir / HEURISTIC_DIR / PROGRAM
    if program.exists():
        return program
    records = trainer.run_dir / HEURISTIC_DIR / "records"
    return store_program(trainer.run_dir, obtain_program(trainer.task, trainer.cfg.shaping, trainer.cfg.seed, records))


def visited_states(trainer: Trainer, n: int, name: str) -> np.ndarray:
    """Up to ``n`` states pooled from every live member's replay buffer, drawn by a stream named after the phase."""
    pooled = np.concatenate([trainer.buffer.states(p) for p in range(len(trainer.member_ids))])
    rng = SeedTree(trainer.cfg.seed).numpy(f"heuristic_states/{name}")
    take = rng.choice(len(pooled), size=min(n, len(pooled)), replace=False)
    return pooled[np.sort(take)].astype(np.float64)


def heuristic_set(trainer: Trainer, name: str) -> tuple[HeuristicSet, str]:
    """The heuristic set of shaping phase ``name``: read from the run folder, or made by the sandbox now."""
    rel = f"{HEURISTIC_DIR}/{name}.npz"
    path = trainer.run_dir / rel
    if path.exists():
        return HeuristicSet.load(path), rel
    from qshaping.heuristics.sandbox import SandboxError, run_heuristic

    code = prepare_heuristic(trainer).read_text()
    states = visited_states(trainer, trainer.cfg.shaping.n_states, name)
    try:
        hs = run_heuristic(code, trainer.task, states, trainer.cfg.seed)
    except SandboxError as e:
        raise RunError(f"the heuristic program failed on visited states ({e.reason}): {e.message}") from e
    hs = dataclasses.replace(hs, provenance={"program": f"{HEURISTIC_DIR}/{PROGRAM}", "step": trainer.t,
                                             "provider": trainer.cfg.shaping.heuristic, "n_states": len(states)})
    hs.save(path)
    return hs, rel


# -- events ------------------------------------------------------------------------------------------------
def shaping_event(cfg: RunConfig, step: int, index: int) -> Event:
    """Q-network and policy-network shaping of every live member at per-agent step ``step``."""
    name = f"shaping{index}"

    def fn(tr: Trainer) -> dict[str, Any]:
        sc = tr.cfg.shaping
        if step == min(sc.at) and sc.trust_episodes > 0 and sc.trust_reset:
            tr.save_pre_shaping_actors()  # what a member that fails the trust check gets back
        if not tr.trusted().any():  # every member failed the trust check: the program is not run again
            return {"skipped": "no member trusts the heuristic", "members": list(tr.member_ids)}
        hs, rel = heuristic_set(tr, name)
        triples = triples_from_set(hs, tr.scaler.low, tr.scaler.high)
        gens = [SeedTree(tr.cfg.seed + m).numpy(f"shaping/{name}") for m in tr.member_ids]
        before = tr.last_eval[1].return_mean.tolist() if tr.last_eval and tr.last_eval[0] == tr.t else None

        def td_loss():
            return tr.agent.critic_loss(tr.buffer.sample(tr.cfg.td3.batch_size, tr.rng_buffer), tr.rng_target)[0]

        untrusted = np.flatnonzero(~tr.trusted())  # members that failed the trust check are left alone
        snap = tr.agent.snapshot_members(untrusted) if len(untrusted) else None
        log, q_offset = shape(tr.agent, triples, sc, gens, td_loss=td_loss if tr.buffer.size else None)
        if snap is not None:
            tr.agent.restore_members(snap)
            log["untrusted"] = [tr.member_ids[i] for i in untrusted]
        tr.state["anneal"] = {"set": rel, "start": tr.t}
        if q_offset is not None:  # advantage targets: annealing must use the same per-member baselines
            offsets = f"{HEURISTIC_DIR}/{name}-q-offset.npz"
            np.savez(tr.run_dir / offsets, q_offset=q_offset, member_ids=np.asarray(tr.member_ids))
            tr.state["anneal"]["q_offset"] = offsets
        after = tr.evaluate()  # the paper's "rapid verification": the heuristic's effect, right away
        return {"set": rel, "n_good": hs.n_good, "n_bad": hs.n_bad, "members": list(tr.member_ids),
                "eval_before": before, "eval_after": after.return_mean.tolist(),
                "success_after": None if after.success_rate is None else after.success_rate.tolist(), **log}

    return Event(step=step, name=name, fn=fn)


def selection_event(cfg: RunConfig) -> Event:
    """Keep the best ``selection.keep`` live members (success rate first, then return) at ``selection.at``."""
    sel = cfg.selection

    def fn(tr: Trainer) -> dict[str, Any]:
        res = tr.last_eval[1] if tr.last_eval and tr.last_eval[0] == tr.t else tr.evaluate()
        order = rank_members(res.return_mean, res.success_rate)
        keep = sorted(order[:sel.keep])
        ids = list(tr.member_ids)
        log = {"ranking": [ids[i] for i in order], "kept": [ids[i] for i in keep],
               "dropped": [ids[i] for i in order[sel.keep:]], "returns": {ids[i]: float(res.return_mean[i])
                                                                             for i in range(len(ids))}}
        tr.select_members(keep)
        return log

    return Event(step=sel.at, name="selection", fn=fn)


def events_for(cfg: RunConfig) -> Sequence[Event]:
    """The phases of a run, rebuilt from its configuration alone."""
    events: list[Event] = []
    if cfg.method == "qshaping":
        events += [shaping_event(cfg, step, i) for i, step in enumerate(cfg.shaping.at)]
    if cfg.selection is not None:
        events.append(selection_event(cfg))
    return events


def open_run(cfg: RunConfig, run_dir: Path, argv: Optional[Sequence[str]] = None) -> Trainer:
    """Resume the run in ``run_dir`` if there is one, else create it from ``cfg`` (with its method's phases)."""
    if (Path(run_dir) / "config.json").exists():
        return Trainer.resume(run_dir, events_for)
    return Trainer.create(cfg, run_dir, events_for(cfg), argv=argv)


def prepare(trainer: Trainer) -> None:
    """Work a method needs before training starts (Q-shaping: obtain and store the heuristic program)."""
    if trainer.cfg.method == "qshaping":
        prepare_heuristic(trainer)


def event_log(run_dir: Path) -> list[dict[str, Any]]:
    """The phases a run went through (events.jsonl)."""
    path = Path(run_dir) / "events.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []
