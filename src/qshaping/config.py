"""Run configuration as frozen, typed dataclasses.

Every run folder stores its configuration as ``config.json``; :func:`run_config_from_dict` rebuilds it and
refuses unknown keys or bad values with a message that names the field. Defaults follow CleanRL's TD3
(``docs/DEVIATIONS.md`` lists where we differ and why).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range."""


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


@dataclass(frozen=True)
class TD3Config:
    """Hyperparameters of the (population) TD3 learner. DDPG is TD3 with its three changes switched off."""

    hidden: tuple[int, ...] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    exploration_noise: float = 0.1
    # TD3's three changes (Fujimoto et al. 2018); DDPG switches all three off.
    twin_critics: bool = True
    target_policy_noise: float = 0.2
    target_noise_clip: float = 0.5
    policy_delay: int = 2
    buffer_size: int = 1_000_000
    learning_starts: int = 5_000
    # Scale observations to [-1, 1] by the task's finite observation bounds (see docs/DEVIATIONS.md).
    scale_observations: bool = True
    fused_adam: bool = True

    def __post_init__(self) -> None:
        _require(len(self.hidden) >= 1 and all(int(h) > 0 for h in self.hidden),
                 f"td3.hidden must be a non-empty list of positive sizes, got {self.hidden!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        for name in ("actor_lr", "critic_lr"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v > 0, f"td3.{name} must be > 0, got {v!r}")
        _require(self.batch_size >= 1, f"td3.batch_size must be >= 1, got {self.batch_size}")
        _require(0.0 <= self.gamma < 1.0, f"td3.gamma must be in [0, 1), got {self.gamma}")
        _require(0.0 < self.tau <= 1.0, f"td3.tau must be in (0, 1], got {self.tau}")
        for name in ("exploration_noise", "target_policy_noise", "target_noise_clip"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v >= 0, f"td3.{name} must be >= 0, got {v!r}")
        _require(self.policy_delay >= 1, f"td3.policy_delay must be >= 1, got {self.policy_delay}")
        _require(self.buffer_size >= 1, f"td3.buffer_size must be >= 1, got {self.buffer_size}")
        _require(self.learning_starts >= 0, f"td3.learning_starts must be >= 0, got {self.learning_starts}")

    @staticmethod
    def ddpg(**overrides: Any) -> "TD3Config":
        """DDPG on the same backbone: one critic, no target smoothing, actor updated every step."""
        base = dict(twin_critics=False, target_policy_noise=0.0, target_noise_clip=0.0, policy_delay=1)
        base.update(overrides)
        return TD3Config(**base)


@dataclass(frozen=True)
class EvalConfig:
    """When and how each member is evaluated (deterministic policy, separate envs, fixed seeds)."""

    every: int = 5_000
    episodes: int = 10
    seed: int = 10_000  # eval episode k of every evaluation is reset with seed + k

    def __post_init__(self) -> None:
        _require(self.every >= 1, f"eval.every must be >= 1, got {self.every}")
        _require(self.episodes >= 1, f"eval.episodes must be >= 1, got {self.episodes}")


@dataclass(frozen=True)
class RunConfig:
    """One run: a task, a method, a population, a budget of per-agent env steps, and one master seed."""

    task: str = "Pendulum-v1"
    method: str = "td3"
    steps: int = 20_000  # per-agent env steps
    seed: int = 0
    population: int = 1
    td3: TD3Config = field(default_factory=TD3Config)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint_every: int = 0  # 0: at every evaluation

    METHODS = ("td3", "ddpg", "qshaping")

    def __post_init__(self) -> None:
        _require(isinstance(self.task, str) and self.task != "", "task must be a non-empty string")
        _require(self.method in self.METHODS, f"method must be one of {self.METHODS}, got {self.method!r}")
        _require(self.steps >= 1, f"steps must be >= 1, got {self.steps}")
        _require(self.population >= 1, f"population must be >= 1, got {self.population}")
        _require(self.checkpoint_every >= 0, f"checkpoint_every must be >= 0, got {self.checkpoint_every}")
        _require(isinstance(self.seed, int) and self.seed >= 0, f"seed must be an integer >= 0, got {self.seed!r}")

    @property
    def checkpoint_interval(self) -> int:
        return self.checkpoint_every or self.eval.every


_NESTED = {"td3": TD3Config, "eval": EvalConfig}


def _build(cls: type, data: Mapping[str, Any], where: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where} must be an object, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown key(s) in {where}: {', '.join(unknown)} (known: {', '.join(sorted(names))})")
    kwargs = {}
    for k, v in data.items():
        if where == "config" and k in _NESTED:
            v = _build(_NESTED[k], v, k)
        kwargs[k] = v
    try:
        return cls(**kwargs)
    except TypeError as e:  # wrong types that dataclasses cannot coerce
        raise ConfigError(f"bad value in {where}: {e}") from e


def run_config_from_dict(data: Mapping[str, Any]) -> RunConfig:
    """Rebuild a :class:`RunConfig` from plain data; unknown keys and bad values raise :class:`ConfigError`."""
    return _build(RunConfig, data, "config")


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """Plain JSON-able dict of a (nested) config dataclass."""
    d = dataclasses.asdict(cfg)
    return json.loads(json.dumps(d))  # tuples -> lists, same as a JSON round trip


def save_config(cfg: RunConfig, path: Path) -> None:
    """Write ``cfg`` as pretty JSON."""
    Path(path).write_text(json.dumps(config_to_dict(cfg), indent=2, sort_keys=True) + "\n")


def load_config(path: Path) -> RunConfig:
    """Read a config.json written by :func:`save_config`; malformed files raise :class:`ConfigError`."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"cannot read config {path}: {e}") from e
    return run_config_from_dict(data)
