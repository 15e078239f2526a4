"""Unbiased optimality: a wrong heuristic costs Q-shaping time, not the optimum; as a reward, it costs the optimum.

Methods (same seeds, same TD3 backbone, same evaluation protocol; each a population of K = --seeds members,
i.e. K single runs with seeds s..s+K-1, no selection):

  td3          plain TD3
  qs-library   Q-shaping with the task's hand-written library heuristic (once, at --shape-at)
  qs-flip      Q-shaping with corrupt:flip:library   (good and bad swapped, Q negated)
  qs-random    Q-shaping with corrupt:random:library (every action uniform random)
  rs-flip      TD3 on rewards shaped by the *same* flip heuristic set, for the whole run
  rs-random    TD3 on rewards shaped by the same random heuristic set
  rs-library   (optional) TD3 on rewards shaped by the library heuristic set

The reward-shaping sets are exactly the Q-shaping runs' sets: the corrupt program runs in the sandbox, with the
run's seed, on the states a Q-shaping run with the same seeds has visited by --shape-at (uniform random actions
before learning starts, so a short random rollout reproduces them). The bonus is ``weight * (1 - gamma) *
Q_hat(s, a)`` (see ``qshaping.reward_shaping.heuristic_reward``); evaluation always uses the true reward.

At the end of the budget it prints each method's final evaluation return (mean +- std over seeds, 95% CI) and
a verdict per corruption: Q-shaping-with-corrupt should not be significantly below TD3 (Welch test, one-sided,
p >= alpha), reward-shaping-with-corrupt should be (p < alpha).

Every option of ``qshaping train`` is a flag here, with the same defaults (the task's recipe: ``qshaping
options``), for every method alike; TD3's learning starts at the first shaping step unless --learning-starts
says otherwise. Usage (each method's run in its own resumable folder under --out; finished runs are reused):
  python benchmarks/unbiasedness.py --task Pendulum-v1 --steps 20000 --seeds 2 [--methods td3 qs-flip rs-flip]
      [--rs-weight 1.0] [--out DIR] [any `qshaping train` option]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
from scipy import stats

from qshaping.config import RunConfig, TD3Config, load_config
from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.heuristics.library import load_library_program
from qshaping.heuristics.providers.corrupt import corrupt_program, parse_corruption
from qshaping.heuristics.sandbox import run_heuristic
from qshaping.methods import hooks_for, open_run
from qshaping.options import add_run_options, config_from_args
from qshaping.program import store_program, visited_states
from qshaping.reward_shaping import RewardShapingSpec, create_reward_shaped_run, resume_reward_shaped_run
from qshaping.reward_shaping.heuristic_reward import SHAPED_SUFFIX
from qshaping.run import Trainer, read_metrics, run_complete
from qshaping.tasks import Task, get_task

ALL_METHODS = ("td3", "qs-library", "qs-flip", "qs-random", "rs-flip", "rs-random", "rs-library")
DEFAULT_METHODS = ALL_METHODS[:-1]
SHAPING_NAME = "shaping0"  # the name algorithm.QShaping gives the first shaping phase


def heuristic_spec(kind: str) -> str:
    """Provider spec of a heuristic kind: ``library`` or a corruption of it (``corrupt:flip:library``)."""
    return "library" if kind == "library" else f"corrupt:{kind}:library"


def heuristic_program(task: Task, kind: str) -> str:
    """The library program of ``task``, corrupted by ``kind`` unless ``kind == "library"``."""
    code = load_library_program(task.id)
    if kind == "library":
        return code
    low, high = task.action_bounds()
    return corrupt_program(code, parse_corruption(kind), action_low=low.tolist(), action_high=high.tolist(),
                           q_scale=task.q_scale)


def base_config(args: argparse.Namespace, method: str, kind: Optional[str]) -> RunConfig:
    """The run config every method shares (K members, no selection, learning from the first shaping step);
    Q-shaping adds its phases with the ``kind`` program."""
    qs = config_from_args(args, method="qshaping", population=args.seeds, no_selection=True,
                          **{"shaping.heuristic": heuristic_spec(kind or "library")})
    starts = getattr(args, "td3.learning_starts") or qs.shaping.at[0]
    cfg = config_from_args(args, method="qshaping" if method.startswith("qs-") else "td3", population=args.seeds,
                           no_selection=True, **{"shaping.heuristic": heuristic_spec(kind or "library"),
                                                 "td3.learning_starts": starts})
    return cfg


def reward_shaping_set(cfg: RunConfig, task: Task, code: str, n_states: int) -> HeuristicSet:
    """The heuristic set a Q-shaping run with ``cfg``'s seeds would get at its shaping step (step ``shape_at``).

    Members act uniformly at random until ``learning_starts`` (== the shaping step here), so stepping a throwaway
    trainer that far, without updates, reproduces their buffers; the states are then drawn exactly as
    ``qshaping.methods.heuristic_set`` draws them, and the program runs in the sandbox with the run's seed.
    """
    shape_at = cfg.td3.learning_starts
    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(cfg, Path(tmp), task=task)
        while tr.t < shape_at:
            tr.step()  # t <= learning_starts: uniform actions, no TD update
        states = visited_states(tr, n_states, SHAPING_NAME)
    hs = run_heuristic(code, task, states, cfg.seed)
    return HeuristicSet(**{k: getattr(hs, k) for k in ("good_states", "good_actions", "good_q", "bad_states",
                                                       "bad_actions", "bad_q")},
                        provenance={**hs.provenance, "n_states": len(states), "states": f"visited by step {shape_at} "
                                    f"(uniform random actions), drawn as {SHAPING_NAME}"})


def run_method(method: str, args: argparse.Namespace, out: Path) -> Path:
    """Train (or resume, or reuse) one method's run; returns its folder."""
    run_dir = out / method
    family, _, kind = method.partition("-")
    kind = kind or None
    task = get_task(args.task)
    cfg = base_config(args, method, kind)
    stored = cfg if family != "rs" else dataclasses.replace(cfg, task=cfg.task + SHAPED_SUFFIX)
    if (run_dir / "config.json").exists() and load_config(run_dir / "config.json") != stored:
        raise SystemExit(f"{run_dir} holds a run with another configuration (a copied or older run?); "
                         f"use another --out")
    if run_complete(run_dir):
        return run_dir
    if family == "rs":
        if (run_dir / "config.json").exists():
            tr = resume_reward_shaped_run(run_dir, hooks_for)
        else:
            code = heuristic_program(task, kind)
            hs = reward_shaping_set(cfg, task, code, base_config(args, "qs-" + kind, kind).shaping.n_states)
            spec = RewardShapingSpec(base_task=task.id, weight=args.rs_weight, gamma=cfg.td3.gamma,
                                     source=heuristic_spec(kind))
            tr = create_reward_shaped_run(cfg, run_dir, spec, hs, hooks_for(cfg), program=code)
    else:
        tr = open_run(cfg, run_dir)
        if family == "qs" and tr.t == 0:  # the (corrupted) library program; no provider involved
            store_program(run_dir, heuristic_program(task, kind))
    t0 = time.time()
    tr.train(progress=False)
    print(f"[{method}] trained in {time.time() - t0:.0f} s -> {run_dir}", flush=True)
    return run_dir


