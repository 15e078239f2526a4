"""Q-shaping (library heuristic) against TD3 with the same seeds: steps to 80% of the peak, both accountings.

For each task: TD3 with K members (= K single runs with seeds s..s+K-1) against Q-shaping with P members
(same first seeds) that keeps K at the selection step (or P = K without selection). Prints, per method, the
mean learning curve and the four numbers: first hit / sustained, in per-agent steps and in env steps per
reported agent (every member's steps counted, the dropped ones too). The peak is the best mean-curve
evaluation of any method in the comparison (the paper uses the best baseline; on tasks where TD3 never
leaves a do-nothing optimum, e.g. MountainCarContinuous, that would make the threshold trivial).
The evaluation at a shaping step is taken before shaping; the rows ``qshaping@after`` use the evaluation
right after shaping at that step instead (shaping uses no env steps).
The method ``td3-warmup`` is TD3 whose first --warmup-updates updates move the critics only
(TD3Config.actor_warmup): a control for the critic-only start that Q-shaping's hold and a dropped program's
reset give TD3 (docs/benchmarks.md "The critic-only start").

Usage (each run in its own run folder under --out, resumable):
  python benchmarks/sample_efficiency.py --task Pendulum-v1 --steps 20000 --seeds 2 [--population 4]
      [--variant mixed|sequential] [--anneal-steps N] [--actor-hold N] [--q-target literal|advantage]
      [--no-q-shaping] [--anneal-q] [--shape-at S ...] [--critic-layer-norm] [--n-step N] [--policy-delay K]
      [--methods td3 qshaping td3-warmup] [--warmup-updates N]
      (release options: --anneal-q-balance, --anneal-gate, --hold-noise, --window-n-step,
       --window-policy-delay, --q-filter, --release-fresh-adam; see --help)
An existing run folder is reused only if its config.json is the requested configuration; with --extend, a
folder whose configuration differs only by a smaller budget is continued to --steps in place (copy it first
to keep the shorter run; the extended run equals one created with the larger budget, see Trainer.resume).
Every shaping value is a flag here (a task's own defaults, e.g. MetaWorld's recipe in `qshaping train`, are
not applied), so the commands in docs/ keep meaning what they meant. The MetaWorld recipe is
  --shape-at 5000 7500 10000 12500 --no-q-shaping --anneal-q-balance 2.5 --anneal-gate 0.8
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from qshaping.config import EvalConfig, RunConfig, SelectionConfig, ShapingConfig, TD3Config, load_config
from qshaping.experiments.metrics import comparison_threshold, mean_curve, run_curves, steps_to_threshold
from qshaping.heuristics.library import library_path
from qshaping.methods import events_for, open_run, store_program
from qshaping.run import Trainer, run_complete
from shaping_flags import (add_anchor_and_trust_flags, add_backbone_flags, anchor_and_trust_fields,
                           backbone_fields)


def run_method(method: str, args: argparse.Namespace, out: Path) -> Path:
    """Train (or resume, or reuse) one method's run; returns its folder."""
    qs = method == "qshaping"
    P = args.population if qs else args.seeds
    shaping = None
    if qs:
        shaping = ShapingConfig(at=tuple(args.shape_at), q_mode=args.variant, q_target=args.q_target,
                                anneal_steps=args.anneal_steps, q_steps=args.q_steps, policy_steps=args.policy_steps,
                                sync_targets=not args.no_sync, actor_hold=args.actor_hold,
                                q_shaping=not args.no_q_shaping, anneal_q=args.anneal_q,
                                hold_noise=args.hold_noise, anneal_gate_restore=args.anneal_gate_restore,
                                **anchor_and_trust_fields(args),
                                window_n_step=args.window_n_step,
                                window_policy_delay=args.window_policy_delay,
                                release_fresh_adam=args.release_fresh_adam, q_filter=args.q_filter)
    selection = SelectionConfig(at=args.select_at, keep=args.seeds) if qs and P > args.seeds else None
    warmup = {"actor_warmup": args.warmup_updates} if method == "td3-warmup" else {}
    cfg = RunConfig(task=args.task, method="qshaping" if qs else "td3", steps=args.steps, seed=args.seed,
                    population=P, td3=TD3Config(hidden=tuple(args.hidden), learning_starts=args.learning_starts,
                                               critic_layer_norm=args.critic_layer_norm, **backbone_fields(args),
                                               **warmup),
                    eval=EvalConfig(every=args.eval_every, episodes=args.eval_episodes),
                    shaping=shaping, selection=selection)
    run_dir = out / method
    extend = False
    if (run_dir / "config.json").exists() and (old := load_config(run_dir / "config.json")) != cfg:
        extend = args.extend and old.steps < cfg.steps and dataclasses.replace(old, steps=cfg.steps) == cfg
        if not extend:
            raise SystemExit(f"{run_dir} holds a run with another configuration; use another --out"
                             + ("" if args.extend else " (or --extend, if only its budget is smaller)"))
    if run_complete(run_dir) and not extend:
        return run_dir
    tr = Trainer.resume(run_dir, events_for, steps=cfg.steps) if extend else open_run(cfg, run_dir)
    if qs and tr.t == 0:  # the hand-written library program (provenance: qshaping developers), no provider
        store_program(run_dir, library_path(args.task).read_text())
    t0 = time.time()
    tr.train(progress=False)
    print(f"[{method}] trained in {time.time() - t0:.0f} s -> {run_dir}", flush=True)
    return run_dir


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="Pendulum-v1")
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--seeds", type=int, default=2, help="reported agents per method (K)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--population", type=int, default=None, help="Q-shaping members (default K: no selection)")
    ap.add_argument("--select-at", type=int, default=15_000)
    ap.add_argument("--shape-at", type=int, nargs="+", default=[5_000])
    ap.add_argument("--learning-starts", type=int, default=5_000)
    ap.add_argument("--variant", choices=ShapingConfig.Q_MODES, default="mixed")
    ap.add_argument("--q-target", choices=ShapingConfig.Q_TARGETS, default="literal")
    ap.add_argument("--anneal-steps", type=int, default=ShapingConfig().anneal_steps)
    ap.add_argument("--q-steps", type=int, default=1_000)
    ap.add_argument("--policy-steps", type=int, default=1_000)
    ap.add_argument("--no-sync", action="store_true", help="do not copy shaped nets into the targets")
    ap.add_argument("--actor-hold", type=int, default=ShapingConfig().actor_hold,
                    help="updates after shaping that move the critics only")
    ap.add_argument("--hold-noise", type=float, default=ShapingConfig().hold_noise,
                    help="exploration noise while the actor is held (0: the TD3 default)")
    ap.add_argument("--window-n-step", type=int, default=ShapingConfig().window_n_step,
                    help="n-step TD targets in the post-shaping window (0: --n-step)")
    ap.add_argument("--window-policy-delay", type=int, default=ShapingConfig().window_policy_delay,
                    help="policy delay in the post-shaping window after the hold (0: TD3's)")
    ap.add_argument("--release-fresh-adam", action="store_true", help="restart the actor's Adam when the hold ends")
    ap.add_argument("--q-filter", action="store_true",
                    help="annealed pull toward good actions only where the critic prefers them (with --anneal-q-balance)")
    ap.add_argument("--no-q-shaping", action="store_true", help="ablation: policy shaping only")
    ap.add_argument("--anneal-q", action="store_true", help="annealing keeps Eq. 1 in the critic loss too")
    add_anchor_and_trust_flags(ap)
    ap.add_argument("--anneal-gate-restore", type=float, default=ShapingConfig().anneal_gate_restore,
                    help="steps the gate's clock runs back per env step while the return is below")
    ap.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    ap.add_argument("--critic-layer-norm", action="store_true", help="LayerNorm critics, for TD3 and Q-shaping alike")
    add_backbone_flags(ap)
    ap.add_argument("--eval-every", type=int, default=2_500)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--methods", nargs="+", choices=["td3", "qshaping", "td3-warmup"], default=["td3", "qshaping"])
    ap.add_argument("--warmup-updates", type=int, default=1_500,
                    help="td3-warmup: updates that move the critics only (default 1500: the first phase's trust "
                         "check with 3 MetaWorld episodes)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--extend", action="store_true",
                    help="continue run folders that differ from the request only by a smaller budget")
    args = ap.parse_args()
    args.population = args.population or args.seeds
    torch.set_num_threads(1)
    out = Path(args.out or f"benchmarks/results/se-{args.task}")
    out.mkdir(parents=True, exist_ok=True)
    print(f"{args.task}: {args.steps} steps, K={args.seeds} reported agents, Q-shaping P={args.population}, "
          f"variant={args.variant} q_target={args.q_target} anneal={args.anneal_steps} sync={not args.no_sync} "
          f"actor_hold={args.actor_hold} q_shaping={not args.no_q_shaping} anneal_q={args.anneal_q} "
          f"anneal_q_balance={args.anneal_q_balance} hold_noise={args.hold_noise} anneal_gate={args.anneal_gate} "
          f"anneal_gate_restore={args.anneal_gate_restore} trust_episodes={args.trust_episodes} trust_margin={args.trust_margin} "
          f"window_n_step={args.window_n_step} "
          f"window_policy_delay={args.window_policy_delay} "
          f"release_fresh_adam={args.release_fresh_adam} q_filter={args.q_filter} "
          f"critic_layer_norm={args.critic_layer_norm} n_step={args.n_step} policy_delay={args.policy_delay}"
          + (f" warmup_updates={args.warmup_updates}" if "td3-warmup" in args.methods else ""),
          flush=True)
    dirs = {m: run_method(m, args, out) for m in args.methods}
    curves = {m: run_curves(d) for m, d in dirs.items()}
    means = {m: mean_curve(c) for m, c in curves.items()}
    peak, floor, thr = comparison_threshold(means)
    # The same runs, with the evaluation at each shaping step taken right after shaping instead of before
    # (same env steps; the threshold stays the one above).
    for m in [m for m in args.methods if m == "qshaping"]:
        curves[f"{m}@after"] = run_curves(dirs[m], after_shaping=True)
        means[f"{m}@after"] = mean_curve(curves[f"{m}@after"])
    print(f"peak {peak:.1f}, floor {floor:.1f}, 80% threshold {thr:.1f}")
    for m, (x, y) in means.items():
        print(f"{m:16s} curve: " + " ".join(f"{int(a)}:{b:.0f}" for a, b in zip(x, y)))
    for m in args.methods:  # tasks with a success metric (MetaWorld): the mean success rate at each evaluation
        if all(c.success is not None for c in curves[m]):
            n = min(len(c.success) for c in curves[m])
            rate = np.mean([c.success[-n:] for c in curves[m]], axis=0)
            print(f"{m:16s} success: " + " ".join(f"{int(a)}:{b:.2f}" for a, b in zip(means[m][0][-n:], rate)))
    print(f"{'method':16s} {'first/agent':>12s} {'sustained/agent':>16s} {'first/cost':>11s} {'sustained/cost':>15s}")
    res = {}
    for m, c in curves.items():
        r = steps_to_threshold(c, thr)
        res[m] = r
        f = lambda v: "never" if v is None else f"{int(v)}"  # noqa: E731
        print(f"{m:16s} {f(r['first_steps']):>12s} {f(r['sustained_steps']):>16s} {f(r['first_cost']):>11s} "
              f"{f(r['sustained_cost']):>15s}")
    (out / "summary.json").write_text(json.dumps({"threshold": thr, "peak": peak, "floor": floor, "results": res,
                                                  "args": vars(args)}, indent=2) + "\n")


if __name__ == "__main__":
    main()
