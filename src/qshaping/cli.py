"""Command line: ``qshaping tasks | train | demo | heuristics ...``.

Errors users can fix (unknown task, bad config, a folder that is not a run) print one ``error:`` line and
exit with status 2; they never touch an existing run's data.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Optional, Sequence

from qshaping.config import ConfigError, EvalConfig, RunConfig, SelectionConfig, ShapingConfig, TD3Config
from qshaping.run import RunError
from qshaping.tasks import TaskError, get_task, task_ids

USER_ERRORS: tuple[type[BaseException], ...] = (ConfigError, TaskError, RunError, FileNotFoundError)


def _set_threads(n: int) -> None:
    import torch

    torch.set_num_threads(max(1, n))


# -- tasks -----------------------------------------------------------------------------------------------
def cmd_tasks(args: argparse.Namespace) -> int:
    """List every task, or describe one / print its configuration file."""
    if args.describe:
        task = get_task(args.describe)
        print(task.description())
        print(f"\nq_scale (magnitude of discounted returns, gamma 0.99): {task.q_scale:g}")
        print(f"episode length limit: {task.max_episode_steps}; success key: {task.success_key}")
        return 0
    if args.config:
        print(get_task(args.config).config_source())
        return 0
    print(f"{'task':28s} {'suite':10s} {'obs':>4s} {'act':>4s} {'budget':>8s} {'success':>8s}")
    for tid in task_ids():
        t = get_task(tid)
        print(f"{t.id:28s} {t.suite:10s} {t.obs_dim:4d} {t.act_dim:4d} {t.default_steps:8d} "
              f"{'yes' if t.success_key else '-':>8s}")
    print("\nAny other Gymnasium id with Box spaces: --task gym:ID")
    return 0


# -- train -----------------------------------------------------------------------------------------------
def add_run_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``train`` and anything that builds a RunConfig."""
    p.add_argument("--task", default="Pendulum-v1")
    p.add_argument("--method", default="td3", choices=RunConfig.METHODS)
    p.add_argument("--steps", type=int, default=None, help="per-agent env steps (default: the task's budget)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--population", type=int, default=None, help="members (default: 20 for qshaping, else 1)")
    p.add_argument("--hidden", type=int, nargs="+", default=None, help="hidden layer sizes (default 256 256)")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--learning-starts", type=int, default=None)
    p.add_argument("--critic-layer-norm", action="store_true", default=None,
                   help="LayerNorm after the critics' hidden layers (every method alike)")
    p.add_argument("--n-step", type=int, default=None,
                   help="n-step TD targets (every method alike; default 1, MetaWorld 20)")
    p.add_argument("--policy-delay", type=int, default=None,
                   help="TD3's actor update every K critic updates (TD3 and Q-shaping alike; default 2, MetaWorld 8)")
    p.add_argument("--actor-warmup", type=int, default=None, metavar="N",
                   help="critic warm-up: the first N updates move the critics only (every method alike; default 0)")
    p.add_argument("--eval-every", type=int, default=None)
    p.add_argument("--eval-episodes", type=int, default=None)
    p.add_argument("--checkpoint-every", type=int, default=0)
    g = p.add_argument_group("Q-shaping and selection")
    g.add_argument("--heuristic", default="library", metavar="SPEC",
                   help="heuristic provider: library | file:PATH | openai[:MODEL] | local | corrupt:KIND:SPEC")
    g.add_argument("--shape-at", type=int, nargs="+", default=None, help="steps at which to shape (default 5000)")
    g.add_argument("--q-steps", type=int, default=None)
    g.add_argument("--policy-steps", type=int, default=None)
    g.add_argument("--q-mode", choices=ShapingConfig.Q_MODES, default=None)
    g.add_argument("--q-target", choices=ShapingConfig.Q_TARGETS, default=None)
    g.add_argument("--anneal-steps", type=int, default=None)
    g.add_argument("--anneal-q", action="store_true", default=None,
                   help="annealing keeps Eq. 1 in the critic loss too (default: Eq. 2 only)")
    g.add_argument("--anneal-q-balance", type=float, default=None, metavar="ALPHA",
                   help="scale the annealed Eq. 2 by mean|Q| / ALPHA (TD3+BC's balance, 2.5 there; default off)")
    g.add_argument("--anneal-gate", type=float, default=None, metavar="F",
                   help="performance-gated annealing: the anchor decays only while the recent training return is "
                        ">= F of the hold's (default off)")
    g.add_argument("--anneal-gate-restore", type=float, default=None, metavar="R",
                   help="steps the gate's clock runs back per env step while the return is below (default 1)")
    g.add_argument("--trust-episodes", type=int, default=None, metavar="N",
                   help="trust check: after N training episodes under the shaped actor, members whose return does "
                        "not beat their episodes before shaping by --trust-margin std are no longer shaped "
                        "(default 3; 0: off)")
    g.add_argument("--trust-margin", type=float, default=None, metavar="Z",
                   help="the trust check's margin, in standard deviations of the returns before shaping (default 1)")
    g.add_argument("--actor-hold", type=int, default=None,
                   help="updates after each shaping phase that train the critics only (actor held)")
    g.add_argument("--hold-noise", type=float, default=None,
                   help="exploration noise while the actor is held (default: the TD3 exploration noise)")
    g.add_argument("--window-n-step", type=int, default=None, metavar="N",
                   help="n-step TD targets in the post-shaping window (hold + anneal; default: --n-step)")
    g.add_argument("--window-policy-delay", type=int, default=None, metavar="K",
                   help="TD3 policy delay in the post-shaping window after the hold (default: td3's)")
    g.add_argument("--q-filter", action="store_true", default=None,
                   help="the annealed actor term pulls toward good actions only where the critic prefers them "
                        "(needs --anneal-q-balance ALPHA)")
    g.add_argument("--release-fresh-adam", action="store_true", default=None,
                   help="restart the actor's Adam moments when the hold ends")
    g.add_argument("--lambda1", type=float, default=None)
    g.add_argument("--lambda2", type=float, default=None)
    eq1 = g.add_mutually_exclusive_group()
    eq1.add_argument("--no-q-shaping", action="store_true", help="ablation: skip Eq. 1")
    eq1.add_argument("--q-shaping", action="store_true", help="run Eq. 1 where the task's default skips it (MetaWorld)")
    g.add_argument("--no-policy-shaping", action="store_true", help="ablation: skip Eq. 2")
    g.add_argument("--no-selection", action="store_true", help="ablation: keep every member")
    g.add_argument("--keep", type=int, default=None, help="members kept by selection (default population/2)")
    g.add_argument("--select-at", type=int, default=None, help="step of selection (default 15000)")


