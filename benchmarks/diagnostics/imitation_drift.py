"""Why a shaped actor can fit the heuristic and still fail online: drift off the labelled states (and DAgger).

For one task:
  1. collect states with a seeded uniform-random rollout (the states shaping sees at 5,000 steps);
  2. label them with the task's library program (through the sandbox) and shape a fresh 256-256 actor with
     Eq. 2 alone (``policy_steps`` gradient steps, as a shaping phase does);
  3. roll out, on fixed seeds, the program's own controller (its first good action at every step) and the
     shaped actor; print return, success and the shaped actor's mean |action error| against the controller
     on the training states and along its own trajectory;
  4. ``--rounds R``: R DAgger rounds: roll the shaped actor out, label the states it visited with the program,
     add them to the set, shape again, evaluate.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/diagnostics/imitation_drift.py --task door-close --rounds 4``
(~2 minutes). The online controller calls OUR OWN library file in this process, as
``benchmarks/library_heuristics.py`` does; labelling goes through the sandbox like every heuristic program.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/, for library_heuristics

from library_heuristics import load_module  # noqa: E402

from qshaping.agents.td3 import ActionScaler, PopulationTD3  # noqa: E402
from qshaping.config import ShapingConfig, TD3Config  # noqa: E402
from qshaping.heuristics.library import load_library_program  # noqa: E402
from qshaping.heuristics.sandbox import run_heuristic  # noqa: E402
from qshaping.shaping.phases import Triples, shape, triples_from_set  # noqa: E402
from qshaping.tasks import get_task  # noqa: E402


def rollout(env, scaler: ActionScaler, policy, controller, seed: int, max_steps: int):
    """(return, success, mean |policy - controller| in [-1, 1] units, visited states) of one episode."""
    obs, _ = env.reset(seed=seed)
    ret, success, errs, states = 0.0, False, [], []
    for _ in range(max_steps):
        states.append(obs.copy())
        a = policy(obs)
        errs.append(float(np.abs(a - controller(obs)).mean()))
        obs, r, term, trunc, info = env.step(scaler.to_native(a))
        ret += float(r)
        success |= bool(info.get("success", False))
        if term or trunc:
            break
    return ret, success, float(np.mean(errs)), np.array(states)


def merge(a: Triples, b: Triples) -> Triples:
    """The union of two triple sets (DAgger's aggregated data set)."""
    return Triples(*(np.concatenate([getattr(a, f.name), getattr(b, f.name)]) for f in dataclasses.fields(Triples)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="door-close")
    ap.add_argument("--random-steps", type=int, default=5_000)
    ap.add_argument("--policy-steps", type=int, default=ShapingConfig().policy_steps)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--max-steps", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    task = get_task(args.task)
    env = task.make()
    scaler = ActionScaler(env.action_space.low, env.action_space.high)
    code, mod = load_library_program(args.task), load_module(args.task)
    rng = np.random.default_rng(args.seed)

    def controller(o: np.ndarray) -> np.ndarray:
        return scaler.to_unit(mod.heuristic(o[None].astype(np.float64), rng)["good_actions"][0])

    states, obs = [], env.reset(seed=args.seed)[0]
    for _ in range(args.random_steps):
        states.append(obs.copy())
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs = env.reset(seed=int(rng.integers(2**31)))[0]
    label = lambda s: triples_from_set(run_heuristic(code, task, np.asarray(s, np.float64), args.seed),  # noqa: E731
                                       scaler.low, scaler.high)
    triples = label(np.array(states)[rng.choice(len(states), 2_000, replace=False)])

    agent = PopulationTD3(TD3Config(), task.obs_dim, task.act_dim, [torch.Generator().manual_seed(args.seed)],
                          env.observation_space.low, env.observation_space.high)
    actor = lambda o: agent.act(o[None])[0]  # noqa: E731
    cfg = ShapingConfig(q_shaping=False, policy_steps=args.policy_steps)
    seeds = [10_000 + k for k in range(args.episodes)]
    res = [rollout(env, scaler, controller, controller, s, args.max_steps) for s in seeds]
    print(f"{args.task} controller return {np.mean([r[0] for r in res]):8.1f} success "
          f"{np.mean([r[1] for r in res]):.2f}", flush=True)
    n = len(triples.good_s) // 2  # the first half of a library set: the controller's exact actions
    for rnd in range(args.rounds + 1):
        shape(agent, triples, cfg, [np.random.default_rng(args.seed + 100 + rnd)])
        with torch.no_grad():
            fit = float(np.abs(agent.policy(torch.from_numpy(triples.good_s[:n])[None])[0].numpy()
                               - triples.good_a[:n]).mean())
        res = [rollout(env, scaler, actor, controller, s, args.max_steps) for s in seeds]
        print(f"{args.task} round {rnd}: {len(triples.good_s):6d} good triples | shaped actor return "
              f"{np.mean([r[0] for r in res]):8.1f} success {np.mean([r[1] for r in res]):.2f} | |error| on "
              f"training states {fit:.3f}, along its own trajectory {np.mean([r[2] for r in res]):.3f}", flush=True)
        if rnd < args.rounds:  # DAgger: label the states the shaped actor visits, aggregate, shape again
            visited = np.concatenate([rollout(env, scaler, actor, controller, 20_000 + 10 * rnd + k,
                                              args.max_steps)[3] for k in range(4)])
            triples = merge(triples, label(visited))


if __name__ == "__main__":
    main()
