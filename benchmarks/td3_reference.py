"""Our TD3 against stable-baselines3 TD3 with the same hyperparameters, several seeds, same eval protocol.

Both get their hyperparameters from one TD3Config (``qshaping train``'s flags and defaults: 256-256 MLPs,
Adam 3e-4, batch 256, gamma 0.99, tau 0.005, exploration noise 0.1, target noise 0.2 clipped 0.5, actor every
2 updates, the warm-up), and our observation scaling is switched off so the two implement the same
algorithm. Both are evaluated by the same code (eval.episodes deterministic episodes, fixed seeds). Ours runs
the seeds as one population (which equals single runs with those seeds; tested).

Usage: python benchmarks/td3_reference.py --task Pendulum-v1 --steps 12000 --seeds 3 [--learning-starts 2000]
    [--eval-every 2000] [--hidden-matmul bfloat16] [--only ours|sb3] [any TD3 option of `qshaping train`]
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
from qshaping.config import RunConfig
from qshaping.options import add_run_options, config_from_args
from qshaping.run import Trainer, read_metrics
from qshaping.tasks import get_task


def run_ours(cfg: RunConfig) -> np.ndarray:
    """Eval returns of our TD3, shape (seeds, n_evals)."""
    with tempfile.TemporaryDirectory() as d:
        Trainer.create(cfg, Path(d) / "run").train(progress=False)
        rows = read_metrics(Path(d) / "run")
    return np.array([[float(r["return_mean"]) for r in rows if int(r["member"]) == m] for m in range(cfg.population)])


def run_sb3(cfg: RunConfig, seed: int) -> np.ndarray:
    """Eval returns of stable-baselines3 TD3 for one seed, with ``cfg.td3``'s hyperparameters and our protocol."""
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    task, td3, ev = get_task(cfg.task), cfg.td3, cfg.eval
    env = task.make()
    n = env.action_space.shape[0]
    scaler = ActionScaler(env.action_space.low, env.action_space.high)
    eval_env = [task.make()]
    returns: list[float] = []

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % ev.every == 0:
                act = lambda obs: scaler.to_unit(self.model.predict(obs, deterministic=True)[0])  # noqa: E731
                res = evaluate_members(act, eval_env, scaler, ev.episodes, ev.seed, task.success_key)
                returns.append(float(res.return_mean[0]))
            return True

    if td3.actor_lr != td3.critic_lr or not td3.twin_critics or td3.n_step != 1:
        raise SystemExit("SB3's TD3 takes one learning rate, twin critics and 1-step targets")
    model = TD3("MlpPolicy", env, learning_rate=td3.actor_lr, buffer_size=min(td3.buffer_size, cfg.steps),
                learning_starts=td3.learning_starts, batch_size=td3.batch_size, tau=td3.tau, gamma=td3.gamma,
                train_freq=1, gradient_steps=1, policy_delay=td3.policy_delay,
                action_noise=NormalActionNoise(np.zeros(n), td3.exploration_noise * np.ones(n)),  # in [-1, 1] units
                target_policy_noise=td3.target_policy_noise, target_noise_clip=td3.target_noise_clip,
                policy_kwargs={"net_arch": list(td3.hidden)}, seed=seed, device="cpu", verbose=0)
    model.learn(total_timesteps=cfg.steps, callback=Evaluate())
    return np.array(returns)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_options(ap, exclude=("method", "population", "seed"))
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 (ours: one population of N)")
    ap.add_argument("--only", choices=["ours", "sb3"], default=None, help="run one side (to split over processes)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = config_from_args(args, method="td3", population=args.seeds, seed=0, **{"td3.scale_observations": False})
    print(f"{cfg.task}: {cfg.steps} steps, {args.seeds} seeds, warm-up {cfg.td3.learning_starts}, eval every "
          f"{cfg.eval.every} ({cfg.eval.episodes} episodes), ours with {cfg.td3.hidden_matmul} hidden matmuls",
          flush=True)
    results = {}
    if args.only in (None, "ours"):
        t0 = time.time()
        results["ours"] = run_ours(cfg)
        print(f"ours done in {time.time() - t0:.0f} s: curves {np.round(results['ours'], 1).tolist()}", flush=True)
    if args.only in (None, "sb3"):
        t0 = time.time()
        results["sb3"] = np.stack([run_sb3(cfg, s) for s in range(args.seeds)])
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
