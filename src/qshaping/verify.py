"""Rapid verification (the paper's claim): a heuristic's effect is visible right after shaping.

:func:`verify` explores a short while with random actions, evaluates the fresh (unshaped) agent, shapes it
with the heuristic as ``qshaping train`` would (the task's recipe: Eq. 1 mixed with TD on the explored data
unless the recipe skips it, then Eq. 2), and evaluates it again on the same fixed episode starts; then it trains
on under the held, shaped actor until the trust check gives its verdict, as in a run. About a minute on this
machine with the defaults. :func:`refine` closes the loop: the
verdict and the contract report go back to the provider as feedback, for a few rounds, and the best program
is kept.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np

from qshaping.algorithm import QShaping
from qshaping.fileio import atomic_write_text
from qshaping.program import store_program
from qshaping.recipes import default_config
from qshaping.run import Trainer
from qshaping.tasks import get_task


@dataclass(frozen=True)
class Verdict:
    """Unshaped vs shaped evaluation on the same episode starts."""

    task: str
    before_return: float
    after_return: float
    before_std: float
    after_std: float
    before_success: Optional[float]
    after_success: Optional[float]
    episodes: int
    n_good: int
    n_bad: int
    trusted: Optional[bool] = None  # the trust check's verdict (None: off, or no verdict within the cap)

    @property
    def improvement(self) -> float:
        return self.after_return - self.before_return

    @property
    def helps(self) -> bool:
        """Shaped beats unshaped by more than two standard errors (or by success rate where there is one)."""
        if self.before_success is not None and self.after_success is not None \
                and self.after_success != self.before_success:
            return self.after_success > self.before_success
        se = np.sqrt((self.before_std ** 2 + self.after_std ** 2) / self.episodes)
        return bool(self.improvement > 2 * se)

    def format(self) -> str:
        succ = ""
        if self.before_success is not None:
            succ = f", success {self.before_success:.0%} -> {self.after_success:.0%}"
        word = "HELPS" if self.helps else "does not help"
        trust = {None: "", True: "; the trust check keeps it", False: "; the trust check DROPS it"}[self.trusted]
        return (f"{self.task}: unshaped {self.before_return:.1f} +- {self.before_std:.1f} -> shaped "
                f"{self.after_return:.1f} +- {self.after_std:.1f} over {self.episodes} episodes{succ} "
                f"({self.n_good} good / {self.n_bad} bad triples): the heuristic {word}{trust}")

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "improvement": self.improvement, "helps": self.helps}


def verify(task: str, code: str, *, explore_steps: int = 2_000, episodes: int = 5, seed: int = 0,
           shaping: Mapping[str, Any] = (), hidden: tuple[int, ...] = (256, 256),
           run_dir: Optional[Path] = None) -> Verdict:
    """Shape a fresh agent with the program ``code`` after ``explore_steps`` random steps; compare returns.

    The shaping configuration is the task's recipe under ``shaping`` (one phase, at ``explore_steps``)."""
    cfg = default_config(task, "qshaping", steps=explore_steps, seed=seed, population=1,
                         td3={"hidden": tuple(hidden), "learning_starts": explore_steps},
                         eval={"every": explore_steps, "episodes": episodes},
                         shaping={**dict(shaping), "at": (explore_steps,)})
    trust_cap = (cfg.shaping.trust_episodes + 1) * get_task(task).max_episode_steps  # room for the verdict
    cfg = dataclasses.replace(cfg, steps=explore_steps + trust_cap)
    qs = QShaping(cfg.shaping)
    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer.create(cfg, Path(run_dir) if run_dir else Path(tmp) / "verify", [qs])
        store_program(tr.run_dir, code)
        while tr.t < explore_steps:
            tr.step()
        before = tr.evaluate()
        log = qs.shaping_phase(tr, "shaping0", explore_steps)
        after = tr.last_eval[1]
        while cfg.shaping.trust_episodes > 0 and not qs.state.trusted and tr.t < cfg.steps:
            tr.step()  # on under the held, shaped actor until the trust check gives its verdict
        tr.close_writer()
    return Verdict(task=task, before_return=float(before.return_mean[0]), after_return=float(after.return_mean[0]),
                   before_std=float(before.return_std[0]), after_std=float(after.return_std[0]),
                   before_success=None if before.success_rate is None else float(before.success_rate[0]),
                   after_success=None if after.success_rate is None else float(after.success_rate[0]),
                   episodes=episodes, n_good=int(log["n_good"]), n_bad=int(log["n_bad"]),
                   trusted=qs.state.trusted.get("0"))


