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
from typing import Any, Mapping, Optional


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
    # n-step TD targets (1: TD3's one-step; > 1 is not in CleanRL's TD3, see docs/DEVIATIONS.md)
    n_step: int = 1
    buffer_size: int = 1_000_000
    learning_starts: int = 5_000
    # > 0: critic warm-up. The first actor_warmup TD updates move the critics (and all targets) only; without
    # shaping the actor keeps its initial weights and its Adam has taken no step when DPG starts (Eq. 2's
    # shaping steps are not TD updates and are not held). Off (0) in the reference TD3; a control for
    # Q-shaping's critic-only start (docs/benchmarks.md "The critic-only start").
    actor_warmup: int = 0
    # Scale observations to [-1, 1] by the task's finite observation bounds (see docs/DEVIATIONS.md).
    scale_observations: bool = True
    fused_adam: bool = True
    # dtype of the hidden-to-hidden matmuls: "float32" (reference) or "bfloat16" (faster on CPUs with AMX /
    # AVX512-BF16; input and output layers, weights, gradients and Adam stay fp32). See docs/DEVIATIONS.md.
    hidden_matmul: str = "float32"
    # LayerNorm after each hidden layer of the critics (off: CleanRL's TD3). See docs/DEVIATIONS.md.
    critic_layer_norm: bool = False

    MATMUL_DTYPES = ("float32", "bfloat16")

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
        _require(self.n_step >= 1, f"td3.n_step must be >= 1, got {self.n_step}")
        _require(self.buffer_size >= 1, f"td3.buffer_size must be >= 1, got {self.buffer_size}")
        _require(self.learning_starts >= 0, f"td3.learning_starts must be >= 0, got {self.learning_starts}")
        _require(self.actor_warmup >= 0, f"td3.actor_warmup must be >= 0, got {self.actor_warmup}")
        _require(self.hidden_matmul in self.MATMUL_DTYPES,
                 f"td3.hidden_matmul must be one of {self.MATMUL_DTYPES}, got {self.hidden_matmul!r}")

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
class ShapingConfig:
    """Q-shaping's phases (paper Algorithm 1, Eq. 1 and Eq. 2); see docs/shaping.md for the choices."""

    heuristic: str = "library"  # provider spec (see `qshaping.heuristics.providers`)
    at: tuple[int, ...] = (5_000,)  # per-agent steps at which shaping is applied (a schedule)
    q_shaping: bool = True
    policy_shaping: bool = True
    q_steps: int = 1_000  # gradient steps of Eq. 1
    q_mode: str = "mixed"  # "mixed": TD loss + q_weight * Eq. 1 each step; "sequential": Eq. 1 alone
    q_weight: float = 1.0
    q_target: str = "literal"  # "literal": the heuristic's Q; "advantage": critic's V(s) + heuristic Q
    policy_steps: int = 1_000  # gradient steps of Eq. 2
    lambda1: float = 1.0
    lambda2: float = 0.5
    bad_margin: float = 0.5  # Eq. 2's push-away term is clipped at this distance (in [-1, 1] action units)
    batch_size: int = 256  # heuristic triples per gradient step
    sync_targets: bool = True  # copy shaped networks into the target networks after shaping
    anneal_steps: int = 10_000  # keep Eq. 2 (and Eq. 1 if anneal_q) in the TD losses, weight 1 -> 0 over this
    # > 0: the annealed Eq. 2 is scaled by mean|Q(s, mu(s))| / anneal_q_balance (TD3+BC's alpha; 2.5 there),
    # so it keeps its weight against the DPG loss on tasks with large Q values; 0: unscaled
    anneal_q_balance: float = 0.0
    # True: the annealed actor term is the Q-filtered pull (docs/shaping.md): toward good actions only where
    # the critic rates them above mu(s), no push-away, scaled with alpha = anneal_q_balance (must be > 0)
    q_filter: bool = False
    # > 0: performance-gated annealing. After the hold, each member's annealing clock advances while its
    # recent training return (mean of its last 3 episodes) is at least this fraction of its return during
    # the hold (ref - (1 - gate) |ref|), and runs back (the anchor grows again, up to its weight at the
    # release) while it is below. 0: the anneal follows the step count alone. See docs/shaping.md.
    anneal_gate: float = 0.0
    # how many steps the gate's clock runs back per env step while the return is below (1: as fast as it runs on)
    anneal_gate_restore: float = 1.0
    # > 0: the trust check. Once a member has finished this many training episodes under its shaped, held
    # actor, their mean return is compared with its episodes before the first shaping phase (uniform random
    # actions with the default learning_starts). Unless it beats them by trust_margin standard deviations of
    # those returns, the member stops being shaped: its actor is released, its annealed terms drop to zero and
    # later shaping phases leave it alone, so plain TD3 takes over. 0: every member stays shaped.
    trust_episodes: int = 0
    trust_margin: float = 1.0
    # a member that fails the check gets its actor, actor target and actor Adam moments from before the
    # first shaping phase back, so TD3 does not have to unlearn the program's actions first
    trust_reset: bool = True
    anneal_q: bool = False  # annealing keeps Eq. 1 in the critic's loss too (default: Eq. 2 in the actor's only)
    actor_hold: int = 5_000  # after a shaping phase, this many TD3 updates move the critics only (actor held)
    hold_noise: float = 0.0  # > 0: exploration noise during the hold (default: td3.exploration_noise)
    # The post-shaping window: the first max(actor_hold, anneal_steps) updates after each shaping phase.
    # window_n_step > 0: the critics' TD targets in the window are n-step returns (the shaped policy's own
    # data, so its value propagates n times faster than with one-step backups); 0: td3.n_step throughout.
    window_n_step: int = 0
    # window_policy_delay > 0: TD3's policy delay (the actor and the targets move every k-th update) in the
    # window once the hold is over, so the critics track the released actor; 0: td3.policy_delay throughout.
    window_policy_delay: int = 0
    # When the hold ends, start the actor's Adam afresh (its moments were estimated on Eq. 2's small
    # gradients); tested on window-close, where it did not help (docs/shaping.md).
    release_fresh_adam: bool = False
    n_states: int = 2_000  # visited states handed to the heuristic program (pooled over members)
    retries: int = 2  # provider retries with error feedback
    samples: int = 1  # programs requested from the provider; the first that passes the contract is used

    Q_MODES = ("mixed", "sequential")
    Q_TARGETS = ("literal", "advantage")

    def __post_init__(self) -> None:
        object.__setattr__(self, "at", tuple(int(a) for a in self.at))
        _require(all(a >= 1 for a in self.at), f"shaping.at must be positive steps, got {self.at}")
        _require(self.q_mode in self.Q_MODES, f"shaping.q_mode must be one of {self.Q_MODES}, got {self.q_mode!r}")
        _require(self.q_target in self.Q_TARGETS,
                 f"shaping.q_target must be one of {self.Q_TARGETS}, got {self.q_target!r}")
        for name in ("q_steps", "policy_steps", "anneal_steps", "actor_hold", "retries", "window_n_step",
                     "window_policy_delay", "trust_episodes"):
            _require(getattr(self, name) >= 0, f"shaping.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("batch_size", "n_states", "samples"):
            _require(getattr(self, name) >= 1, f"shaping.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("q_weight", "lambda1", "lambda2", "bad_margin", "anneal_q_balance", "hold_noise",
                     "trust_margin"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v >= 0, f"shaping.{name} must be >= 0, got {v!r}")
        _require(math.isfinite(self.anneal_gate_restore) and self.anneal_gate_restore > 0,
                 f"shaping.anneal_gate_restore must be > 0, got {self.anneal_gate_restore!r}")
        _require(0.0 <= self.anneal_gate <= 1.0, f"shaping.anneal_gate must be in [0, 1], got {self.anneal_gate!r}")
        _require(not self.q_filter or self.anneal_q_balance > 0,
                 "shaping.q_filter needs shaping.anneal_q_balance > 0 (its alpha, e.g. 2.5)")


@dataclass(frozen=True)
class SelectionConfig:
    """High-performance agent selection: at per-agent step ``at``, keep the best ``keep`` members."""

    at: int = 15_000
    keep: int = 10

    def __post_init__(self) -> None:
        _require(self.at >= 1, f"selection.at must be >= 1, got {self.at}")
        _require(self.keep >= 1, f"selection.keep must be >= 1, got {self.keep}")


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
    shaping: Optional[ShapingConfig] = None  # required by method "qshaping"
    selection: Optional[SelectionConfig] = None  # any method: best `keep` of `population` at step `at`

    METHODS = ("td3", "ddpg", "qshaping")

    def __post_init__(self) -> None:
        _require(isinstance(self.task, str) and self.task != "", "task must be a non-empty string")
        _require(self.method in self.METHODS, f"method must be one of {self.METHODS}, got {self.method!r}")
        _require(self.steps >= 1, f"steps must be >= 1, got {self.steps}")
        _require(self.population >= 1, f"population must be >= 1, got {self.population}")
        _require(self.checkpoint_every >= 0, f"checkpoint_every must be >= 0, got {self.checkpoint_every}")
        _require(isinstance(self.seed, int) and self.seed >= 0, f"seed must be an integer >= 0, got {self.seed!r}")
        _require((self.method == "qshaping") == (self.shaping is not None),
                 "method 'qshaping' needs a shaping config, and only it takes one")
        if self.selection is not None:
            _require(self.selection.keep < self.population,
                     f"selection.keep ({self.selection.keep}) must be smaller than population ({self.population})")

    @property
    def checkpoint_interval(self) -> int:
        return self.checkpoint_every or self.eval.every


_NESTED = {"td3": TD3Config, "eval": EvalConfig, "shaping": ShapingConfig, "selection": SelectionConfig}


def _build(cls: type, data: Mapping[str, Any], where: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where} must be an object, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown key(s) in {where}: {', '.join(unknown)} (known: {', '.join(sorted(names))})")
    kwargs = {}
    for k, v in data.items():
        if where == "config" and k in _NESTED and v is not None:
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
