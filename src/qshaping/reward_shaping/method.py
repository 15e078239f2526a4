"""``--method reward-shaping``: TD3 on the true reward plus the heuristic's bonus, as a run of its own.

The program comes from the same providers as Q-shaping's (``--heuristic SPEC``), once per run, before
training. It labels the states the members visit with uniform random actions during their first
``td3.learning_starts`` steps (the states a Q-shaping run with the same seeds hands its first phase), and its
triples become the bonus of :mod:`qshaping.reward_shaping.heuristic_reward` for the whole run. Evaluation uses
the true reward. The run folder holds the program, its records and the set (``reward_shaping/``), so a
resumed run rebuilds the same shaped task and never asks the provider again.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Optional, Sequence

from qshaping.config import RunConfig
from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.program import HEURISTIC_DIR, obtain_program, record_isolation, visited_states
from qshaping.reward_shaping.heuristic_reward import (RS_DIR, RewardShapingSpec, create_reward_shaped_run,
                                                      resume_reward_shaped_run)
from qshaping.run import RunError, Trainer
from qshaping.tasks import Task, get_task

STATES_NAME = "shaping0"  # the states are drawn as Q-shaping's first phase draws them


def random_action_set(cfg: RunConfig, task: Task, code: str, n_states: int) -> HeuristicSet:
    """The program's set on the states ``cfg``'s members visit by ``learning_starts`` (uniform random actions).

    Members act uniformly at random until ``learning_starts`` and no update runs, so stepping a throwaway
    trainer that far reproduces their buffers; the states are drawn as a first shaping phase draws them."""
    from qshaping.heuristics.sandbox import SandboxError, run_heuristic

    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(cfg, Path(tmp), task=task)
        while tr.t < cfg.td3.learning_starts:
            tr.step()
        states = visited_states(tr, n_states, STATES_NAME)
    try:
        hs = run_heuristic(code, task, states, cfg.seed)
    except SandboxError as e:
        raise RunError(f"the heuristic program failed on visited states ({e.reason}): {e.message}") from e
    return HeuristicSet(**{k: getattr(hs, k) for k in ("good_states", "good_actions", "good_q", "bad_states",
                                                       "bad_actions", "bad_q")},
                        provenance={**hs.provenance, "n_states": len(states), "states": f"visited by step "
                                    f"{cfg.td3.learning_starts} (uniform random actions), drawn as {STATES_NAME}"})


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


__all__ = ["create_run", "is_reward_shaped", "random_action_set", "resume_reward_shaped_run"]
