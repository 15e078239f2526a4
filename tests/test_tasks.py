"""Tests of the task registry: the 20 tasks, their envs, descriptions, determinism, and gym:ID."""

from __future__ import annotations

import functools
import inspect
import pickle
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from qshaping.tasks import Task, TaskError, get_task, registry, task_ids
from qshaping.tasks.wrappers import fmt_range

GYMNASIUM = ["Pendulum-v1", "MountainCarContinuous-v0", "InvertedPendulum-v5", "Reacher-v5", "Hopper-v5",
             "Walker2d-v5", "HalfCheetah-v5", "Humanoid-v5"]
METAWORLD = ["door-close", "drawer-open", "window-close", "sweep-into", "reach", "button-press", "door-open",
             "drawer-close", "window-open"]
PYFLYT = ["QuadX-Hover-v4", "QuadX-Waypoints-v4", "Fixedwing-Waypoints-v3"]
ALL = GYMNASIUM + METAWORLD + PYFLYT
SUITE = {**{t: "gymnasium" for t in GYMNASIUM}, **{t: "metaworld" for t in METAWORLD},
         **{t: "pyflyt" for t in PYFLYT}}
DETERMINISM_STEPS = 40


@functools.lru_cache(maxsize=None)
def _action_sequence(task_id: str, n: int) -> np.ndarray:
    """A fixed sequence of random actions inside the task's native bounds."""
    low, high = get_task(task_id).action_bounds()
    rng = np.random.default_rng(1234)
    return rng.uniform(low, high, size=(n, low.shape[0])).astype(np.float32)


def _rollout(env: gym.Env, seed: int, actions: np.ndarray) -> list[tuple[Any, ...]]:
    """Reset with ``seed``, apply ``actions`` until the episode ends; every (obs, reward, flags) on the way."""
    obs, _ = env.reset(seed=seed)
    trace: list[tuple[Any, ...]] = [(obs.copy(),)]
    for action in actions:
        obs, reward, terminated, truncated, _ = env.step(action)
        trace.append((obs.copy(), reward, terminated, truncated))
        if terminated or truncated:
            break
    return trace


