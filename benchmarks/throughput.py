"""Training throughput, measured side by side in one process.

1. our single-agent TD3 vs stable-baselines3 TD3 with the same sizes (256-256, batch 256, one update per
   env step), env-steps/s after warm-up; ours with fp32 matmuls (the reference) and with bfloat16
   hidden-to-hidden matmuls (``TD3Config(hidden_matmul="bfloat16")``, for CPUs with AMX / AVX512-BF16);
2. a population of P=10 (stacked weights) vs 10 single agents trained one after another, agent-steps/s.

Usage: python benchmarks/throughput.py [--task Hopper-v5] [--steps 1000] [--threads 1] [--repeats 1]
    [--no-population]
Prints each measurement and the ratios (aims: single >= 1.3x SB3, population >= 1.3x sequential, on CPU).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from qshaping.config import EvalConfig, RunConfig, TD3Config
from qshaping.run import Trainer


def ours(task: str, population: int, warmup: int, steps: int, seed: int, hidden_matmul: str = "float32") -> float:
    """Agent-steps/s of our trainer over ``steps`` training steps (after ``warmup`` random steps)."""
    cfg = RunConfig(task=task, steps=warmup + steps + 1, seed=seed, population=population,
                    td3=TD3Config(learning_starts=warmup, hidden_matmul=hidden_matmul), eval=EvalConfig(every=10**9))
    with tempfile.TemporaryDirectory() as d:
        tr = Trainer.create(cfg, Path(d) / "run")
        while tr.t <= warmup:
            tr.step()
        t0 = time.perf_counter()
        for _ in range(steps):
            tr.step()
        dt = time.perf_counter() - t0
        tr.close_writer()
    return population * steps / dt


def sb3(task: str, warmup: int, steps: int, seed: int) -> float:
    """Env-steps/s of stable-baselines3 TD3 with our sizes over ``steps`` training steps."""
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
    import numpy as np

    from qshaping.tasks import get_task

    env = get_task(task).make()
    n = env.action_space.shape[0]
    marks: dict[str, float] = {}

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == warmup + 1:
                marks["start"] = time.perf_counter()
            return True

    model = TD3("MlpPolicy", env, learning_rate=3e-4, buffer_size=warmup + steps + 10, learning_starts=warmup,
                batch_size=256, tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, policy_delay=2,
                action_noise=NormalActionNoise(np.zeros(n), 0.1 * np.ones(n)), target_policy_noise=0.2,
                target_noise_clip=0.5, policy_kwargs={"net_arch": [256, 256]}, seed=seed, device="cpu", verbose=0)
    model.learn(total_timesteps=warmup + 1 + steps, callback=Clock())
    return steps / (time.perf_counter() - marks["start"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="Hopper-v5")
    ap.add_argument("--steps", type=int, default=1000, help="timed training steps per measurement")
    ap.add_argument("--warmup", type=int, default=1000)
    ap.add_argument("--population", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=1, help="interleaved rounds of the single-agent comparison")
    ap.add_argument("--no-population", action="store_true", help="only the single-agent comparison")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"task {args.task}, {args.steps} timed steps after {args.warmup} warm-up, torch threads {args.threads}")

    # Interleaved repeats: machine noise hits all three implementations alike; each ratio is from one round.
    r32, r16 = [], []
    for k in range(args.repeats):
        ours_1 = ours(args.task, 1, args.warmup, args.steps, 0)
        sb3_1 = sb3(args.task, args.warmup, args.steps, 0)
        bf16_1 = ours(args.task, 1, args.warmup, args.steps, 0, "bfloat16")
        r32.append(ours_1 / sb3_1)
        r16.append(bf16_1 / sb3_1)
        print(f"round {k + 1}: ours {ours_1:6.1f}, SB3 {sb3_1:6.1f}, ours bf16 {bf16_1:6.1f} env-steps/s; "
              f"ours/SB3 {r32[-1]:.2f}x, ours bf16/SB3 {r16[-1]:.2f}x", flush=True)
    for name, r in (("ours / SB3", r32), ("ours bf16 / SB3", r16)):
        print(f"ratio {name + ':':18s} mean {sum(r) / len(r):.2f}x, min {min(r):.2f}x over {len(r)} rounds "
              f"(aim >= 1.3x)")
    if args.no_population:
        return

    P = args.population
    pop = ours(args.task, P, args.warmup, args.steps, 0)
    print(f"ours population P={P}:        {pop:7.1f} agent-steps/s")
    t0 = time.perf_counter()
    per = [ours(args.task, 1, args.warmup, args.steps, 100 + i) for i in range(P)]
    seq = P * args.steps / sum(args.steps / r for r in per)
    print(f"ours {P} agents one by one:   {seq:7.1f} agent-steps/s  ({time.perf_counter() - t0:.0f} s wall)")
    print(f"ratio population / sequential: {pop / seq:5.2f}x   (aim >= 1.3x)")


if __name__ == "__main__":
    main()
