"""A tiny TD3 really learns a simple control task (Pendulum-scale learning lives in benchmarks/)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from qshaping.config import EvalConfig, RunConfig, TD3Config
from qshaping.run import Trainer, read_metrics
from qshaping.tasks import Task


class GoToTarget(gym.Env):
    """A point on a line must move to a target: obs (x, target), action = velocity in [-1, 1],
    reward -|x - target| per step, 20 steps. Random actions score about -15, the optimum about -3."""

    observation_space = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.goal, self.t = self.np_random.uniform(-1, 1, 2).astype(np.float32).tolist() + [0]
        return np.array([self.x, self.goal], np.float32), {}

    def step(self, action):
        self.x = float(np.clip(self.x + 0.2 * float(np.clip(action[0], -1, 1)), -2, 2))
        self.t += 1
        return (np.array([self.x, self.goal], np.float32), -abs(self.x - self.goal), False, self.t >= 20, {})


TOY = Task(id="toy:go-to-target", suite="test", maker=GoToTarget, obs_dim=2, act_dim=1,
           obs_descriptions=["position", "target"], act_descriptions=["velocity in [-1, 1]"],
           summary="move to the target", config_source=lambda: "", success_key=None, default_steps=2000,
           q_scale=20.0, max_episode_steps=20)


def test_tiny_td3_learns_a_simple_task(tmp_path):
    cfg = RunConfig(task=TOY.id, steps=3000, seed=0, td3=TD3Config(hidden=(32, 32), batch_size=64, learning_starts=500),
                    eval=EvalConfig(every=500, episodes=10))
    Trainer.create(cfg, tmp_path / "r", task=TOY).train()
    returns = [float(r["return_mean"]) for r in read_metrics(tmp_path / "r")]
    assert returns[0] < -8, returns  # the untrained policy is poor
    assert returns[-1] > -5, returns  # the trained one moves straight to the target