# Where `qshaping train` departs from ShapingConfig's defaults on every task (ShapingConfig keeps the
# paper's behaviour, so a stored config.json keeps its meaning): the trust check, measured in docs/shaping.md.
TRAIN_SHAPING_DEFAULTS = {"trust_episodes": 3}


def config_from_args(args: argparse.Namespace) -> RunConfig:
    """Build a validated RunConfig from ``train`` options."""
    task = get_task(args.task)  # unknown tasks fail here, before anything is created
    td3_over = {k: v for k, v in {"hidden": tuple(args.hidden) if args.hidden else None,
                                  "batch_size": args.batch_size, "learning_starts": args.learning_starts,
                                  "critic_layer_norm": args.critic_layer_norm, "n_step": args.n_step,
                                  "policy_delay": args.policy_delay, "actor_warmup": args.actor_warmup}.items()
                if v is not None}
    backbone = dict(task.td3_defaults)  # the task's backbone (e.g. MetaWorld's), under the user's options
    if args.method == "ddpg":
        backbone.pop("policy_delay", None)  # DDPG updates its actor at every step by definition
    td3 = (TD3Config.ddpg if args.method == "ddpg" else TD3Config)(**{**backbone, **td3_over})
    ev = EvalConfig(**{k: v for k, v in {"every": args.eval_every, "episodes": args.eval_episodes}.items()
                       if v is not None})
    qshaping = args.method == "qshaping"
    population = args.population or (20 if qshaping else 1)
    shaping = None
    if qshaping:
        over = {"heuristic": args.heuristic, "at": tuple(args.shape_at) if args.shape_at else None,
                "q_steps": args.q_steps, "policy_steps": args.policy_steps, "q_mode": args.q_mode,
                "q_target": args.q_target, "anneal_steps": args.anneal_steps,
                "actor_hold": args.actor_hold, "anneal_q": args.anneal_q,
                "anneal_q_balance": args.anneal_q_balance, "anneal_gate": args.anneal_gate,
                "anneal_gate_restore": args.anneal_gate_restore,
                "trust_episodes": args.trust_episodes, "trust_margin": args.trust_margin,
                "hold_noise": args.hold_noise, "window_n_step": args.window_n_step,
                "window_policy_delay": args.window_policy_delay, "release_fresh_adam": args.release_fresh_adam,
                "q_filter": args.q_filter, "lambda1": args.lambda1,
                "lambda2": args.lambda2}
        over["q_shaping"] = False if args.no_q_shaping else (True if args.q_shaping else None)
        over["policy_shaping"] = False if args.no_policy_shaping else None
        # train's defaults, then the task's own (e.g. MetaWorld's recipe), under the user's options
        shaping = ShapingConfig(**{**TRAIN_SHAPING_DEFAULTS, **task.shaping_defaults,
                                   **{k: v for k, v in over.items() if v is not None}})
    selection = None
    wants_selection = (qshaping and population > 1 and not args.no_selection) or args.keep is not None
    if wants_selection and not args.no_selection:
        sel = {"keep": args.keep or max(1, population // 2), "at": args.select_at}
        selection = SelectionConfig(**{k: v for k, v in sel.items() if v is not None})
    return RunConfig(task=task.id, method=args.method, steps=args.steps if args.steps is not None else task.default_steps, seed=args.seed,
                     population=population, td3=td3, eval=ev, checkpoint_every=args.checkpoint_every,
                     shaping=shaping, selection=selection)


def cmd_train(args: argparse.Namespace) -> int:
    """Train (or resume) one run and print where its results are."""
    from qshaping.methods import events_for, prepare
    from qshaping.run import Trainer, default_run_dir

    _set_threads(args.threads)
    if args.resume:
        trainer = Trainer.resume(Path(args.resume), events_for, steps=args.steps)
        print(f"resuming {args.resume} at step {trainer.t}/{trainer.cfg.steps}", file=sys.stderr)
    else:
        cfg = config_from_args(args)
        out = Path(args.out) if args.out else default_run_dir(cfg)
        trainer = Trainer.create(cfg, out, events_for(cfg), argv=sys.argv)
    prepare(trainer)
    trainer.train(progress=not args.no_progress)
    print_run_summary(trainer.run_dir)
    return 0


def print_run_summary(run_dir: Path) -> None:
    """Final evaluation of each member and where the files are."""
    from qshaping.run import read_metrics

    rows = read_metrics(run_dir)
    if rows:
        last = max(int(r["step"]) for r in rows)
        final = [r for r in rows if int(r["step"]) == last]
        rets = ", ".join(f"member {r['member']}: {float(r['return_mean']):.1f}" for r in final)
        print(f"final evaluation at step {last}: {rets}")
    print(f"run folder: {run_dir}  (metrics.csv, config.json, provenance.json, tb/, checkpoints/)")


# -- demo ------------------------------------------------------------------------------------------------
DEMO_TASK = "MountainCarContinuous-v0"


def cmd_demo(args: argparse.Namespace) -> int:
    """Q-shaping (library heuristic) vs TD3 on the embedded default: same seed, same backbone, a PNG."""
    from qshaping.experiments.metrics import comparison_threshold, mean_curve, run_curves, steps_to_threshold
    from qshaping.experiments.plots import plot_learning_curves
    from qshaping.methods import open_run, prepare

    _set_threads(args.threads)
    root = Path(args.out) if args.out else Path("runs/demo")
    common = dict(task=args.task, steps=args.steps, seed=0, td3=TD3Config(hidden=tuple(args.hidden)),
                  eval=EvalConfig(every=args.eval_every, episodes=5))
    shaping = ShapingConfig(heuristic="library", **TRAIN_SHAPING_DEFAULTS)
    cfgs = {"td3": RunConfig(method="td3", **common),
            "qshaping": RunConfig(method="qshaping", shaping=shaping, **common)}
    runs = {}
    for name, cfg in cfgs.items():
        run_dir = root / name
        trainer = open_run(cfg, run_dir, argv=sys.argv)
        prepare(trainer)
        trainer.train(progress=True)
        runs[name] = run_dir
    curves = {k: run_curves(v) for k, v in runs.items()}
    means = {k: mean_curve(c) for k, c in curves.items()}
    peak, _, thr = comparison_threshold(means)
    png = plot_learning_curves(runs, root / "learning_curves.png", title=f"{args.task}: Q-shaping vs TD3 (seed 0)",
                               threshold=thr)
    print(f"\n{args.task}, {args.steps} steps, seed 0; 80% of peak ({peak:.1f}) = {thr:.1f}")
    for k, (x, y) in means.items():
        hit = steps_to_threshold(curves[k], thr)
        fmt = lambda v: "never" if v is None else str(int(v))  # noqa: E731
        print(f"  {k:9s} returns " + " ".join(f"{int(a)}:{b:.1f}" for a, b in zip(x, y))
              + f" | steps to threshold: first {fmt(hit['first_steps'])}, sustained {fmt(hit['sustained_steps'])}"
              f" (env steps per reported agent: {fmt(hit['first_cost'])}, {fmt(hit['sustained_cost'])})")
    print(f"learning curves: {png}\nrun folders: {', '.join(str(v) for v in runs.values())}")
    return 0


# -- heuristics verify / refine ----------------------------------------------------------------------------
def _verify_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True)
    p.add_argument("--heuristic", default="library", metavar="SPEC", help="provider spec (see train --help)")
    p.add_argument("--explore-steps", type=int, default=2_000)
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)