# ----------------------------------------------------------------------------------------------- statistics
def final_returns(run_dir: Path, last: int) -> np.ndarray:
    """Per member: mean eval return over its last ``last`` evaluations (true reward)."""
    rows = read_metrics(run_dir)
    by: dict[int, list[tuple[int, float]]] = {}
    for r in rows:
        by.setdefault(int(r["member"]), []).append((int(r["step"]), float(r["return_mean"])))
    return np.array([np.mean([v for _, v in sorted(pts)[-last:]]) for _, pts in sorted(by.items())])


def summarise(values: np.ndarray) -> dict[str, float]:
    """Mean, sample std and t-based 95% CI over seeds (CI is NaN with one seed)."""
    n = len(values)
    mean = float(np.mean(values))
    sd = float(np.std(values, ddof=1)) if n > 1 else float("nan")
    half = float(stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n)) if n > 1 else float("nan")
    return {"n": n, "mean": mean, "std": sd, "ci_low": mean - half, "ci_high": mean + half}


def compare(x: np.ndarray, ref: np.ndarray) -> dict[str, Any]:
    """Welch test of ``x`` against ``ref``: two-sided p and one-sided p for "x is lower"."""
    if len(x) < 2 or len(ref) < 2:
        return {"p_two_sided": float("nan"), "p_lower": float("nan")}
    if np.std(x) == 0 and np.std(ref) == 0:  # no spread at all: equal constants, or a sure difference
        mx, mr = float(np.mean(x)), float(np.mean(ref))
        return {"p_two_sided": 1.0 if mx == mr else 0.0, "p_lower": 0.0 if mx < mr else 1.0}
    t = stats.ttest_ind(x, ref, equal_var=False)
    p_two = float(t.pvalue)
    p_lower = p_two / 2 if t.statistic < 0 else 1.0 - p_two / 2
    return {"t": float(t.statistic), "p_two_sided": p_two, "p_lower": p_lower}


