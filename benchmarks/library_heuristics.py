"""Do the library's hand-written heuristic programs label good actions that really are better than the bad ones?

For every task (or ``--tasks ...``):
  1. collect states with a short seeded random rollout (uniform random actions);
  2. run the task's library program on them (through the sandbox when ``qshaping.heuristics.sandbox`` exists,
     else by executing the trusted library file directly) and count good / bad triples;
  3. execute, for a few seeded episodes,
       - ``nn-good``: a nearest-neighbour policy over the good triples (the action of the nearest good state, in
         observation space scaled per dimension by the spread of the collected states),
       - ``nn-bad``: the same over the bad triples,
       - ``random``: uniform random actions,
       - ``online-good`` / ``online-bad``: the program called on the current observation at every step,
         taking its first good (bad) action - the program's controller itself;
  4. print a table (mean return per policy, MetaWorld success rate, and whether good beats bad).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/library_heuristics.py [--tasks Pendulum-v1 reach]``.
The default run (20 tasks, 3 episodes per policy, episodes capped at 1,000 steps) takes ~10 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from qshaping.heuristics.library import library_path, load_library_program  # noqa: E402

TASKS = [
    "Pendulum-v1", "MountainCarContinuous-v0", "InvertedPendulum-v5", "Reacher-v5", "Hopper-v5", "Walker2d-v5",
    "HalfCheetah-v5", "Humanoid-v5",
    "door-close", "drawer-open", "window-close", "sweep-into", "reach", "button-press", "door-open",
    "drawer-close", "window-open",
    "QuadX-Hover-v4", "QuadX-Waypoints-v4", "Fixedwing-Waypoints-v3",
]
METAWORLD = {"door-close", "drawer-open", "window-close", "sweep-into", "reach", "button-press", "door-open",
             "drawer-close", "window-open"}
PYFLYT = {"QuadX-Hover-v4", "QuadX-Waypoints-v4", "Fixedwing-Waypoints-v3"}


# --------------------------------------------------------------------------------------------------- envs
class _Env:
    """An env plus what the benchmark needs about it (works with or without the task registry)."""

    def __init__(self, task_id: str):
        self.task_id = task_id
        self.task = None
        try:
            from qshaping.tasks import get_task

            self.task = get_task(task_id)
        except Exception:  # registry (or this suite) not there: build the env directly
            self.task = None
        self.env = self.task.make() if self.task is not None else _make_direct(task_id)
        self.low = np.asarray(self.env.action_space.low, dtype=np.float64)
        self.high = np.asarray(self.env.action_space.high, dtype=np.float64)
        self.success_key = "success" if task_id in METAWORLD else None
        self.q_scale = getattr(self.task, "q_scale", None)

    def close(self):
        self.env.close()


def _make_direct(task_id: str):
    import gymnasium as gym

    if task_id in METAWORLD:
        import metaworld  # noqa: F401

        return gym.make("Meta-World/MT1", env_name=f"{task_id}-v3", seed=0)
    if task_id in PYFLYT:
        import PyFlyt.gym_envs  # noqa: F401
        from PyFlyt.gym_envs import FlattenWaypointEnv

        env = gym.make(f"PyFlyt/{task_id}")
        if "Waypoints" in task_id:
            env = FlattenWaypointEnv(env, context_length=2)
        return env
    return gym.make(task_id)


def collect_states(e: _Env, n_steps: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs, _ = e.env.reset(seed=seed)
    out = [np.asarray(obs, dtype=np.float64)]
    ep = 0
    for _ in range(n_steps - 1):
        obs, _, term, trunc, _ = e.env.step(rng.uniform(e.low, e.high).astype(e.env.action_space.dtype))
        if term or trunc:
            ep += 1
            obs, _ = e.env.reset(seed=seed + 1000 * ep)
        out.append(np.asarray(obs, dtype=np.float64))
    return np.stack(out)


# ----------------------------------------------------------------------------------------------- programs
def load_module(task_id: str):
    """Import OUR OWN library file as a module, in this process.

    Only for the library's hand-written, trusted programs: any other heuristic program is untrusted and must run
    in the sandbox. The online policies need a call per env step, which the sandbox's per-call process would
    make far too slow.
    """
    path = library_path(task_id)
    spec = importlib.util.spec_from_file_location(f"_qshaping_library_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_program(task_id: str, e: _Env, states: np.ndarray, seed: int) -> tuple[dict, str]:
    """The six arrays from the program; through the sandbox when it exists (else directly: trusted file)."""
    code = load_library_program(task_id)
    try:
        from qshaping.heuristics.sandbox import run_heuristic
    except ImportError:
        run_heuristic = None
    if run_heuristic is not None and e.task is not None:
        params = inspect.signature(run_heuristic).parameters
        kwargs = {}
        if "limits" in params and params["limits"].default is inspect.Parameter.empty:
            from qshaping.heuristics import sandbox

            kwargs["limits"] = sandbox.SandboxLimits() if hasattr(sandbox, "SandboxLimits") else None
        hs = run_heuristic(code, e.task, states, seed, **kwargs)
        arrays = {k: np.asarray(getattr(hs, k), dtype=np.float64) for k in
                  ("good_states", "good_actions", "good_q", "bad_states", "bad_actions", "bad_q")}
        return arrays, "sandbox"
    mod = load_module(task_id)
    arrays = mod.heuristic(states.copy(), np.random.default_rng(seed))
    return {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}, "direct"


def check_arrays(a: dict, obs_dim: int, low: np.ndarray, high: np.ndarray) -> list[str]:
    problems = []
    for kind in ("good", "bad"):
        s, act, q = a[f"{kind}_states"], a[f"{kind}_actions"], a[f"{kind}_q"]
        if s.ndim != 2 or s.shape[1] != obs_dim or act.shape != (s.shape[0], low.shape[0]) or q.shape != (s.shape[0],):
            problems.append(f"{kind} shapes {s.shape} {act.shape} {q.shape}")
            continue
        if np.any(act < low - 1e-6) or np.any(act > high + 1e-6):
            problems.append(f"{kind} actions out of bounds")
        if kind == "good" and (q.size == 0 or np.any(q <= 0)):
            problems.append("good_q not all > 0")
        if kind == "bad" and np.any(q > 0):
            problems.append("bad_q not all <= 0")
    return problems


# ------------------------------------------------------------------------------------------------ policies
class NearestNeighbour:
    def __init__(self, states: np.ndarray, actions: np.ndarray, scale: np.ndarray):
        self.scale = scale
        self.s = states / scale
        self.a = actions

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        d = np.sum((self.s - obs / self.scale) ** 2, axis=1)
        return self.a[int(np.argmin(d))]


def rollout(e: _Env, policy, seed: int, max_steps: int) -> tuple[float, float]:
    obs, _ = e.env.reset(seed=seed)
    total, success = 0.0, 0.0
    for _ in range(max_steps):
        a = np.clip(np.asarray(policy(np.asarray(obs, dtype=np.float64)), dtype=np.float64), e.low, e.high)
        obs, r, term, trunc, info = e.env.step(a.astype(e.env.action_space.dtype))
        total += float(r)
        if e.success_key and float(info.get(e.success_key, 0.0)) > 0:
            success = 1.0
        if term or trunc:
            break
    return total, success


def evaluate(e: _Env, policy, episodes: int, seed: int, max_steps: int) -> tuple[float, float]:
    rets, succ = zip(*(rollout(e, policy, seed + 7919 * i, max_steps) for i in range(episodes)))
    return float(np.mean(rets)), float(np.mean(succ))


def bench_task(task_id: str, args) -> dict:
    t0 = time.time()
    e = _Env(task_id)
    slow = task_id in PYFLYT
    n_states = args.pyflyt_states if slow else args.states
    episodes = args.pyflyt_episodes if slow else args.episodes
    states = collect_states(e, n_states, args.seed)
    arrays, how = run_program(task_id, e, states, args.seed)
    problems = check_arrays(arrays, states.shape[1], e.low, e.high)
    q_all = np.concatenate([arrays["good_q"], arrays["bad_q"]])
    scale = np.maximum(states.std(axis=0), 1e-3 * (np.abs(states).mean(axis=0) + 1e-3))
    mod = load_module(task_id)
    rng = np.random.default_rng(args.seed + 1)
    policies = {
        "nn-good": NearestNeighbour(arrays["good_states"], arrays["good_actions"], scale),
        "nn-bad": NearestNeighbour(arrays["bad_states"], arrays["bad_actions"], scale),
        "random": lambda obs: rng.uniform(e.low, e.high),
        "online-good": lambda obs: mod.heuristic(obs[None, :], rng)["good_actions"][0],
        "online-bad": lambda obs: mod.heuristic(obs[None, :], rng)["bad_actions"][0],
    }
    res = {"task": task_id, "n_good": len(arrays["good_q"]), "n_bad": len(arrays["bad_q"]), "via": how,
           "problems": problems, "q_max": float(np.max(np.abs(q_all))), "q_scale": e.q_scale}
    for name, pol in policies.items():
        res[name], res[name + "-succ"] = evaluate(e, pol, episodes, args.seed + 100, args.max_steps)
    e.close()
    res["seconds"] = time.time() - t0
    return res


def fmt_table(rows: list[dict]) -> str:
    head = ("| task | n_good | n_bad | nn-good | nn-bad | random | online-good | online-bad | succ nn-g/nn-b/rnd/on-g/on-b "
            "| nn good>bad | online good>bad | max|Q| / q_scale | s |")
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['task']} | ERROR: {r['error']} |")
            continue
        succ = ("/".join(f"{r[k + '-succ']:.1f}" for k in ("nn-good", "nn-bad", "random", "online-good", "online-bad"))
                if r["task"] in METAWORLD else "-")
        qs = f"{r['q_max']:.0f} / {r['q_scale']:.0f}" if r["q_scale"] else f"{r['q_max']:.0f} / ?"
        extra = f" ({'; '.join(r['problems'])})" if r["problems"] else ""
        lines.append(
            f"| {r['task']}{extra} | {r['n_good']} | {r['n_bad']} | {r['nn-good']:.1f} | {r['nn-bad']:.1f} | "
            f"{r['random']:.1f} | {r['online-good']:.1f} | {r['online-bad']:.1f} | {succ} | "
            f"{'yes' if r['nn-good'] > r['nn-bad'] else 'NO'} | {'yes' if r['online-good'] > r['online-bad'] else 'NO'} "
            f"| {qs} | {r['seconds']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tasks", nargs="+", default=TASKS)
    p.add_argument("--episodes", type=int, default=3, help="episodes per policy (non-PyFlyt tasks)")
    p.add_argument("--pyflyt-episodes", type=int, default=2, help="episodes per policy (PyFlyt tasks)")
    p.add_argument("--states", type=int, default=2000, help="random-rollout states given to the program")
    p.add_argument("--pyflyt-states", type=int, default=600)
    p.add_argument("--max-steps", type=int, default=1000, help="cap on episode length (Fixedwing runs 3,600)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    rows = []
    for t in args.tasks:
        try:
            r = bench_task(t, args)
        except Exception as ex:  # report and go on
            r = {"task": t, "error": f"{type(ex).__name__}: {ex}"}
        rows.append(r)
        print(fmt_table([r]).splitlines()[-1], flush=True)
    print()
    print(f"episodes per policy: {args.episodes} ({args.pyflyt_episodes} for PyFlyt), capped at {args.max_steps} steps; "
          f"seed {args.seed}")
    print(fmt_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
