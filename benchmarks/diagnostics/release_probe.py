"""What happens when the actor is released after the hold? Probes from one run's release checkpoint.

Trains (or reuses) a Q-shaping run up to the end of its last hold (re-shaping schedule, no Eq. 1 by
default: as in MetaWorld's recipe; notebook/research-log.md has its measurements), then, each from a fresh copy of that checkpoint:

- ``level``: the critic's Q(s0, mu(s0)) at the eval start states against the policy's discounted return there
  (one deterministic episode per start state);
- ``frozen``: N DPG steps on the actor with the critic frozen (the annealed Eq. 2 term included, as in the
  run), then an evaluation: is the critic's action-gradient, taken alone, harmful?
- ``joint``: the run's own continuation (critic and actor learn together) for ``--after`` steps, with
  variants: the actor's learning rate scaled (``--lr-scales``), or the critic first regressed for
  ``--calibrate`` steps onto the discounted returns of the held episodes (plus its TD loss), which fixes the
  critic's level before DPG resumes.

Usage:
  python benchmarks/diagnostics/release_probe.py --task window-close --seed 0 [--out DIR] [--after 7500]
      [--frozen-steps 100 300 1250] [--lr-scales 1 0.1] [--calibrate 2000]
(its --window-n-step / --window-policy-delay runs in the research log need commit c624aeb)
Episodes must have a fixed length (``--episode-length``, 500 on MetaWorld) for the return calibration.
"""

from __future__ import annotations

import argparse
import copy
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from qshaping.algorithm import QShaping
from qshaping.config import EvalConfig, RunConfig, ShapingConfig, TD3Config
from qshaping.heuristics.library import library_path
from qshaping.methods import hooks_for, open_run
from qshaping.program import store_program
from qshaping.run import Trainer


def release_checkpoint(args: argparse.Namespace) -> Path:
    """A run trained to the step where the last hold ends (checkpoint there), reused if it is there already.

    Its budget is the release step plus ``--after``, so the continuations use the replay capacity the full
    run has (``train(until=...)`` stops at the release)."""
    release = max(args.shape_at) + args.actor_hold
    sc = ShapingConfig(at=tuple(args.shape_at), q_shaping=args.q_shaping, actor_hold=args.actor_hold,
                       trust_episodes=0)  # as when the research log ran it
    cfg = RunConfig(task=args.task, method="qshaping", steps=release + args.after, seed=args.seed, population=1,
                    td3=TD3Config(), eval=EvalConfig(every=5_000, episodes=args.eval_episodes), shaping=sc)
    out = Path(args.out or f"benchmarks/results/release-probe-{args.task}-{args.seed}") / "run"
    tr = open_run(cfg, out)
    if tr.t == 0:  # the hand-written library program (provenance: qshaping developers)
        store_program(out, library_path(args.task).read_text())
    if tr.t < release:
        t0 = time.time()
        tr.train(until=release)
        print(f"[run] trained to the release step {release} in {time.time() - t0:.0f} s -> {out}", flush=True)
    if tr.t != release:
        raise SystemExit(f"{out} is at step {tr.t}, not at the release step {release}: use another --out")
    tr.close_writer()
    return out


def fresh(run: Path, scratch: Path) -> Trainer:
    """The run resumed from a private copy of its folder (probes never touch the run itself)."""
    d = Path(tempfile.mkdtemp(dir=scratch))
    shutil.copytree(run, d / "run")
    return Trainer.resume(d / "run", hooks_for)


def evaluate(tr: Trainer) -> str:
    r = tr.evaluate()
    success = "" if r.success_rate is None else f" success {float(r.success_rate[0]):.1f}"
    return f"return {r.return_mean[0]:7.1f}{success}"


def level(tr: Trainer, n: int, ep_len: int) -> tuple[float, float]:
    """Mean Q(s0, mu(s0)) and mean discounted return of the deterministic policy from the eval start states."""
    env = tr.eval_task.make()
    qs, gs = [], []
    for k in range(n):
        obs, _ = env.reset(seed=tr.cfg.eval.seed + k)
        s0 = torch.from_numpy(obs.astype(np.float32)[None, None])
        with torch.no_grad():
            qs.append(tr.agent.q1_value(s0, tr.agent.policy(s0)).item())
        g, disc = 0.0, 1.0
        for _ in range(ep_len):
            a = tr.agent.act(obs[None].astype(np.float32))[0]
            obs, r, term, trunc, _ = env.step(tr.scaler.to_native(a))
            g, disc = g + disc * float(r), disc * tr.cfg.td3.gamma
            if term or trunc:
                break
        gs.append(g)
    env.close()
    return float(np.mean(qs)), float(np.mean(gs))


def frozen_critic(tr: Trainer, steps: int) -> None:
    """``steps`` actor updates (DPG + the run's annealed term) against a critic that does not move."""
    qs = next(h for h in tr.hooks if isinstance(h, QShaping))
    ag, annealer = tr.agent, qs._annealed_eq2(tr)
    for _ in range(steps):
        batch = tr.buffer.sample(tr.cfg.td3.batch_size, tr.rng_buffer)
        loss = ag.actor_loss(batch["obs"])
        if annealer is not None:
            extra = annealer.actor_extra(tr.t, tr.rng_buffer)
            if extra is not None:
                loss = loss + extra()
        ag.actor_opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        ag.actor_opt.step()