def verdicts(finals: dict[str, np.ndarray], alpha: float) -> tuple[list[str], Optional[bool]]:
    """Lines of the verdict and whether the paper's claim holds on every corruption run here (None: untested)."""
    lines, ok = [], []
    if "td3" not in finals:
        return ["(no td3 run: nothing to compare against)"], None
    ref = finals["td3"]
    for kind in ("library", "flip", "random"):
        for family, want_lower in (("qs", False), ("rs", True)):
            m = f"{family}-{kind}"
            if m not in finals:
                continue
            c = compare(finals[m], ref)
            if math.isnan(c["p_lower"]):
                lines.append(f"{m:11s} vs td3: needs >= 2 seeds per method for a test")
                continue
            lower = c["p_lower"] < alpha
            what = "significantly LOWER" if lower else ("within noise" if c["p_two_sided"] >= alpha else "higher")
            expect = "" if kind == "library" else ("  [as claimed]" if lower == want_lower else "  [NOT as claimed]")
            lines.append(f"{m:11s} vs td3: {what:19s} (Welch p_lower={c['p_lower']:.3f}, "
                         f"p_two_sided={c['p_two_sided']:.3f}){expect}")
            if kind != "library":
                ok.append(lower == want_lower)
    return lines, (all(ok) if ok else None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_options(ap, exclude=("method", "population"))
    ap.add_argument("--seeds", type=int, default=2, help="members (= single runs) per method")
    ap.add_argument("--rs-weight", type=float, default=1.0, help="reward-shaping bonus weight")
    ap.add_argument("--last", type=int, default=1, help="final return = mean of each seed's last N evaluations")
    ap.add_argument("--alpha", type=float, default=0.05)
    ap.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), choices=ALL_METHODS)
    ap.add_argument("--out", default=None)
    ap.add_argument("--pool", nargs="+", metavar="DIR", default=None,
                    help="train nothing: pool the finished comparisons in these folders (disjoint seed groups)")
    args = ap.parse_args()
    if args.pool:
        return pool([Path(d) for d in args.pool], args.alpha)
    torch.set_num_threads(1)
    ref = base_config(args, "qs-library", "library")
    out = Path(args.out or f"benchmarks/results/unbiased-{ref.task}")
    out.mkdir(parents=True, exist_ok=True)
    print(f"{ref.task}: {ref.steps} steps, {args.seeds} seeds from {ref.seed}, reward-shaping weight "
          f"{args.rs_weight}; methods {' '.join(args.methods)}; td3 {json.dumps(dataclasses.asdict(ref.td3))}; "
          f"shaping {json.dumps(dataclasses.asdict(ref.shaping))}", flush=True)
    dirs = {m: run_method(m, args, out) for m in args.methods}
    finals = {m: final_returns(d, args.last) for m, d in dirs.items()}

    table, lines, claim = report(finals, args.alpha, args.last)
    for m, d in dirs.items():
        rows = read_metrics(d)
        steps = sorted({int(r["step"]) for r in rows})
        curve = [np.mean([float(r["return_mean"]) for r in rows if int(r["step"]) == s]) for s in steps]
        print(f"{m:11s} curve: " + " ".join(f"{s}:{c:.0f}" for s, c in zip(steps, curve)))
    print_verdict(lines, claim, args.alpha, args.seeds)
    (out / "summary.json").write_text(json.dumps({"final": table, "verdict": lines, "claim_supported": claim,
                                                  "args": vars(args)}, indent=2) + "\n")