def _same(a: list[tuple[Any, ...]], b: list[tuple[Any, ...]]) -> bool:
    """Bit-identical traces (observations compared byte for byte, rewards and flags exactly)."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if x[0].tobytes() != y[0].tobytes() or x[1:] != y[1:]:
            return False
    return True


# ----------------------------------------------------------------------------------------------- registry
def test_registry_lists_the_twenty_tasks_in_order() -> None:
    assert task_ids() == ALL


def test_task_factories_do_not_build_envs(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_make(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("a task factory built an env")

    monkeypatch.setattr(gym, "make", no_make)
    for task_id in task_ids():
        task = registry._REGISTRY[task_id]()  # the factory itself, bypassing the cache
        assert isinstance(task, Task) and task.id == task_id


def test_unknown_task_raises_a_helpful_error() -> None:
    with pytest.raises(TaskError) as err:
        get_task("door-closee")
    message = str(err.value)
    assert "door-closee" in message and "door-close" in message and "gym:" in message


# ----------------------------------------------------------------------------------------------- per task
@pytest.mark.parametrize("task_id", ALL)
def test_task_metadata(task_id: str) -> None:
    task = get_task(task_id)
    assert task.id == task_id and task.suite == SUITE[task_id]
    assert len(task.obs_descriptions) == task.obs_dim and len(task.act_descriptions) == task.act_dim
    for lines in (task.obs_descriptions, task.act_descriptions):
        assert all(isinstance(line, str) and line.strip() for line in lines)
        assert len(set(lines)) == len(lines), "descriptions must be distinct"
    text = task.description()
    assert all(f"obs[{i}]: {d}" in text for i, d in enumerate(task.obs_descriptions))
    assert all(f"action[{i}]: {d}" in text for i, d in enumerate(task.act_descriptions))
    assert len(task.summary) > 200
    assert task.default_steps > 0 and task.q_scale > 0 and task.max_episode_steps > 0
    expected_key = {"metaworld": "success"}.get(task.suite)
    if task_id in ("QuadX-Waypoints-v4", "Fixedwing-Waypoints-v3"):
        expected_key = "env_complete"
    assert task.success_key == expected_key
    copy = pickle.loads(pickle.dumps(task))  # tasks travel to worker processes
    assert copy.id == task.id and copy.obs_descriptions == task.obs_descriptions


@pytest.mark.parametrize("task_id", ALL)
def test_config_source_is_the_installed_configuration(task_id: str) -> None:
    text = get_task(task_id).config_source()
    assert isinstance(text, str) and len(text) > 1000
    if task_id in ("Pendulum-v1", "MountainCarContinuous-v0"):
        assert "class " in text and "def step" in text
    elif SUITE[task_id] == "gymnasium":
        assert "<mujoco" in text and "<actuator>" in text
    elif SUITE[task_id] == "metaworld":
        assert "def compute_reward" in text and "<mujoco" in text
    else:
        assert "def compute_term_trunc_reward" in text


@pytest.mark.parametrize("task_id", ALL)
def test_env_spaces_steps_and_determinism(task_id: str) -> None:
    task = get_task(task_id)
    env = task.make()
    fresh = task.make()
    try:
        obs_space, act_space = env.observation_space, env.action_space
        assert isinstance(obs_space, gym.spaces.Box) and obs_space.dtype == np.float32
        assert obs_space.shape == (task.obs_dim,)
        assert isinstance(act_space, gym.spaces.Box) and act_space.shape == (task.act_dim,)
        assert np.all(act_space.low < act_space.high)
        assert env.spec is not None and env.spec.max_episode_steps == task.max_episode_steps
        for i, line in enumerate(task.act_descriptions):  # native range named in each action line
            assert fmt_range(act_space.low[i], act_space.high[i]) in line, (i, line)
        assert np.array_equal(task.action_bounds()[0], act_space.low)

        actions = _action_sequence(task_id, DETERMINISM_STEPS)
        first = _rollout(env, 7, actions)
        assert all(step[0].dtype == np.float32 and step[0].shape == (task.obs_dim,) for step in first)
        assert all(np.all(np.isfinite(step[0])) for step in first)
        assert all(isinstance(step[1], float) for step in first[1:])
        again = _rollout(env, 7, actions)  # same env, after a previous episode
        other = _rollout(fresh, 7, actions)  # a freshly made env
        assert _same(first, again), "reset(seed) + same actions differ in the same env"
        assert _same(first, other), "reset(seed) + same actions differ in a fresh env"
    finally:
        env.close()
        fresh.close()


@pytest.mark.parametrize("task_id", GYMNASIUM + ["QuadX-Waypoints-v4", "Fixedwing-Waypoints-v3"])
def test_reset_seed_changes_the_start(task_id: str) -> None:
    env = get_task(task_id).make()
    try:
        a, _ = env.reset(seed=1)
        b, _ = env.reset(seed=2)
        assert not np.array_equal(a, b)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", METAWORLD)
def test_metaworld_info_config_and_seeded_placement(task_id: str) -> None:
    task = get_task(task_id)
    env = task.make()
    try:
        a, _ = env.reset(seed=1)
        b, _ = env.reset(seed=2)
        assert not np.array_equal(a, b), "the placement is drawn from the reset seed"
        np.random.seed(99)  # it depends on nothing else: not NumPy's global state, not earlier resets
        other = task.make()
        try:
            other.reset(seed=5)
            assert np.array_equal(other.reset(seed=1)[0], a)
        finally:
            other.close()
        low, high = env.observation_space.low, env.observation_space.high
        assert np.all(low[36:] < high[36:]), "goal bounds must not be degenerate"
        _, _, _, _, info = env.step(np.zeros(4, dtype=np.float32))
        assert task.success_key in info
        unwrapped = env.unwrapped
        config = task.config_source()
        assert Path(unwrapped.model_name).name in config
        env_class = type(unwrapped).__mro__[1]  # goal_observable subclasses the task's env class
        assert Path(inspect.getsourcefile(env_class)).name in config
    finally:
        env.close()


def test_metaworld_truncates_at_500_steps() -> None:
    task = get_task("reach")
    env = task.make()
    try:
        env.reset(seed=0)
        zero = np.zeros(4, dtype=np.float32)
        for step in range(1, task.max_episode_steps + 1):
            _, _, terminated, truncated, _ = env.step(zero)
            assert not terminated
            assert truncated == (step == task.max_episode_steps), step
    finally:
        env.close()


def test_pendulum_truncates_at_its_time_limit() -> None:
    task = get_task("Pendulum-v1")
    env = task.make()
    try:
        env.reset(seed=0)
        for step in range(1, task.max_episode_steps + 1):
            _, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
            assert not terminated and truncated == (step == task.max_episode_steps)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", ["QuadX-Hover-v4", "QuadX-Waypoints-v4"])
def test_pyflyt_quadx_truncates_at_nominal_length(task_id: str) -> None:
    """A simple altitude-holding controller survives; truncation comes at 400 / 300, not PyFlyt's 402 / 302."""
    task = get_task(task_id)
    env = task.make()
    try:
        obs, _ = env.reset(seed=0)
        for step in range(1, task.max_episode_steps + 1):
            thrust = np.clip(0.36 + 0.3 * (1.0 - obs[12]) - 0.3 * obs[9], 0.0, 0.8)
            action = np.array([-0.5 * obs[0], -0.5 * obs[1], -0.5 * obs[2], thrust], dtype=np.float32)
            obs, _, terminated, truncated, info = env.step(action)
            assert not terminated, f"the test controller crashed at step {step}"
            assert truncated == (step == task.max_episode_steps), step
        assert "env_complete" in info
    finally:
        env.close()


