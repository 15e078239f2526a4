"""One run: a task, a population of TD3 members, a schedule of phases, and a self-contained run folder.

The run folder holds everything needed to read or continue the run:

```
<run>/config.json        the RunConfig
<run>/provenance.json    git commit, package versions, host, seed, command line
<run>/metrics.csv        one row per member per evaluation (deterministic numbers only)
<run>/events.jsonl       the events (one-off phases) that ran, with their logs
<run>/tb/                TensorBoard events
<run>/checkpoints/       ckpt-<step>.pt (atomic writes) and latest.json
<run>/status.json        running / complete
```

:class:`Trainer` is the plain TD3 loop of a population: act, step every member's env, store, one TD3 update,
evaluate, checkpoint. A method is the loop plus its :class:`Hook` s (``qshaping.methods.hooks_for``): phases
that run once at a given per-agent step (:class:`Event`), what the next TD update may do (keep some actors
still, add an actor loss), what happens when episodes end, and the state they keep, saved with every checkpoint. The loop
itself knows no method (``qshaping.algorithm`` holds Algorithm 1's hooks). Everything random comes from
named streams of one :class:`~qshaping.seeding.SeedTree`, per member, so a population of ``P`` equals ``P``
single runs with member indices ``0..P-1``, and a resumed run equals an uninterrupted one.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np
import torch

from qshaping.agents.buffer import PopulationReplayBuffer
from qshaping.agents.evaluate import EvalResult, evaluate_members
from qshaping.agents.rollout import MemberEnvs
from qshaping.agents.td3 import ActionScaler, PopulationTD3
from qshaping.config import RunConfig, load_config, save_config
from qshaping.devices import DeviceError, describe, make_deterministic, resolve_device
from qshaping.fileio import atomic_write_bytes, atomic_write_text
from qshaping.seeding import SeedTree
from qshaping.tasks import Task, get_task

CHECKPOINT_VERSION = 2  # 2: each hook's own state (1: one JSON dict shared by the methods)
METRIC_FIELDS = ("step", "total_env_steps", "member", "return_mean", "return_std", "success_rate",
                 "length_mean", "train_episodes", "train_return_mean", "critic_loss", "actor_loss")


class RunError(RuntimeError):
    """A run folder that cannot be created or resumed (the message says why and what to do)."""


@dataclass
class Event:
    """A phase that runs once when the per-agent step counter reaches ``step`` (before acting at it)."""

    step: int
    name: str  # unique within a run; recorded in checkpoints so resume skips it
    fn: Callable[["Trainer"], dict[str, Any]]  # returns a JSON-able log entry


@dataclass(frozen=True)
class UpdateControl:
    """What a hook asks of the next TD update: ``train_actor`` (a bool, or (P,) booleans: False keeps that
    member's actor while its critics and all targets still move) and an extra per-member actor loss (P,)."""

    train_actor: "bool | np.ndarray" = True
    actor_extra: Optional[Callable[[], torch.Tensor]] = None


class Hook:
    """What a method adds to the plain TD3 loop; the defaults add nothing (plain TD3 is the loop with no hooks).

    ``name`` keys the hook's state in checkpoints. Hooks are called in the order :func:`hooks_for` lists them."""

    name = "hook"

    def events(self) -> Sequence[Event]:
        """Phases that run once, when the per-agent step counter reaches their step (before acting at it)."""
        return ()

    def prepare(self, trainer: "Trainer") -> None:
        """Work needed before training starts (e.g. obtaining a program), so a failure costs no training."""

    def update_control(self, trainer: "Trainer") -> UpdateControl:
        """What the next TD update may do (called once per update, before it)."""
        return UpdateControl()

    def transition_rewards(self, trainer: "Trainer", obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                           next_obs: np.ndarray, terminated: np.ndarray) -> np.ndarray:
        """The rewards (P,) stored for training for this step's transitions (actions in [-1, 1] units); the
        default keeps the env's. Episode returns, evaluation and success always use the env's own reward."""
        return rewards

    def after_step(self, trainer: "Trainer", finished: Sequence[tuple[int, float, int]]) -> None:
        """Called after every env step and its update, with the episodes that ended: (position, return, length)."""

    def close(self, trainer: "Trainer") -> None:
        """Release what the hook holds (e.g. a worker process) when ``train`` returns or fails."""

    def state_dict(self) -> dict[str, Any]:
        """The hook's state, for checkpoints (plain data)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`."""


@dataclass
class _IntervalStats:
    critic_loss: list[torch.Tensor] = field(default_factory=list)  # (P,) per update, on the agent's device
    actor_loss: list[torch.Tensor] = field(default_factory=list)
    episodes: list[tuple[int, float, int]] = field(default_factory=list)


def _on_host(rows: Sequence[torch.Tensor]) -> np.ndarray:
    """Per-update rows (P,) of one interval as one (n, P) host array (one copy from the device)."""
    return torch.stack(list(rows)).cpu().numpy()


def run_device(cfg: RunConfig) -> torch.device:
    """The torch device of ``cfg.device`` on this machine (:class:`RunError` if it has none such)."""
    try:
        return resolve_device(cfg.device)
    except DeviceError as e:
        raise RunError(str(e)) from None


def git_output(repo: Path, *args: str, timeout: float = 5.0) -> Optional[str]:
    """``git -C repo args`` stdout, or None where git is missing, fails or runs past ``timeout``.

    It never takes git's optional locks (``--no-optional-locks``): ``git status`` would otherwise refresh
    the index under ``.git/index.lock``, and a status killed at the timeout (a busy machine, a large
    untracked results folder) would leave that lock behind and block the user's next commit.
    """
    try:
        out = subprocess.run(["git", "--no-optional-locks", "-C", str(repo), *args], capture_output=True,
                             text=True, timeout=timeout)
        return out.stdout.strip() if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def provenance(cfg: RunConfig, argv: Optional[Sequence[str]] = None) -> dict[str, Any]:
    """Where a run came from: git commit of this source tree, package versions, host, seed, command line."""
    src = Path(__file__).resolve().parent

    versions = {}
    for pkg in ("qshaping", "torch", "numpy", "gymnasium", "mujoco", "metaworld", "PyFlyt", "stable-baselines3",
                "openai"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    status = git_output(src, "status", "--porcelain")
    return {"git_commit": git_output(src, "rev-parse", "HEAD"),
            "git_dirty": bool(status) if status is not None else None,
            "versions": versions, "python": sys.version.split()[0], "platform": platform.platform(),
            "host": socket.gethostname(), "torch_threads": torch.get_num_threads(), "seed": cfg.seed,
            **describe(run_device(cfg)),
            "argv": list(argv if argv is not None else sys.argv), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


class Trainer:
    """A population run: build it with :meth:`create` (new folder) or :meth:`resume` (existing folder)."""

    def __init__(self, cfg: RunConfig, run_dir: Path, hooks: Sequence[Hook] = (), task: Optional[Task] = None,
                 eval_task: Optional[Task] = None):
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.task = task or get_task(cfg.task)
        self.eval_task = eval_task or self.task  # e.g. the true-reward task when training on another reward
        P = cfg.population
        # Member p draws every stream from SeedTree(seed + p): a population of P with seed s is exactly P
        # single runs with seeds s .. s+P-1 (space population seeds by P to keep members disjoint).
        self.member_seeds = member_seeds = [SeedTree(cfg.seed + p) for p in range(P)]
        self.member_ids: list[int] = list(range(P))  # original index of each live member
        self.hooks = list(hooks)
        if len({h.name for h in self.hooks}) != len(self.hooks):
            raise RunError("hook names must be unique within a run")
        self.events = sorted((e for h in self.hooks for e in h.events()), key=lambda e: e.step)
        if len({e.name for e in self.events}) != len(self.events):
            raise RunError("event names must be unique within a run")
        self.done_events: list[str] = []
        self.event_log: list[dict[str, Any]] = []  # what events.jsonl holds (rewritten from it on resume)
        self.t = 0  # per-agent env steps
        self.total_env_steps = 0  # env steps of all members, dropped ones included
        self.eval_env_steps = 0
        self.metrics_rows = 0
        self.device = run_device(cfg)
        make_deterministic(self.device)

        envs = [self.task.make() for _ in range(P)]
        space = envs[0].action_space
        self.scaler = ActionScaler(space.low, space.high)
        obs_space = envs[0].observation_space
        td3 = cfg.td3
        self.agent = PopulationTD3(td3, self.task.obs_dim, self.task.act_dim,
                                   [m.torch("init") for m in member_seeds], obs_space.low, obs_space.high, self.device)
        self.buffer = PopulationReplayBuffer(P, min(td3.buffer_size, cfg.steps), self.task.obs_dim, self.task.act_dim,
                                             self.device)
        self.rng_explore = [m.numpy("explore") for m in member_seeds]
        self.rng_noise = [m.numpy("noise") for m in member_seeds]
        self.rng_buffer = [m.numpy("buffer") for m in member_seeds]
        self.rng_target = [m.torch("target_noise") for m in member_seeds]
        self.envs = MemberEnvs(envs, [m.numpy("env") for m in member_seeds], self.scaler)
        self._eval_envs: Optional[list] = None
        self.last_eval: Optional[tuple[int, EvalResult]] = None  # (step, result) of the latest evaluation
        self._stats = _IntervalStats()
        self._writer = None

    # -- construction ---------------------------------------------------------------------------------
    @classmethod
    def create(cls, cfg: RunConfig, run_dir: Path, hooks: Sequence[Hook] = (), task: Optional[Task] = None,
               argv: Optional[Sequence[str]] = None, eval_task: Optional[Task] = None) -> "Trainer":
        """Start a new run in ``run_dir`` (a folder without a run in it)."""
        refuse_existing_run(run_dir)
        trainer = cls(cfg, run_dir, hooks, task, eval_task)
        create_run_folder(cfg, run_dir, argv)
        trainer._write_status("running")
        return trainer

    @classmethod
    def resume(cls, run_dir: Path, hooks_for: Callable[[RunConfig], Sequence[Hook]] = lambda cfg: (),
               task: Optional[Task] = None, eval_task: Optional[Task] = None,
               steps: Optional[int] = None, device: Optional[str] = None) -> "Trainer":
        """Continue the run in ``run_dir`` from its latest complete checkpoint (or from scratch if none).

        ``hooks_for`` rebuilds the run's hooks from its config.json (``qshaping.methods.hooks_for``).
        ``steps`` larger than the run's budget extends the run (finished or not) to that budget, in place:
        config.json gets the new ``steps`` and provenance.json an ``extended`` entry. Nothing in a run depends
        on its budget except the replay capacity ``min(buffer_size, steps)``, and a buffer no larger than the
        old budget has never overwritten a transition, so the extended run trains exactly as a run created
        with the larger budget (tested). The one visible difference: an old end off the evaluation grid keeps
        its evaluation row.

        ``device`` moves the run to another device (``--device``; checkpoints are device-independent):
        config.json gets it and provenance.json a ``moved`` entry. The run then goes on as the same run would
        on that device, not bit for bit as it would have on the old one (docs/DEVIATIONS.md).

        ``task``/``eval_task`` are needed only for runs created with custom Task objects."""
        run_dir = Path(run_dir)
        if not (run_dir / "config.json").exists():
            raise RunError(f"{run_dir} is not a run folder (no config.json)")
        cfg = load_config(run_dir / "config.json")
        old_steps = cfg.steps
        if steps is not None and steps != cfg.steps:
            if steps < cfg.steps:
                raise RunError(f"{run_dir} has a budget of {cfg.steps} steps; a run can be extended, not cut "
                               f"(asked for {steps})")
            cfg = replace(cfg, steps=int(steps))
        old_device = cfg.device
        if device is not None:
            cfg = replace(cfg, device=device)
        trainer = cls(cfg, run_dir, hooks_for(cfg), task, eval_task)
        ckpt = latest_checkpoint(run_dir)
        if ckpt is not None:
            trainer._load_checkpoint(ckpt)
        if cfg.device != old_device:
            record_move(run_dir, cfg, old_device, trainer.t)
        if cfg.steps != old_steps:  # only after the checkpoint loaded: a failed load leaves the folder as it was
            save_config(cfg, run_dir / "config.json")
            record_provenance(run_dir, "extended", {"from_steps": old_steps, "to_steps": cfg.steps})
        trainer._truncate_metrics()
        trainer._write_status("running")
        return trainer

    # -- the loop --------------------------------------------------------------------------------------
    def prepare(self) -> None:
        """Let every hook do its work before training starts (e.g. obtain a program), so it costs no training."""
        for hook in self.hooks:
            hook.prepare(self)

    def train(self, progress: bool = False, until: Optional[int] = None) -> None:
        """Run until ``cfg.steps`` per-agent steps, evaluating and checkpointing on the way.

        ``until`` stops earlier, at that step, with a checkpoint there (the run stays resumable, as after a
        kill); the run's configuration, replay capacity included, is still the one for ``cfg.steps``.
        """
        cfg = self.cfg
        end = cfg.steps if until is None else min(int(until), cfg.steps)
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=cfg.steps, initial=self.t, unit="step", dynamic_ncols=True,
                       desc=f"{cfg.method} {cfg.task} P={len(self.member_ids)}")
        try:
            while self.t < end:
                self._run_due_events()
                self.step()
                if bar is not None:
                    bar.update(1)
                if self.t % cfg.eval.every == 0 or self.t == cfg.steps:
                    res = self.evaluate_and_log()
                    if bar is not None:
                        bar.set_postfix(eval_return=f"{float(np.max(res.return_mean)):.1f}",
                                        total_steps=self.total_env_steps)
                if self.t % cfg.checkpoint_interval == 0 or self.t == end:
                    self.save_checkpoint()
            self._write_status("complete" if self.t >= cfg.steps else "running")
        finally:
            if bar is not None:
                bar.close()
            self.close_writer()
            for hook in self.hooks:
                hook.close(self)

    def _run_due_events(self) -> None:
        for ev in self.events:
            if ev.step == self.t and ev.name not in self.done_events:
                log = ev.fn(self) or {}
                self.done_events.append(ev.name)
                self.log_event(ev.name, log)
                self.save_checkpoint()

    def act(self) -> np.ndarray:
        """Actions in [-1, 1] for the current observations: uniform before ``learning_starts``, else mu + noise."""
        td3 = self.cfg.td3
        if self.t < td3.learning_starts:
            return np.stack([g.uniform(-1.0, 1.0, self.task.act_dim) for g in self.rng_explore]).astype(np.float32)
        a = self.agent.act(self.envs.obs)
        noise = np.stack([g.normal(0.0, td3.exploration_noise, self.task.act_dim) for g in self.rng_noise])
        return np.clip(a + noise, -1.0, 1.0).astype(np.float32)

    def step(self) -> None:
        """One env step for every member, stored, then one TD3 update (after ``learning_starts``)."""
        actions = self.act()
        obs, rewards, next_obs, terminated = self.envs.step(actions)
        for hook in self.hooks:
            rewards = hook.transition_rewards(self, obs, actions, rewards, next_obs, terminated)
        self.buffer.add(obs, actions, rewards, next_obs, terminated)
        self.t += 1
        self.total_env_steps += len(self.member_ids)
        if self.t > self.cfg.td3.learning_starts:
            self.td_update()
        finished = self.envs.drain_finished()
        self._stats.episodes.extend(finished)
        for hook in self.hooks:
            hook.after_step(self, finished)

    def update_control(self) -> UpdateControl:
        """The hooks' wishes for the next TD update, combined: an actor moves only where every hook lets it,
        and the extra actor losses add up."""
        controls = [h.update_control(self) for h in self.hooks]
        train = [c.train_actor for c in controls if not (isinstance(c.train_actor, bool) and c.train_actor)]
        extras = [c.actor_extra for c in controls if c.actor_extra is not None]
        mask = np.logical_and.reduce([np.broadcast_to(np.asarray(m, bool), (len(self.member_ids),)) for m in train]) \
            if train else True
        extra = extras[0] if len(extras) == 1 else (lambda: sum(f() for f in extras)) if extras else None
        return UpdateControl(train_actor=mask, actor_extra=extra)

    def td_update(self) -> dict[str, np.ndarray]:
        """One TD3 gradient step on each member's own replay minibatch (plus what the hooks ask for)."""
        td3 = self.cfg.td3
        batch = self.buffer.sample(td3.batch_size, self.rng_buffer, td3.n_step, td3.gamma)
        control = self.update_control()
        out = self.agent.update(batch, self.rng_target, control.actor_extra, train_actor=control.train_actor)
        self._stats.critic_loss.append(out["critic_loss"])
        if "actor_loss" in out:
            self._stats.actor_loss.append(out["actor_loss"])
        return out

    # -- evaluation and logging ------------------------------------------------------------------------
    def evaluate(self) -> EvalResult:
        """Evaluate every live member (deterministic policy, fixed eval seeds)."""
        if self._eval_envs is None:
            self._eval_envs = [self.eval_task.make() for _ in range(len(self.member_ids))]
        res = evaluate_members(self.agent.act, self._eval_envs[:len(self.member_ids)], self.scaler,
                               self.cfg.eval.episodes, self.cfg.eval.seed, self.task.success_key)
        self.eval_env_steps += res.env_steps
        self.last_eval = (self.t, res)
        return res

    def evaluate_and_log(self) -> EvalResult:
        """Evaluate, append one metrics row per member, and write TensorBoard scalars."""
        res = self.evaluate()
        st = self._stats
        # Per-member means over contiguous rows: the same summation order whatever the population size.
        closs = np.ascontiguousarray(_on_host(st.critic_loss).astype(np.float64).T).mean(axis=1) \
            if st.critic_loss else None
        aloss = np.ascontiguousarray(_on_host(st.actor_loss).astype(np.float64).T).mean(axis=1) \
            if st.actor_loss else None
        rows = []
        for i, mid in enumerate(self.member_ids):
            eps = [ret for (p, ret, _) in st.episodes if p == i]
            rows.append({
                "step": self.t, "total_env_steps": self.total_env_steps, "member": mid,
                "return_mean": float(res.return_mean[i]), "return_std": float(res.return_std[i]),
                "success_rate": "" if res.success_rate is None else float(res.success_rate[i]),
                "length_mean": float(res.length_mean[i]), "train_episodes": len(eps),
                "train_return_mean": float(np.mean(eps)) if eps else "",
                "critic_loss": "" if closs is None else float(closs[i]),
                "actor_loss": "" if aloss is None else float(aloss[i])})
        append_metrics(self.run_dir, rows)
        self.metrics_rows += len(rows)
        writer = self.writer()
        if writer is not None:
            for row in rows:
                m = row["member"]
                writer.add_scalar(f"eval_return/member{m}", row["return_mean"], self.t)
                if row["success_rate"] != "":
                    writer.add_scalar(f"eval_success/member{m}", row["success_rate"], self.t)
                if row["critic_loss"] != "":
                    writer.add_scalar(f"critic_loss/member{m}", row["critic_loss"], self.t)
            writer.add_scalar("eval_return/best", float(np.max(res.return_mean)), self.t)
            writer.add_scalar("total_env_steps", self.total_env_steps, self.t)
            writer.flush()
        self._stats = _IntervalStats()
        return res

    def log_event(self, name: str, log: dict[str, Any]) -> None:
        """Append a phase's log to events.jsonl (rewritten on resume, so it never has duplicates)."""
        entry = {"event": name, "step": self.t, "total_env_steps": self.total_env_steps, **log}
        self.event_log.append(entry)
        append_event(self.run_dir, entry)

    def writer(self):
        """The TensorBoard writer (None when tensorboard is not installed)."""
        if self._writer is None:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # pragma: no cover - tensorboard is a dependency
                return None
            self._writer = SummaryWriter(log_dir=str(self.run_dir / "tb"), purge_step=self.t or None)
        return self._writer

    def close_writer(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _write_status(self, status: str) -> None:
        write_status(self.run_dir, status, step=self.t, steps=self.cfg.steps, total_env_steps=self.total_env_steps,
                     eval_env_steps=self.eval_env_steps, members=self.member_ids)

    # -- population surgery ----------------------------------------------------------------------------
    def select_members(self, index: Sequence[int]) -> None:
        """Keep only the live members at positions ``index`` (networks, optimisers, buffers, envs, streams)."""
        index = [int(i) for i in index]
        if not index or len(set(index)) != len(index) or not all(0 <= i < len(self.member_ids) for i in index):
            raise ValueError(f"bad member selection {index} for {len(self.member_ids)} members")
        self.agent.select(index)
        self.buffer.select(index)
        self.envs.select(index)
        for name in ("rng_explore", "rng_noise", "rng_buffer", "rng_target"):
            setattr(self, name, [getattr(self, name)[i] for i in index])
        self.member_ids = [self.member_ids[i] for i in index]
        st, pos = self._stats, {old: new for new, old in enumerate(index)}  # this interval's numbers, kept members'
        self._stats = _IntervalStats([c[index] for c in st.critic_loss], [a[index] for a in st.actor_loss],
                                     [(pos[p], r, n) for p, r, n in st.episodes if p in pos])
        if self._eval_envs is not None:
            for env in self._eval_envs[len(index):]:
                env.close()
            self._eval_envs = self._eval_envs[:len(index)]

    # -- checkpoints ----------------------------------------------------------------------------------
    def _checkpoint_state(self) -> dict[str, Any]:
        st = self._stats
        return {"version": CHECKPOINT_VERSION, "t": self.t, "total_env_steps": self.total_env_steps,
                "eval_env_steps": self.eval_env_steps, "metrics_rows": self.metrics_rows,
                "member_ids": self.member_ids, "done_events": self.done_events, "event_log": self.event_log,
                "hooks": {h.name: h.state_dict() for h in self.hooks},
                "agent": self.agent.full_state(), "buffer": self.buffer.state_dict(), "envs": self.envs.state_dict(),
                "rng_explore": [g.bit_generator.state for g in self.rng_explore],
                "rng_noise": [g.bit_generator.state for g in self.rng_noise],
                "rng_buffer": [g.bit_generator.state for g in self.rng_buffer],
                "rng_target": [g.get_state() for g in self.rng_target],
                "stats": {"critic_loss": list(_on_host(st.critic_loss)) if st.critic_loss else [],
                          "actor_loss": list(_on_host(st.actor_loss)) if st.actor_loss else [],
                          "episodes": st.episodes},
                "last_eval": None if self.last_eval is None else (self.last_eval[0], self.last_eval[1].__dict__)}

    def save_checkpoint(self) -> Path:
        """Write ``checkpoints/ckpt-<step>-<n>.pt`` atomically, then point ``latest.json`` at it."""
        ckdir = self.run_dir / "checkpoints"
        ckdir.mkdir(parents=True, exist_ok=True)
        name = f"ckpt-{self.t:09d}-{len(self.done_events):02d}.pt"
        path = ckdir / name
        state = self._checkpoint_state()
        atomic_write_bytes(path, lambda fh: torch.save(state, fh))
        atomic_write_text(ckdir / "latest.json", json.dumps({"checkpoint": name, "step": self.t}) + "\n")
        for old in sorted(ckdir.glob("ckpt-*.pt"))[:-2]:  # keep the two newest
            old.unlink(missing_ok=True)
        self._write_status("running" if self.t < self.cfg.steps else "complete")
        return path

    def _load_checkpoint(self, path: Path) -> None:
        try:
            st = torch.load(path, weights_only=False, map_location="cpu")  # any device's checkpoint
        except Exception as e:  # a damaged file: say which and stop, leaving the folder untouched
            raise RunError(f"cannot read checkpoint {path}: {e}") from e
        if st.get("version") != CHECKPOINT_VERSION:
            raise RunError(f"checkpoint {path} has version {st.get('version')}, this qshaping reads {CHECKPOINT_VERSION}")
        n = len(st["member_ids"])
        if n != len(self.member_ids):  # a selection happened before this checkpoint
            self.select_members(list(range(n)))
        self.member_ids = list(st["member_ids"])
        self.t, self.total_env_steps = st["t"], st["total_env_steps"]
        self.eval_env_steps, self.metrics_rows = st["eval_env_steps"], st["metrics_rows"]
        self.done_events, self.event_log = list(st["done_events"]), list(st["event_log"])
        for hook in self.hooks:
            hook.load_state_dict(st["hooks"].get(hook.name, {}))
        self.agent.load_full_state(st["agent"])
        self.buffer.load_state_dict(st["buffer"], grow=True)  # a larger capacity: the run was extended
        self.envs.load_state_dict(st["envs"])
        for name in ("rng_explore", "rng_noise", "rng_buffer"):
            for g, s in zip(getattr(self, name), st[name]):
                g.bit_generator.state = s
        for g, s in zip(self.rng_target, st["rng_target"]):
            g.set_state(s)
        stats = st["stats"]

        def on_device(rows: list[np.ndarray]) -> list[torch.Tensor]:
            return [torch.as_tensor(r, device=self.device) for r in rows]

        self._stats = _IntervalStats(on_device(stats["critic_loss"]), on_device(stats["actor_loss"]), stats["episodes"])
        if st["last_eval"] is not None:
            self.last_eval = (st["last_eval"][0], EvalResult(**st["last_eval"][1]))

    def _truncate_metrics(self) -> None:
        truncate_run_files(self.run_dir, self.metrics_rows, self.event_log)


# -- the run folder's files (shared by every runner: the TD3 loop here, the SB3 baselines) ----------------
def refuse_existing_run(run_dir: Path) -> None:
    """Raise :class:`RunError` if ``run_dir`` already holds a run (its data is never overwritten)."""
    if (Path(run_dir) / "config.json").exists():
        raise RunError(f"{run_dir} already holds a run; use --resume {run_dir} to continue it, "
                       f"or choose another --out")


def record_provenance(run_dir: Path, key: str, entry: dict[str, Any]) -> None:
    """Append ``entry`` (with this source's commit and the time) to the list ``key`` of provenance.json."""
    path, now = Path(run_dir) / "provenance.json", provenance(load_config(Path(run_dir) / "config.json"))
    prov = json.loads(path.read_text()) if path.exists() else {}
    prov.setdefault(key, []).append({**entry, "git_commit": now["git_commit"], "at": now["started"]})
    atomic_write_text(path, json.dumps(prov, indent=2) + "\n")


def record_move(run_dir: Path, cfg: RunConfig, old_device: str, step: int) -> None:
    """A run resumed at ``step`` on ``cfg.device`` after running on ``old_device``: config.json takes the new
    device and provenance.json a ``moved`` entry."""
    save_config(cfg, Path(run_dir) / "config.json")
    record_provenance(run_dir, "moved", {"from_device": old_device, "to_device": cfg.device, "step": step,
                                         **describe(run_device(cfg))})


def create_run_folder(cfg: RunConfig, run_dir: Path, argv: Optional[Sequence[str]] = None) -> None:
    """config.json, provenance.json, the metrics header and checkpoints/ of a new run."""
    run_dir = Path(run_dir)
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    save_config(cfg, run_dir / "config.json")
    atomic_write_text(run_dir / "provenance.json", json.dumps(provenance(cfg, argv), indent=2) + "\n")
    with open(run_dir / "metrics.csv", "w", newline="") as fh:
        csv.writer(fh).writerow(METRIC_FIELDS)


def append_metrics(run_dir: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Append metrics rows (dicts over :data:`METRIC_FIELDS`) to metrics.csv, on disk before it returns."""
    with open(Path(run_dir) / "metrics.csv", "a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=METRIC_FIELDS)
        w.writerows(rows)
        fh.flush()
        os.fsync(fh.fileno())


def append_event(run_dir: Path, entry: dict[str, Any]) -> None:
    """Append one entry to events.jsonl."""
    with open(Path(run_dir) / "events.jsonl", "a") as fh:
        fh.write(json.dumps(entry, default=float) + "\n")


def write_status(run_dir: Path, status: str, **fields: Any) -> None:
    """status.json: ``running`` or ``complete``, with the runner's progress fields."""
    atomic_write_text(Path(run_dir) / "status.json", json.dumps({"status": status, **fields}, indent=2) + "\n")


def truncate_run_files(run_dir: Path, metrics_rows: int, event_log: Sequence[dict[str, Any]]) -> None:
    """Keep the first ``metrics_rows`` metrics rows and exactly ``event_log`` (what a checkpoint had written):
    rows and events written after it are dropped, so a resumed run never holds duplicates."""
    path = Path(run_dir) / "metrics.csv"
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    text = io.StringIO(newline="")
    w = csv.writer(text)
    w.writerow(rows[0])
    w.writerows(rows[1:1 + metrics_rows])
    atomic_write_text(path, text.getvalue())
    atomic_write_text(Path(run_dir) / "events.jsonl", "".join(json.dumps(e, default=float) + "\n" for e in event_log))


def latest_checkpoint(run_dir: Path) -> Optional[Path]:
    """The newest checkpoint of ``run_dir`` (the one ``latest.json`` names, else the newest file), or None."""
    ckdir = Path(run_dir) / "checkpoints"
    try:
        name = json.loads((ckdir / "latest.json").read_text())["checkpoint"]
        if (ckdir / name).exists():
            return ckdir / name
    except (OSError, ValueError, KeyError):
        pass
    found = sorted(ckdir.glob("ckpt-*.pt"))  # tmp files are hidden (dot) names, never matched
    return found[-1] if found else None


def run_complete(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds a run that has trained to its full budget."""
    try:
        return json.loads((Path(run_dir) / "status.json").read_text())["status"] == "complete"
    except (OSError, ValueError, KeyError):
        return False


def read_metrics(run_dir: Path) -> list[dict[str, str]]:
    """The rows of a run's metrics.csv, as dicts of strings."""
    with open(Path(run_dir) / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def default_run_dir(cfg: RunConfig, root: Path = Path("runs")) -> Path:
    """``runs/<task>-<method>-P<population>-s<seed>-<timestamp>``."""
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in cfg.task)
    return Path(root) / f"{safe}-{cfg.method}-P{cfg.population}-s{cfg.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