def calibrate(tr: Trainer, steps: int, hold_start: int, ep_len: int) -> int:
    """Regress the critics onto discounted returns-to-go of the held episodes (plus their TD loss); returns
    the number of transitions used. Returns bootstrap from the target critics at episode ends; only finished
    episodes of member 0 are used (buffer rows hold_start .. t, no wrap-around)."""
    ag, buf, gamma = tr.agent, tr.buffer, tr.cfg.td3.gamma
    lo, hi = hold_start, tr.t
    end = (hi // ep_len) * ep_len  # rows of finished episodes: lo .. end
    if end <= lo:
        raise SystemExit(f"no episode of length {ep_len} finished during the hold ({lo} .. {hi})")
    chained = np.all(buf.next_obs[0, lo:end - 1] == buf.obs[0, lo + 1:end], axis=1)
    if not np.array_equal(~chained, (np.arange(lo, end - 1) + 1) % ep_len == 0):
        raise SystemExit(f"episodes in the buffer are not all {ep_len} steps long: use --episode-length")
    with torch.no_grad():
        nxt = torch.from_numpy(buf.next_obs[:1, lo:end])
        boot = torch.stack(ag.q_values(nxt, ag.policy(nxt, target=True), target=True)).min(0).values[0].numpy()
    G, g = np.zeros(end - lo, np.float32), 0.0
    for i in range(end - 1, lo - 1, -1):
        if (i + 1) % ep_len == 0:
            g = float(boot[i - lo])
        g = float(buf.rewards[0, i]) + gamma * (1.0 - float(buf.terminated[0, i])) * g
        G[i - lo] = g
    S, A = buf.obs[0, lo:end], buf.actions[0, lo:end]
    rng = np.random.default_rng(0)
    B = tr.cfg.td3.batch_size
    for _ in range(steps):
        td, _ = ag.critic_loss(buf.sample(B, tr.rng_buffer), tr.rng_target)
        j = rng.integers(0, len(G), B)
        s, a, y = (torch.from_numpy(x[j][None]) for x in (S, A, G))
        mc = sum(((q - y) ** 2).mean(dim=1) for q in ag.q_values(s, a))
        ag.critic_opt.zero_grad(set_to_none=True)
        (td + mc).sum().backward()
        ag.critic_opt.step()
    ag.sync_targets()
    return len(G)


def joint(tr: Trainer, after: int, every: int, label: str) -> None:
    start = tr.t
    curve = []
    while tr.t < start + after:
        tr.step()
        if (tr.t - start) % every == 0:
            curve.append(f"{tr.t}: {evaluate(tr)}")
    print(f"{label}\n    " + "\n    ".join(curve), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="window-close")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--shape-at", type=int, nargs="+", default=[5_000, 7_500, 10_000, 12_500])
    ap.add_argument("--actor-hold", type=int, default=ShapingConfig().actor_hold)
    ap.add_argument("--q-shaping", action="store_true", help="keep Eq. 1 (default: off, as in the best MetaWorld runs)")
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--episode-length", type=int, default=500)
    ap.add_argument("--level-episodes", type=int, default=5)
    ap.add_argument("--frozen-steps", type=int, nargs="*", default=[100, 300, 1250])
    ap.add_argument("--lr-scales", type=float, nargs="*", default=[1.0, 0.1])
    ap.add_argument("--calibrate", type=int, default=2_000, help="critic steps on returns (0: skip)")
    ap.add_argument("--after", type=int, default=7_500, help="env steps of each joint continuation")
    ap.add_argument("--every", type=int, default=1_250)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    run = release_checkpoint(args)
    hold_start = max(args.shape_at)
    with tempfile.TemporaryDirectory() as scratch:
        tr = fresh(run, Path(scratch))
        q, g = level(tr, args.level_episodes, args.episode_length)
        print(f"at release (step {tr.t}): {evaluate(tr)}; critic Q(s0, mu(s0)) {q:.1f} vs discounted return {g:.1f}")
        state = copy.deepcopy(tr.agent.full_state())
        for n in args.frozen_steps:
            tr.agent.load_full_state(copy.deepcopy(state))
            frozen_critic(tr, n)
            print(f"frozen critic, {n:5d} actor steps: {evaluate(tr)}", flush=True)
        for s in args.lr_scales:
            tr = fresh(run, Path(scratch))
            for group in tr.agent.actor_opt.param_groups:
                group["lr"] *= s
            joint(tr, args.after, args.every, f"joint TD3 after release, actor lr x{s:g}:")
        if args.calibrate > 0:
            tr = fresh(run, Path(scratch))
            n = calibrate(tr, args.calibrate, hold_start, args.episode_length)
            q, _ = level(tr, args.level_episodes, args.episode_length)
            joint(tr, args.after, args.every, f"joint TD3 after {args.calibrate} critic steps on the returns of "
                                               f"{n} held transitions (Q(s0, mu(s0)) now {q:.1f}):")


if __name__ == "__main__":
    main()