def test_actions_are_cast_to_float32_and_clipped_to_native_bounds() -> None:
    task = get_task("Pendulum-v1")
    env = task.make()
    try:
        traces = []
        for action in (np.array([2.0]), np.array([7.5]), np.array([2.0], dtype=np.float64)):
            env.reset(seed=3)
            traces.append(env.step(action)[:2])
        assert all(t[0].tobytes() == traces[0][0].tobytes() and t[1] == traces[0][1] for t in traces)
        env.reset(seed=3)
        with pytest.raises(ValueError):
            env.step(np.array([np.nan]))
    finally:
        env.close()
    fixedwing = get_task("Fixedwing-Waypoints-v3").make()
    try:
        fixedwing.reset(seed=0)
        fixedwing.step(np.array([3.0, -3.0, 2.0, 5.0]))  # PyFlyt asserts on out-of-range commands
    finally:
        fixedwing.close()


def test_humanoid_descriptions_name_bodies_and_joints() -> None:
    task = get_task("Humanoid-v5")
    lines = task.obs_descriptions
    assert "right_knee joint angle" in lines[11]
    assert lines[22].startswith("torso linear velocity along world x")
    assert lines[45].startswith("torso body: rotational inertia I_xx")
    assert lines[175].startswith("torso body: angular velocity about world x")
    assert "abdomen_z" in lines[253]
    assert lines[347].startswith("left_lower_arm body: external (contact) force along world z")
    assert "abdomen_y" in task.act_descriptions[0]


# ----------------------------------------------------------------------------------------------- gym:ID
def test_generic_gym_task_works() -> None:
    task = get_task("gym:MountainCarContinuous-v0")
    assert task.id == "gym:MountainCarContinuous-v0" and (task.obs_dim, task.act_dim) == (2, 1)
    assert task.max_episode_steps == 999 and task.q_scale > 0
    assert task.obs_descriptions[0].startswith("observation component 0 (no description available)")
    assert "[-1, 1]" in task.act_descriptions[0]
    assert "class Continuous_MountainCarEnv" in task.config_source()
    env = task.make()
    try:
        obs, _ = env.reset(seed=0)
        assert obs.dtype == np.float32 and obs.shape == (2,)
        obs, reward, *_ = env.step(np.array([0.5], dtype=np.float32))
        assert obs.dtype == np.float32 and isinstance(reward, float)
    finally:
        env.close()


def test_generic_gym_task_rejects_discrete_actions() -> None:
    with pytest.raises(TaskError, match="Box"):
        get_task("gym:CartPole-v1")


def test_generic_gym_task_rejects_unknown_ids() -> None:
    with pytest.raises(TaskError, match="NoSuchEnv-v0"):
        get_task("gym:NoSuchEnv-v0")
