"""Shared pieces of the task suites: the float32 wrapper every task env ends with, and small helpers.

:class:`Float32BoxEnv` is the outermost wrapper of every env a :class:`~qshaping.tasks.base.Task` makes. It

* exposes a float32 ``Box`` observation space of shape ``(obs_dim,)`` and returns float32 observations (the
  inner env may produce float64; the cast is exact up to float32 rounding and therefore deterministic);
* exposes a float32 ``Box`` action space with the inner env's *native* bounds (no rescaling); an incoming
  action is cast to float32 first, then to the inner env's action dtype and clipped to the inner bounds. So a
  run that stores its actions as float32 replays them bit-identically, and an action never leaves the native
  range (PyFlyt's fixed-wing model asserts on out-of-range commands);
* returns the reward as a Python float and the flags as Python bools.

The helpers format numeric ranges the same way in every description, read configuration files from installed
packages without importing them, and compute the discounted horizon used for ``q_scale``.
"""

from __future__ import annotations

import importlib.util
import inspect
import math
from pathlib import Path
from typing import Any, Optional

import gymnasium as gym
import numpy as np

from qshaping.tasks.base import TaskError

GAMMA = 0.99
"""Discount factor that ``q_scale`` values are computed for (the TD3 default of this project)."""


class Float32BoxEnv(gym.Wrapper):
    """Float32 ``Box`` observation and action spaces over an env with 1-D ``Box`` spaces, in native units.

    Args:
        env: the env to wrap; its action space must be a 1-D ``Box``.
        observation_space: the ``Box`` whose bounds describe the observations, when the inner env's declared
            space is wrong (MetaWorld declares zero bounds for the goal it shows); defaults to the inner one.
    """

    def __init__(self, env: gym.Env, observation_space: Optional[gym.spaces.Box] = None) -> None:
        super().__init__(env)
        obs_space = env.observation_space if observation_space is None else observation_space
        act_space = env.action_space
        for kind, space in (("observation", obs_space), ("action", act_space)):
            if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
                raise TaskError(f"{kind} space {space} is not a 1-D Box; qshaping needs flat continuous spaces")
        self.observation_space = gym.spaces.Box(
            low=np.asarray(obs_space.low, dtype=np.float32),
            high=np.asarray(obs_space.high, dtype=np.float32),
            shape=obs_space.shape,
            dtype=np.float32,
        )
        self.action_space = gym.spaces.Box(
            low=np.asarray(act_space.low, dtype=np.float32),
            high=np.asarray(act_space.high, dtype=np.float32),
            shape=act_space.shape,
            dtype=np.float32,
        )
        self._inner_dtype = np.dtype(act_space.dtype)
        self._inner_low = np.asarray(act_space.low, dtype=self._inner_dtype)
        self._inner_high = np.asarray(act_space.high, dtype=self._inner_dtype)

    def _observation(self, obs: Any) -> np.ndarray:
        return np.array(obs, dtype=np.float32, copy=True).reshape(self.observation_space.shape)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict[str, Any]] = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the inner env with ``seed``; returns the float32 observation and the info dict."""
        obs, info = self.env.reset(seed=seed, options=options)
        return self._observation(obs), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Step with a native-unit action (cast to float32, then clipped to the native bounds)."""
        act32 = np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        if not np.all(np.isfinite(act32)):
            raise ValueError(f"action {act32!r} has non-finite components")
        inner = np.clip(act32.astype(self._inner_dtype), self._inner_low, self._inner_high)
        obs, reward, terminated, truncated, info = self.env.step(inner)
        return self._observation(obs), float(reward), bool(terminated), bool(truncated), info


def discounted_horizon(steps: int, gamma: float = GAMMA) -> float:
    """Sum of ``gamma**t`` for ``t < steps``: the discounted weight of a constant per-step reward."""
    return (1.0 - gamma**steps) / (1.0 - gamma)


def q_scale_from(per_step: float, steps: int, gamma: float = GAMMA) -> float:
    """``per_step`` reward magnitude times the discounted horizon of ``steps`` steps, rounded to 2 digits."""
    value = abs(per_step) * discounted_horizon(steps, gamma)
    if value <= 0:
        return 1.0
    digits = 1 - int(math.floor(math.log10(value)))
    return float(round(value, digits))


def fmt_num(x: float) -> str:
    """A bound as it appears in descriptions: 6 significant digits, ``inf`` spelled out."""
    x = float(x)
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.6g}"


def fmt_range(low: float, high: float) -> str:
    """``[low, high]`` formatted with :func:`fmt_num` (the form tests look for in action descriptions)."""
    return f"[{fmt_num(low)}, {fmt_num(high)}]"


def package_dir(package: str) -> Path:
    """Folder of an installed package, found without importing it."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise TaskError(f"package {package!r} is not installed")
    return Path(list(spec.submodule_search_locations)[0])


def read_package_files(package: str, relative_paths: list[str]) -> str:
    """Text of files inside an installed package, each preceded by a header line that names it."""
    root = package_dir(package)
    parts = []
    for rel in relative_paths:
        path = root / rel
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise TaskError(f"cannot read {package}/{rel}: {exc}") from exc
        parts.append(f"# ===== {package}/{rel} =====\n{text}")
    return "\n\n".join(parts)


def class_source(obj: object) -> str:
    """Python source of the file that defines ``obj`` (a class or function), with a header line; a note if the
    source is unavailable."""
    name = f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"
    try:
        path = inspect.getsourcefile(obj)  # type: ignore[arg-type]
        if path is None:
            raise TypeError("no source file")
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, TypeError) as exc:
        return f"# Source of {name} is not available here ({exc})."
    return f"# ===== {getattr(obj, '__module__', '?')} ({Path(path).name}) =====\n{text}"
