"""``--method reward-shaping``: TD3 on the true reward plus the heuristic's bonus, as a run of its own.

The program comes from the same providers as Q-shaping's (``--heuristic SPEC``), once per run, before
training. It labels the states the members visit with uniform random actions during their first
``td3.learning_starts`` steps (the states a Q-shaping run with the same seeds hands its first phase), and its
triples become the bonus of :mod:`qshaping.reward_shaping.heuristic_reward` for the whole run. At each step of
``reward_shaping.relabel_at`` (MetaWorld: Q-shaping's re-shaping steps) the program labels states the members
have visited, drawn as Q-shaping's phase of that rank draws them, and the bonus is refit on every set so far
(:class:`Relabel`); rewards already in the replay buffer keep the bonus they were paid. Evaluation uses the
true reward. The run folder holds the program, its records and the sets (``reward_shaping/``), so a resumed run
rebuilds the same shaped task and never asks the provider again.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Optional, Sequence

from qshaping.config import RewardShapingConfig, RunConfig
from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.program import HEURISTIC_DIR, PROGRAM, label_states, obtain_program, record_isolation, visited_states
from qshaping.reward_shaping.heuristic_reward import (RS_DIR, RewardShapingSpec, create_reward_shaped_run,
                                                      relabel_set_path, resume_reward_shaped_run, sets_until)
from qshaping.run import Event, Hook, RunError, Trainer
from qshaping.tasks import Task, get_task

STATES_NAME = "shaping0"  # the states are drawn as Q-shaping's first phase draws them


def random_action_set(cfg: RunConfig, task: Task, code: str, n_states: int) -> HeuristicSet:
    """The program's set on the states ``cfg``'s members visit by ``learning_starts`` (uniform random actions).

    Members act uniformly at random until ``learning_starts`` and no update runs, so stepping a throwaway
    trainer that far reproduces their buffers; the states are drawn as a first shaping phase draws them."""
    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(cfg, Path(tmp), task=task)
        while tr.t < cfg.td3.learning_starts:
            tr.step()
        states = visited_states(tr, n_states, STATES_NAME)
    hs = label_states(code, task, states, cfg.seed)
    return HeuristicSet(**{k: getattr(hs, k) for k in ("good_states", "good_actions", "good_q", "bad_states",
                                                       "bad_actions", "bad_q")},
                        provenance={**hs.provenance, "n_states": len(states), "states": f"visited by step "
                                    f"{cfg.td3.learning_starts} (uniform random actions), drawn as {STATES_NAME}"})


class Relabel(Hook):
    """``reward_shaping.relabel_at``: at each of its steps the program labels ``n_states`` states the members
    visited (drawn as Q-shaping's phase ``shaping<i>`` draws them), and the bonus is refit on every set so far."""

    name = "relabel"

    def __init__(self, rs: RewardShapingConfig) -> None:
        self.rs = rs

    def events(self) -> Sequence[Event]:
        return [Event(step, f"relabel{i}", lambda tr, i=i: self.relabel(tr, i))
                for i, step in enumerate(self.rs.relabel_at, start=1)]

    def relabel(self, tr: Trainer, i: int) -> dict:
        path = relabel_set_path(tr.run_dir, i)
        if not path.exists():  # else a killed attempt made it: the same states, so the same set
            code = (tr.run_dir / RS_DIR / PROGRAM).read_text()
            states = visited_states(tr, self.rs.n_states, f"shaping{i}")
            hs = label_states(code, tr.eval_task, states, tr.cfg.seed)  # the true task: the program's TASK
            hs = dataclasses.replace(hs, provenance={**hs.provenance, "step": tr.t, "n_states": len(states),
                                                     "states": f"visited by step {tr.t}, drawn as shaping{i}"})
            hs.save(path)
        sets = sets_until(tr.run_dir, tr.t)  # ends with this relabelling's set, read back as a resume reads it
        estimator = tr.task.maker.estimator
        estimator.fit(sets)
        return {"set": f"{RS_DIR}/{path.name}", "n_good": sets[-1].n_good, "n_bad": sets[-1].n_bad,
                "n_triples": estimator.n_triples, "bandwidth": estimator.bandwidth}


def create_run(cfg: RunConfig, run_dir: Path, hooks: Sequence = (), argv: Optional[Sequence[str]] = None,
               code: Optional[str] = None) -> Trainer:
    """A new reward-shaping run: obtain the program (unless ``code`` is given), label, train on the bonus."""
    rs = cfg.reward_shaping
    if rs is None:
        raise RunError(f"method {cfg.method!r} has no reward_shaping config")
    task = get_task(cfg.task)
    if code is None:
        code = obtain_program(task, rs.heuristic, cfg.seed, Path(run_dir) / HEURISTIC_DIR / "records")
    hs = random_action_set(cfg, task, code, rs.n_states)
    spec = RewardShapingSpec(base_task=task.id, weight=rs.weight, gamma=cfg.td3.gamma, k=rs.k, support=rs.support,
                             source=rs.heuristic)
    trainer = create_reward_shaped_run(cfg, run_dir, spec, hs, hooks, program=code, argv=argv)
    record_isolation(run_dir, hs)
    return trainer


def is_reward_shaped(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds a reward-shaped run (its shaped task is rebuilt from the folder)."""
    return (Path(run_dir) / RS_DIR).is_dir() and (Path(run_dir) / "config.json").exists()


__all__ = ["Relabel", "create_run", "is_reward_shaped", "random_action_set", "resume_reward_shaped_run"]
