"""Was Eq. 2 in the actor loss when a Q-shaping run fell? Retrains a finished run and records it per update.

After a shaping phase the actor is held (critics only) for ``actor_hold`` updates; then Eq. 2 stays in the actor
loss with a weight ``1 - clock / anneal_steps``. With MetaWorld's gated anneal (``shaping.anneal_gate`` > 0) the
clock runs back while the member's recent training returns are below the gate, so the weight can rise again
long after the last phase. A run folder records neither the weight nor the clock per evaluation, so this script
trains the run's own configuration again in a fresh folder (``--out``), wraps ``QShaping.update_control`` to
record, at every TD update: whether the actor was held, the Eq. 2 weight each member's actor loss carried, and
the gate's clock. It then prints, per ``--bin`` steps, the share of updates with Eq. 2 on and the mean weight,
and, per evaluation, its return beside the original run's: equal returns mean the retrained run is the same
trajectory (same code and CPU kind), so its timeline is the original's.

Trains: about as long as the original run took to reach ``--until`` on one core.

With ``--set SECTION.FIELD=VALUE`` (as ``qshaping train --set``; e.g. ``experimental.gate_clock_cap=true``)
the run is retrained with that change: the same seed, so its evaluations equal the original's until the change
first acts, a paired comparison; the script says up to which evaluation they are equal.

Usage:
  python benchmarks/diagnostics/eq2_timeline.py RUN_DIR --until 25000 [--bin 1000] [--out DIR] [--set K=V ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import torch

from qshaping.algorithm import QShaping
from qshaping.config import load_config
from qshaping.methods import create_run
from qshaping.options import parse_set
from qshaping.run import Trainer, UpdateControl, read_metrics


def record(tr: Trainer) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Wrap the run's QShaping hook: every update appends (step, held (P,), Eq. 2 weight (P,), clock (P,)).

    The weight is ``AnnealedShaping.member_weights`` on the state ``QShaping.update_control`` reads, 0 where
    Eq. 2 is off or the actor is held (a held actor takes no step)."""
    hook = next(h for h in tr.hooks if isinstance(h, QShaping))
    rows: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
    original = hook.update_control

    def update_control(t: Trainer) -> UpdateControl:
        P = len(t.member_ids)
        clock, trusted = hook.anneal_clock(t), hook.trusted(t)
        held = hook.actor_held(t) & trusted
        annealed = hook._annealed_eq2(t) if hook.cfg.policy_shaping else None
        w = np.zeros(P) if annealed is None else annealed.member_weights(t.t, clock, trusted).astype(np.float64)
        rows.append((t.t, held, np.where(held, 0.0, w),
                     np.full(P, np.nan) if clock is None else clock.astype(np.float64)))
        return original(t)

    hook.update_control = update_control  # type: ignore[method-assign]
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a finished qshaping run folder (its config.json is retrained)")
    p.add_argument("--until", type=int, required=True, help="train to this step")
    p.add_argument("--bin", type=int, default=1000, help="steps per row of the timeline")
    p.add_argument("--out", type=Path, default=None, help="folder for the retrained run (default: a temp dir)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="retrain with this config change (repeatable)")
    args = p.parse_args()
    torch.set_num_threads(1)
    cfg = load_config(args.run / "config.json")
    if cfg.method != "qshaping":
        raise SystemExit(f"{args.run}: method {cfg.method!r}, not qshaping")
    for item in args.set:
        section, name, value = parse_set(item)
        cfg = dataclasses.replace(cfg, **{section: dataclasses.replace(getattr(cfg, section), **{name: value})})
    out = args.out or Path(tempfile.mkdtemp(prefix="eq2-timeline-")) / "run"
    tr = create_run(cfg, out)
    rows = record(tr)
    tr.prepare()
    tr.train(until=args.until)

    sc = cfg.shaping
    print(f"{args.run} retrained to {args.until} in {out}; shaping at {list(sc.at)}, hold {sc.actor_hold}, "
          f"anneal {sc.anneal_steps} steps, gate {sc.anneal_gate}")
    print("bin (steps)      members: share of updates held / share with Eq. 2 on / mean Eq. 2 weight / clock at end")
    steps = np.array([r[0] for r in rows])
    for lo in range(0, args.until, args.bin):
        idx = np.nonzero((steps > lo) & (steps <= lo + args.bin))[0]
        if len(idx) == 0:
            continue
        held = np.stack([rows[i][1] for i in idx]).astype(float)
        w = np.stack([rows[i][2] for i in idx])
        clock = rows[idx[-1]][3]
        cells = [f"{held[:, m].mean():.2f}/{(w[:, m] > 0).mean():.2f}/{w[:, m].mean():.3f}/"
                 f"{'-' if np.isnan(clock[m]) else f'{clock[m]:.0f}'}" for m in range(w.shape[1])]
        print(f"{lo + 1:>6}-{lo + args.bin:<6}  " + "  ".join(cells))

    # Rows in file order (a shaping step has two: its evaluation before the phase and the one right after).
    got = read_metrics(out)
    want = [r for r in read_metrics(args.run) if int(r["step"]) <= int(got[-1]["step"])] if got else []
    equal = 0  # leading rows equal to the original's
    while equal < min(len(got), len(want)) and all(got[equal][k] == want[equal][k]
                                                   for k in ("step", "member", "return_mean")):
        equal += 1
    print("evaluation  member  retrained  original")
    for i, r in enumerate(got):
        orig = float(want[i]["return_mean"]) if i < len(want) else None
        print(f"{int(r['step']):>10}  {r['member']:>6}  {float(r['return_mean']):9.1f}  "
              f"{'-' if orig is None else f'{orig:8.1f}'}")
    if got and equal == len(got) == len(want):
        print("the retrained run is the original trajectory (every evaluation equal)")
    elif args.set:
        print(f"equal to the original up to step {got[equal - 1]['step'] if equal else 'none'}; "
              f"different from step {got[equal]['step'] if equal < len(got) else '-'} ({', '.join(args.set)} "
              f"acted before it)")
    else:
        print("the retrained run differs from the original (another code version or CPU kind): its timeline is its own")


if __name__ == "__main__":
    main()
