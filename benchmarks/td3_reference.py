"""Our TD3 against stable-baselines3 TD3 with the same hyperparameters, several seeds, same eval protocol.

Both use 256-256 MLPs, Adam 3e-4, batch 256, gamma 0.99, tau 0.005, exploration noise 0.1, target noise 0.2
clipped 0.5, actor every 2 updates, the same warm-up, and our observation scaling is switched off so the
two implement the same algorithm. Both are evaluated by the same code (10 deterministic episodes, fixed
seeds). Ours runs the seeds as one population (which equals single runs with those seeds; tested).

Usage: python benchmarks/td3_reference.py --task Pendulum-v1 --steps 12000 --seeds 3 [--learning-starts 2000]
Prints the final (and best) eval return per seed, the means, and Welch's one-sided test of "ours is worse".
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from scipy import stats

from qshaping.agents.evaluate import evaluate_members
from qshaping.agents.td3 import ActionScaler
from qshaping.config import EvalConfig, RunConfig, TD3Config
from qshaping.run import Trainer, read_metrics
from qshaping.tasks import get_task


def run_ours(task: str, steps: int, seeds: int, learning_starts: int, eval_every: int,
             hidden_matmul: str = "float32") -> np.ndarray:
    """Eval returns of our TD3, shape (seeds, n_evals)."""
    cfg = RunConfig(task=task, steps=steps, seed=0, population=seeds,
                    td3=TD3Config(learning_starts=learning_starts, scale_observations=False,
                                  hidden_matmul=hidden_matmul),
                    eval=EvalConfig(every=eval_every, episodes=10))
    with tempfile.TemporaryDirectory() as d:
        Trainer.create(cfg, Path(d) / "run").train(progress=False)
        rows = read_metrics(Path(d) / "run")
    return np.array([[float(r["return_mean"]) for r in rows if int(r["member"]) == m] for m in range(seeds)])


def run_sb3(task_id: str, steps: int, seed: int, learning_starts: int, eval_every: int) -> np.ndarray:
    """Eval returns of stable-baselines3 TD3 for one seed, evaluated with our protocol."""
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    task = get_task(task_id)
    env = task.make()
    n = env.action_space.shape[0]
    scaler = ActionScaler(env.action_space.low, env.action_space.high)
    eval_env = [task.make()]
    returns: list[float] = []

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % eval_every == 0:
                act = lambda obs: scaler.to_unit(self.model.predict(obs, deterministic=True)[0])  # noqa: E731
                res = evaluate_members(act, eval_env, scaler, 10, EvalConfig().seed, task.success_key)
                returns.append(float(res.return_mean[0]))
            return True

    model = TD3("MlpPolicy", env, learning_rate=3e-4, buffer_size=steps, learning_starts=learning_starts,
                batch_size=256, tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, policy_delay=2,
                action_noise=NormalActionNoise(np.zeros(n), 0.1 * np.ones(n)),  # SB3 adds it in [-1, 1] units
                target_policy_noise=0.2, target_noise_clip=0.5, policy_kwargs={"net_arch": [256, 256]},
                seed=seed, device="cpu", verbose=0)
    model.learn(total_timesteps=steps, callback=Evaluate())
    return np.array(returns)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="Pendulum-v1")
    ap.add_argument("--steps", type=int, default=12_000)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--learning-starts", type=int, default=2_000)
    ap.add_argument("--eval-every", type=int, default=2_000)
    ap.add_argument("--only", choices=["ours", "sb3"], default=None, help="run one side (to split over processes)")
    ap.add_argument("--hidden-matmul", choices=TD3Config.MATMUL_DTYPES, default="float32",
                    help="our hidden-to-hidden matmul dtype")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"{args.task}: {args.steps} steps, {args.seeds} seeds, warm-up {args.learning_starts}, "
          f"eval every {args.eval_every} (10 episodes), ours with {args.hidden_matmul} hidden matmuls", flush=True)
    results = {}
    if args.only in (None, "ours"):
        t0 = time.time()
        results["ours"] = run_ours(args.task, args.steps, args.seeds, args.learning_starts, args.eval_every,
                                   args.hidden_matmul)
        print(f"ours done in {time.time() - t0:.0f} s: curves {np.round(results['ours'], 1).tolist()}", flush=True)
    if args.only in (None, "sb3"):
        t0 = time.time()
        results["sb3"] = np.stack([run_sb3(args.task, args.steps, s, args.learning_starts, args.eval_every)
                                   for s in range(args.seeds)])
        print(f"sb3 done in {time.time() - t0:.0f} s: curves {np.round(results['sb3'], 1).tolist()}", flush=True)
    for name, r in results.items():
        final, best = r[:, -1], r.max(axis=1)
        print(f"{name:5s} final {np.round(final, 1).tolist()} mean {final.mean():.1f} +- {final.std(ddof=1):.1f} | "
              f"best mean {best.mean():.1f}")
    if len(results) == 2:
        a, b = results["ours"][:, -1], results["sb3"][:, -1]
        t = stats.ttest_ind(a, b, equal_var=False, alternative="less")
        print(f"Welch one-sided test H1 'ours final < sb3 final': t = {t.statistic:.2f}, p = {t.pvalue:.3f} "
              f"-> {'ours is worse (p < 0.05)' if t.pvalue < 0.05 else 'no evidence that ours is worse'}")


if __name__ == "__main__":
    main()
