"""Command line: ``qshaping tasks | train | demo | heuristics ... | grid run | grid status | report``.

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

from qshaping.config import ConfigError
from qshaping.experiments.grid import GridError
from qshaping.options import add_run_options, config_from_args, options_table
from qshaping.recipes import default_config
from qshaping.run import RunError
from qshaping.tasks import TaskError, get_task, task_ids

USER_ERRORS: tuple[type[BaseException], ...] = (ConfigError, TaskError, RunError, FileNotFoundError, GridError)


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
def cmd_train(args: argparse.Namespace) -> int:
    """Train (or resume) one run and print where its results are."""
    from qshaping.heuristics.commands import apply_unsafe_flag
    from qshaping.methods import create_run, resume_run
    from qshaping.run import default_run_dir

    _set_threads(args.threads)
    apply_unsafe_flag(args)
    if args.resume:
        trainer = resume_run(Path(args.resume), steps=args.steps, device=args.device)
        print(f"resuming {args.resume} at step {trainer.t}/{trainer.cfg.steps}", file=sys.stderr)
    else:
        cfg = config_from_args(args)
        out = Path(args.out) if args.out else default_run_dir(cfg)
        trainer = create_run(cfg, out, argv=sys.argv)
    trainer.prepare()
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
    from qshaping.methods import open_run

    _set_threads(args.threads)
    root = Path(args.out) if args.out else Path("runs/demo")
    # one member each (seed 0), no selection: the task's recipe otherwise
    common = dict(steps=args.steps, seed=0, population=1, td3={"hidden": tuple(args.hidden)},
                  eval={"every": args.eval_every, "episodes": 5})
    cfgs = {m: default_config(args.task, m, shaping={"heuristic": "library"} if m == "qshaping" else {}, **common)
            for m in ("td3", "qshaping")}
    runs = {}
    for name, cfg in cfgs.items():
        run_dir = root / name
        trainer = open_run(cfg, run_dir, argv=sys.argv)
        trainer.prepare()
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
    from qshaping.program import obtain_program
    from qshaping.verify import verify

    _set_threads(args.threads)
    sc = default_config(args.task, "qshaping", shaping={"heuristic": args.heuristic}).shaping  # the task's recipe
    out = Path(args.out) if args.out else Path("runs/verify") / f"{args.task}-{args.seed}"
    code = obtain_program(get_task(args.task), sc.heuristic, args.seed, out / "records", sc.samples, sc.retries)
    v = verify(args.task, code, explore_steps=args.explore_steps, episodes=args.episodes, seed=args.seed)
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


# -- grid / report ----------------------------------------------------------------------------------------
def cmd_grid_run(args: argparse.Namespace) -> int:
    """Run a preset's cells (skipping finished ones, resuming killed ones); prints the cost first."""
    from qshaping.experiments.grid import grid_dir_default, load_preset, run_grid

    preset = load_preset(args.preset)
    out = Path(args.out) if args.out else grid_dir_default(preset)
    if args.dry_run:
        from qshaping.experiments.grid import (STORE_FILE, default_workers, estimate_cost, expand, left_to_run,
                                               reusable_cells)
        from qshaping.experiments.store import ResultsStore

        cells, workers = expand(preset), args.workers or default_workers()
        copies = {c.key for c, _ in reusable_cells(cells, out / "runs", args.reuse)}
        if copies:
            print(f"{len(copies)} cell(s) would be copied from {', '.join(args.reuse)} (finished there)")
        if not (out / "runs").is_dir():
            print(estimate_cost(cells, workers, done=copies).format())
            return 0
        store = ResultsStore(out / STORE_FILE)  # an existing grid: what is left of it (rebuilt if missing)
        store.sync(cells, out / "runs")
        print(left_to_run(store, cells, workers, also_done=copies).format())
        store.close()
        return 0
    counts = run_grid(preset, out, backend=args.backend, workers=args.workers, address=args.address,
                      retry_failed=args.retry_failed, reuse=[Path(r) for r in args.reuse])
    print(f"store: {out / 'results.sqlite'}; report: qshaping report {out}")
    return 1 if counts.get("failed") else 0


def cmd_grid_status(args: argparse.Namespace) -> int:
    """Cells done, running (with progress), failed (with the error) and left; ``--watch`` refreshes."""
    import time

    from qshaping.experiments.grid import cell_progress, driver_alive
    from qshaping.experiments.store import open_store

    out = Path(args.out)
    while True:
        store = open_store(out)
        alive = driver_alive(out)
        rows = [r for r in store.rows() if r["same_as"] is None]
        store.close()
        by: dict[str, list] = {}
        for r in rows:
            by.setdefault("left" if r["status"] == "pending" else r["status"], []).append(r)
        print(f"{out}: {len(rows)} cells; " + ", ".join(f"{k} {len(v)}" for k, v in sorted(by.items()))
              + ("" if alive else " (no grid running)"))
        for r in by.get("running", []):
            p = cell_progress(Path(r["run_dir"]))
            frac = f"{p[0]:,}/{p[1]:,} ({100 * p[0] / max(1, p[1]):.0f}%)" if p else "starting"
            print(f"  running {r['key']}: {frac}")
        for r in by.get("failed", []):
            print(f"  failed  {r['key']} ({r['failures']} attempt(s)): {(r['error'] or '').splitlines()[0]}")
        if args.verbose:
            for r in by.get("left", []) + by.get("done", []):
                print(f"  {r['status']:8s} {r['key']}")
        if not args.watch or not alive:
            return 0
        time.sleep(args.watch)