def cmd_verify(args: argparse.Namespace) -> int:
    """Rapid verification: shaped vs unshaped agent after a short exploration; exit 1 if it does not help."""
    from qshaping.methods import obtain_program
    from qshaping.verify import verify

    _set_threads(args.threads)
    sc = ShapingConfig(heuristic=args.heuristic)
    out = Path(args.out) if args.out else Path("runs/verify") / f"{args.task}-{args.seed}"
    code = obtain_program(get_task(args.task), sc, args.seed, out / "records")
    v = verify(args.task, code, explore_steps=args.explore_steps, episodes=args.episodes, seed=args.seed, shaping=sc)
    out.mkdir(parents=True, exist_ok=True)
    (out / "verdict.json").write_text(json.dumps(v.to_dict(), indent=2) + "\n")
    print(v.format())
    return 0 if v.helps else 1


def cmd_refine(args: argparse.Namespace) -> int:
    """Provider writes, verify scores, feedback goes back; the best program is saved."""
    from qshaping.heuristics.commands import provider_from_args
    from qshaping.verify import refine

    _set_threads(args.threads)
    out = Path(args.out) if args.out else Path("runs/refine") / f"{args.task}-{args.seed}"
    with provider_from_args(args.heuristic, args) as provider:
        best, history = refine(provider, args.task, args.rounds, seed=args.seed, record_dir=out,
                               explore_steps=args.explore_steps, episodes=args.episodes)
    for r in history:
        print(f"round {r.round}: " + ("failed the contract" if r.verdict is None else
                                      f"improvement {r.verdict['improvement']:.1f}"))
    if best is None:
        print(f"no program passed the contract; records in {out}")
        return 1
    (out / "best.py").write_text(best)
    print(f"best program: {out / 'best.py'}")
    return 0


