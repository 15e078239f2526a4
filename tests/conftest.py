"""Shared fixtures: tiny TD3 configs so the suite runs in minutes on 2 CPU cores."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest
import torch

os.environ.setdefault("OMP_NUM_THREADS", "1")
torch.set_num_threads(1)

import gymnasium as gym  # noqa: E402

from qshaping.config import EvalConfig, RunConfig, TD3Config  # noqa: E402
from qshaping.tasks import Task  # noqa: E402


BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load_benchmark(name: str):
    """The script ``benchmarks/<name>.py`` as a module (``benchmarks/`` on sys.path while it loads, for the
    scripts' shared modules); ``name`` may name a subfolder (``diagnostics/replay_segments``)."""
    sys.path.insert(0, str(BENCHMARKS))
    try:
        spec = importlib.util.spec_from_file_location(f"{name.replace('/', '_')}_under_test", BENCHMARKS / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    finally:
        sys.path.remove(str(BENCHMARKS))


def pendulum_task() -> Task:
    """A hand-built Pendulum-v1 task (the registry is not needed for these tests)."""
    return Task(id="Pendulum-v1", suite="gymnasium", maker=lambda: gym.make("Pendulum-v1"), obs_dim=3, act_dim=1,
                obs_descriptions=("cos(theta)", "sin(theta)", "angular velocity"),
                act_descriptions=("torque in [-2, 2]",), summary="Swing the pendulum up.",
                config_source=lambda: "", success_key=None, default_steps=1000, q_scale=100.0,
                max_episode_steps=200)


def tiny_config(**overrides) -> RunConfig:
    """A run small enough for a unit test: 16-16 networks, short warm-up, frequent evaluation."""
    td3 = TD3Config(hidden=(16, 16), batch_size=16, learning_starts=100, **overrides.pop("td3", {}))
    base = dict(task="Pendulum-v1", method="td3", steps=600, seed=3, population=1, td3=td3,
                eval=EvalConfig(every=200, episodes=2), checkpoint_every=100)
    base.update(overrides)
    return RunConfig(**base)


@pytest.fixture
def tiny():
    return tiny_config


class Crash(Exception):
    """Stands for a process killed mid-run (kill -9 is tested for real in test_train.py)."""


def crash_training(trainer, at_step: int) -> None:
    """Train ``trainer`` until it is about to take step ``at_step``, then 'crash' (nothing is saved then)."""
    from qshaping.run import Trainer

    real_step = Trainer.step

    def step(self):
        if self.t == at_step:
            raise Crash()
        real_step(self)

    Trainer.step = step
    try:
        trainer.train()
    except Crash:
        return
    finally:
        Trainer.step = real_step
    raise AssertionError(f"the run finished before step {at_step}")