def report(finals: dict[str, np.ndarray], alpha: float, last: int) -> tuple[dict, list[str], Optional[bool]]:
    """Print the final-return table; return it with the verdict lines and the claim's status."""
    print(f"\nfinal eval return (true reward; mean of the last {last} evaluation(s) per seed)")
    print(f"{'method':11s} {'mean':>9s} {'std':>8s} {'95% CI':>21s}   per seed")
    table = {}
    for m, v in finals.items():
        s = summarise(v)
        table[m] = {**s, "per_seed": v.tolist()}
        print(f"{m:11s} {s['mean']:9.1f} {s['std']:8.1f} [{s['ci_low']:9.1f}, {s['ci_high']:9.1f}]   "
              + " ".join(f"{x:.1f}" for x in v))
    return (table, *verdicts(finals, alpha))


def print_verdict(lines: list[str], claim: Optional[bool], alpha: float, seeds: int) -> None:
    """Print the verdict lines, a warning when there are too few seeds, and the claim's status."""
    print(f"\nverdict (alpha={alpha}; Q-shaping with a corrupt heuristic should not be lower than TD3, "
          f"reward shaping with it should be):")
    for line in lines:
        print("  " + line)
    if seeds < 3:
        print(f"  note: {seeds} seeds per method give a Welch test very little power; prefer >= 5")
    print("  CLAIM " + {True: "SUPPORTED", False: "NOT SUPPORTED", None: "NOT TESTED"}[claim]
          + " on this task and budget")


# arguments that may differ between the pooled comparisons (the seeds and where the runs are)
POOL_FREE = ("seed", "seeds", "out", "methods", "pool")
# arguments added after some summaries were written, with the value those runs had
ADDED_LATER = {"n_step": TD3Config().n_step, "policy_delay": TD3Config().policy_delay}


def pool(folders: list[Path], alpha: float) -> None:
    """Pool finished comparisons over disjoint seed groups (their summary.json) into one verdict per method.

    Only the methods every folder has are pooled; the folders must agree on every other argument."""
    sums = [json.loads((f / "summary.json").read_text()) for f in folders]

    def settings(summary: dict) -> dict:
        return {k: v for k, v in {**ADDED_LATER, **summary["args"]}.items() if k not in POOL_FREE}

    base = settings(sums[0])
    seeds: list[int] = []
    for f, s in zip(folders, sums):
        other = settings(s)
        if other != base:
            diff = sorted(k for k in set(base) | set(other) if base.get(k) != other.get(k))
            raise SystemExit(f"{f} was run with other settings ({', '.join(diff)}); only seed groups can be pooled")
        seeds += range(s["args"]["seed"], s["args"]["seed"] + s["args"]["seeds"])
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"the folders' seed groups overlap: {sorted(seeds)}")
    methods = [m for m in sums[0]["final"] if all(m in s["final"] for s in sums)]
    print(f"{base['task']}: {base['steps']} steps, pooled seeds {sorted(seeds)} from {len(folders)} folders; "
          f"methods {' '.join(methods)}")
    finals = {m: np.concatenate([np.asarray(s["final"][m]["per_seed"]) for s in sums]) for m in methods}
    _, lines, claim = report(finals, alpha, base["last"])
    print_verdict(lines, claim, alpha, len(seeds))


if __name__ == "__main__":
    main()