def add_verify_commands(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """``heuristics verify`` and ``heuristics refine`` (they train agents, so they live here, not in heuristics/)."""
    from qshaping.heuristics.commands import add_llm_options

    p = sub.add_parser("verify", help="rapid verification: shaped vs unshaped agent, about a minute")
    _verify_options(p)
    p.add_argument("--out", default=None, help="records and verdict.json (default runs/verify/<task>-<seed>)")
    add_llm_options(p)
    p.set_defaults(fn=_guarded(cmd_verify))
    p = sub.add_parser("refine", help="write -> verify -> feedback, R rounds; keeps the best program")
    _verify_options(p)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--out", default=None, help="records per round and best.py (default runs/refine/<task>-<seed>)")
    add_llm_options(p)
    p.set_defaults(fn=_guarded(cmd_refine))


def _guarded(fn):
    """Provider errors are user errors: one ``error:`` line, exit 2."""
    from qshaping.heuristics.providers import ProviderError

    def run(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except ProviderError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    return run


# -- entry -----------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The full argparse tree."""
    parser = argparse.ArgumentParser(prog="qshaping", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("tasks", help="list the supported tasks")
    p.add_argument("--describe", metavar="TASK", help="print a task's plain-language description")
    p.add_argument("--config", metavar="TASK", help="print a task's configuration file")
    p.set_defaults(fn=cmd_tasks)

    p = sub.add_parser("train", help="train one run (or --resume one)")
    add_run_options(p)
    p.add_argument("--out", default=None, help="run folder (default runs/<task>-<method>-...)")
    p.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue a killed run from its checkpoint; with --steps N, extend it to a budget of N")
    p.add_argument("--threads", type=int, default=int(os.environ.get("QSHAPING_THREADS", "1")))
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(fn=cmd_train)

    p = sub.add_parser("demo", help="Q-shaping vs TD3 on the embedded default: curves, a PNG, the comparison")
    p.add_argument("--task", default=DEMO_TASK)
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--eval-every", type=int, default=2_500)
    p.add_argument("--out", default=None, help="folder for both runs and the PNG (default runs/demo)")
    p.add_argument("--threads", type=int, default=1)
    p.set_defaults(fn=cmd_demo)

    from qshaping.heuristics.commands import register as register_heuristics

    register_heuristics(sub, extra=[add_verify_commands])
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``qshaping`` command."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except USER_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; resume with `qshaping train --resume RUN_DIR`", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