def cmd_report(args: argparse.Namespace) -> int:
    """Write a grid's report (Markdown, PNG, HTML); with --update-readme / --update-docs, the marked blocks too."""
    from qshaping.experiments.report import build_report, readme_block, update_marked_block

    out = Path(args.results_dir)
    paths = build_report(out, llm_samples=args.llm_samples, llm_table=not args.no_llm_table,
                         llm_providers=args.llm_provider)
    for k, v in paths.items():
        print(f"{k}: {v}")
    root = Path(args.repo)
    targets = [(False, f) for f in (root / "README.md", root / "docs" / "results.md") if args.update_readme]
    targets += [(True, root / "docs" / "results.md")] if args.update_docs else []
    for own, f in targets:
        block = readme_block(out, own)
        updated = update_marked_block(f, block)
        print(f"{f}: {'updated' if updated else 'no ' + block.splitlines()[0] + ' block, left as it is'}")
    return 0


def add_grid_commands(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """``grid run``, ``grid status`` and ``report``."""
    from qshaping.experiments.grid import preset_names

    g = sub.add_parser("grid", help="run an experiment grid (tasks x methods x seeds) from a TOML preset")
    gs = g.add_subparsers(dest="grid_command", required=True)
    p = gs.add_parser("run", help="run (or continue) a grid: finished cells are skipped, killed ones resume")
    p.add_argument("preset", metavar="PRESET_OR_FILE", help=f"a TOML file or one of: {', '.join(preset_names())}")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: a process pool on this machine; ray: Ray tasks on a cluster (--address)")
    p.add_argument("--workers", type=int, default=None, help="processes side by side (default: the cores)")
    p.add_argument("--address", default=None, help="ray: the cluster's address (auto: the one `ray start` made)")
    p.add_argument("--out", default=None, help="the grid's folder (default runs/grid-<preset>); on a cluster, a "
                                               "path every node sees")
    p.add_argument("--retry-failed", action="store_true", help="try cells again whose attempts are used up")
    p.add_argument("--reuse", action="append", default=[], metavar="GRID_DIR",
                   help="copy, instead of training, every cell that this other grid has finished with the same "
                        "configuration (repeatable)")
    p.add_argument("--dry-run", action="store_true", help="print the cells' cost and stop")
    p.set_defaults(fn=cmd_grid_run)
    p = gs.add_parser("status", help="cells done, running, failed (with the error) and left")
    p.add_argument("out", metavar="GRID_DIR")
    p.add_argument("--watch", type=float, default=0, metavar="S", help="refresh every S seconds while it runs")
    p.add_argument("--verbose", action="store_true", help="list the done and left cells too")
    p.set_defaults(fn=cmd_grid_status)
    p = sub.add_parser("report", help="a grid's report: Markdown + PNG + one HTML page")
    p.add_argument("results_dir", metavar="RESULTS_DIR", help="a grid's folder (grid run --out)")
    p.add_argument("--update-readme", action="store_true",
                   help="rewrite the marked block of README.md and docs/results.md (under --repo)")
    p.add_argument("--update-docs", action="store_true",
                   help="rewrite the block named after the grid's preset in docs/results.md (its steps table, "
                        "final returns and claims; README's results table is left as it is)")
    p.add_argument("--repo", default=".", help="the checkout whose README.md and docs/results.md to update")
    p.add_argument("--llm-samples", type=int, default=3, help="Table 1: samples per provider and task")
    p.add_argument("--llm-provider", action="append", default=None, metavar="SPEC",
                   help="Table 1: a provider to evaluate (repeatable; default: the library, its corrupt variants, "
                        "and local when its extras are installed)")
    p.add_argument("--no-llm-table", action="store_true", help="leave Table 1 out (it runs the sandbox)")
    p.set_defaults(fn=cmd_report)


# -- entry -----------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The full argparse tree."""
    parser = argparse.ArgumentParser(prog="qshaping", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("tasks", help="list the supported tasks")
    p.add_argument("--describe", metavar="TASK", help="print a task's plain-language description")
    p.add_argument("--config", metavar="TASK", help="print a task's configuration file")
    p.set_defaults(fn=cmd_tasks)

    p = sub.add_parser("options", help="every option: flag, default, and the MetaWorld recipe's value")
    p.add_argument("--markdown", action="store_true", help="as the table of docs/options.md")
    p.set_defaults(fn=lambda a: print(options_table(a.markdown), end="") or 0)

    p = sub.add_parser("train", help="train one run (or --resume one)")
    add_run_options(p)
    p.add_argument("--out", default=None, help="run folder (default runs/<task>-<method>-...)")
    p.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue a killed run from its checkpoint; with --steps N, extend it to a budget of N; "
                        "with --device D, go on on device D")
    p.add_argument("--threads", type=int, default=int(os.environ.get("QSHAPING_THREADS", "1")))
    p.add_argument("--no-progress", action="store_true")
    from qshaping.heuristics.commands import add_unsafe_option

    add_unsafe_option(p)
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
    add_grid_commands(sub)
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