@dataclass(frozen=True)
class RefineRound:
    """One round of the refinement loop: the program, its contract report, and its verdict if it ran."""

    round: int
    code: Optional[str]
    contract: dict[str, Any]
    verdict: Optional[dict[str, Any]]

    @property
    def score(self) -> float:
        """The verdict's improvement (unshaped -> shaped return); -inf for programs that failed the contract."""
        return float(self.verdict["improvement"]) if self.verdict else float("-inf")


def _feedback_text(r: RefineRound) -> str:
    if r.verdict is None:
        return ("Your program failed the contract checks:\n" + json.dumps(r.contract.get("checks", {}), indent=1)
                + "\nFix it and reply with the complete program in one ```python block.")
    v = r.verdict
    return (f"Your program passed the contract. Rapid verification on the task: a fresh agent shaped with it "
            f"scored {v['after_return']:.1f} against {v['before_return']:.1f} unshaped "
            f"(improvement {v['improvement']:.1f}; success {v['before_success']} -> {v['after_success']}). "
            "Improve the heuristic so the shaped agent does better: better good actions, more informative bad "
            "actions, better coverage of the states the agent visits. Reply with the complete program in one "
            "```python block.")


def refine(provider: Any, task_id: str, rounds: int = 3, *, seed: int = 0, record_dir: Optional[Path] = None,
           **verify_kwargs: Any) -> tuple[Optional[str], list[RefineRound]]:
    """Provider writes a program, :func:`verify` scores it, score and contract report go back as feedback.

    Runs ``rounds`` rounds (one for providers that cannot take feedback) and returns the best program (the
    largest improvement among those that passed the contract; None if none did) and every round's record.
    Provider responses are cached by the provider layer, so a rerun asks no network.
    """
    from qshaping.heuristics.contract import check_program
    from qshaping.heuristics.pipeline import sample_states
    from qshaping.heuristics.prompt import build_prompt
    from qshaping.tasks import get_task

    task = get_task(task_id)
    prompt = build_prompt(task)
    states = sample_states(task, 500, seed)
    history: list[RefineRound] = []
    feedback: list[dict[str, str]] = []
    for k in range(rounds if provider.accepts_feedback else 1):
        gen = provider.generate(prompt, 1, feedback=feedback or None, attempt=k)[0]
        report = check_program(gen.code, task, states, seed) if gen.code else None
        contract = report.to_dict() if report else {"passed": False, "checks": {"extract": gen.extract_error}}
        verdict = None
        if report is not None and report.passed:
            verdict = verify(task_id, gen.code, seed=seed, **verify_kwargs).to_dict()
        r = RefineRound(round=k, code=gen.code, contract=contract, verdict=verdict)
        history.append(r)
        if record_dir is not None:
            record_dir.mkdir(parents=True, exist_ok=True)
            if gen.code:
                atomic_write_text(record_dir / f"round{k}.py", gen.code)
            atomic_write_text(record_dir / f"round{k}.json", json.dumps(
                {"round": k, "contract": contract, "verdict": verdict, "generation": gen.to_dict()}, indent=2,
                default=str) + "\n")
        feedback += [{"role": "assistant", "content": gen.reply}, {"role": "user", "content": _feedback_text(r)}]
    passing = [r for r in history if r.verdict is not None]
    best = max(passing, key=lambda r: (r.score, -r.round)) if passing else None
    return (best.code if best else None), history
