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

from qshaping.devices import DeviceError, check_device_name


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range."""


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


def _set_layer_sizes(cfg: Any, name: str, label: str) -> None:
    """Check that ``cfg.<name>`` is a non-empty list of positive layer sizes and store it as a tuple of ints."""
    sizes = getattr(cfg, name)
    _require(len(sizes) >= 1 and all(int(h) > 0 for h in sizes),
             f"{label} must be a non-empty list of positive sizes, got {sizes!r}")
    object.__setattr__(cfg, name, tuple(int(h) for h in sizes))


def opt(default: Any = dataclasses.MISSING, help: str = "", flag: Optional[str] = None, *,
        factory: Any = dataclasses.MISSING) -> Any:
    """A config field with its help text (and its command-line name where it is not ``--field-name``).

    ``qshaping.options`` generates every command-line flag from these, so an option is declared once."""
    meta = {"help": help, **({"flag": flag} if flag else {})}
    if factory is not dataclasses.MISSING:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class TD3Config:
    """Hyperparameters of the (population) TD3 learner. DDPG is TD3 with its three changes switched off."""

    hidden: tuple[int, ...] = opt((256, 256), "hidden layer sizes of the actor and the critics")
    actor_lr: float = opt(3e-4, "actor learning rate (Adam)")
    critic_lr: float = opt(3e-4, "critic learning rate (Adam)")
    batch_size: int = opt(256, "replay minibatch size of a TD update")
    gamma: float = opt(0.99, "discount")
    tau: float = opt(0.005, "target network averaging rate")
    exploration_noise: float = opt(0.1, "std of the Gaussian exploration noise, in [-1, 1] action units")
    # TD3's three changes (Fujimoto et al. 2018); DDPG switches all three off.
    twin_critics: bool = opt(True, "clipped double Q (TD3)")
    target_policy_noise: float = opt(0.2, "target policy smoothing noise std (TD3)")
    target_noise_clip: float = opt(0.5, "clip of the target policy smoothing noise (TD3)")
    policy_delay: int = opt(2, "the actor and the targets move every K critic updates (TD3)")
    n_step: int = opt(1, "n-step TD targets (1: TD3's one-step; see docs/DEVIATIONS.md)")
    buffer_size: int = opt(1_000_000, "replay capacity per member (capped at the budget)")
    learning_starts: int = opt(5_000, "uniform random actions and no updates before this step (explore E1)")
    scale_observations: bool = opt(True, "scale observations to [-1, 1] by the task's finite bounds")
    fused_adam: bool = opt(True, "fused Adam kernels")
    hidden_matmul: str = opt("float32", "dtype of the hidden-to-hidden training matmuls: float32 or bfloat16 "
                                        "(faster on CPUs with AMX / AVX512-BF16; see docs/DEVIATIONS.md)")
    critic_layer_norm: bool = opt(False, "LayerNorm after each hidden layer of the critics")
    compile: str = opt("off", "torch.compile the TD and DPG losses (forward and backward): off, default, or "
                              "reduce-overhead (also CUDA graphs; --device cuda only); see docs/algorithm.md")

    MATMUL_DTYPES = ("float32", "bfloat16")
    COMPILE_MODES = ("off", "default", "reduce-overhead")

    def __post_init__(self) -> None:
        _set_layer_sizes(self, "hidden", "td3.hidden")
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
        _require(self.hidden_matmul in self.MATMUL_DTYPES,
                 f"td3.hidden_matmul must be one of {self.MATMUL_DTYPES}, got {self.hidden_matmul!r}")
        _require(self.compile in self.COMPILE_MODES,
                 f"td3.compile must be one of {self.COMPILE_MODES}, got {self.compile!r}")

    @staticmethod
    def ddpg(**overrides: Any) -> "TD3Config":
        """DDPG on the same backbone: one critic, no target smoothing, actor updated every step."""
        base = dict(twin_critics=False, target_policy_noise=0.0, target_noise_clip=0.0, policy_delay=1)
        base.update(overrides)
        return TD3Config(**base)


@dataclass(frozen=True)
class EvalConfig:
    """When and how each member is evaluated (deterministic policy, separate envs, fixed seeds)."""

    every: int = opt(5_000, "evaluate every N per-agent steps", "eval-every")
    episodes: int = opt(10, "episodes per evaluation", "eval-episodes")
    seed: int = opt(10_000, "evaluation episode k of every evaluation is reset with this seed + k", "eval-seed")

    def __post_init__(self) -> None:
        _require(self.every >= 1, f"eval.every must be >= 1, got {self.every}")
        _require(self.episodes >= 1, f"eval.episodes must be >= 1, got {self.episodes}")


HEURISTIC_HELP = "heuristic provider: library | file:PATH | openai[:MODEL] | local | replay:DIR | corrupt:KIND:SPEC"


@dataclass(frozen=True)
class ShapingConfig:
    """Q-shaping (paper Algorithm 1, Eq. 1 and Eq. 2). ``ShapingConfig()`` is what ``qshaping train`` runs on a
    classic task; ``qshaping.recipes`` holds the one other recipe (MetaWorld). See docs/algorithm.md."""

    heuristic: str = opt("library", HEURISTIC_HELP, "heuristic")
    at: tuple[int, ...] = opt((5_000,), "per-agent steps at which every member is shaped", "shape-at")
    q_shaping: bool = opt(True, "Q-network shaping (Eq. 1); --no-q-shaping is the ablation")
    policy_shaping: bool = opt(True, "policy-network shaping (Eq. 2); --no-policy-shaping is the ablation")
    q_steps: int = opt(1_000, "gradient steps of Eq. 1 (each mixed with a TD step on the replay data)")
    policy_steps: int = opt(1_000, "gradient steps of Eq. 2")
    lambda1: float = opt(1.0, "Eq. 2's pull toward good actions")
    lambda2: float = opt(0.5, "Eq. 2's push away from bad actions")
    bad_margin: float = opt(0.5, "Eq. 2's push-away is clipped at this distance (in [-1, 1] action units)")
    batch_size: int = opt(256, "heuristic triples per shaping gradient step", "shaping-batch-size")
    actor_hold: int = opt(5_000, "after each shaping phase, this many TD updates move the critics only")
    anneal_steps: int = opt(10_000, "after shaping, Eq. 2 stays in the actor loss with weight 1 -> 0 over this")
    anneal_q_balance: float = opt(0.0, "> 0: the annealed Eq. 2 is scaled by mean|Q(s, mu(s))| / ALPHA "
                                       "(TD3+BC's balance, 2.5 there); 0: unscaled")
    anneal_gate: float = opt(0.0, "> 0: the annealing clock runs back while a member's recent training return "
                                  "is below this fraction of its return during the hold; 0: by step count")
    trust_episodes: int = opt(3, "trust check: after N training episodes under the shaped, held actor, a member "
                                 "that does not beat its random-action episodes by --trust-margin std is no "
                                 "longer shaped and gets its pre-shaping actor back; 0: off")
    trust_margin: float = opt(1.0, "the trust check's margin, in std of the returns before shaping")
    n_states: int = opt(2_000, "visited states handed to the heuristic program (pooled over members)")
    retries: int = opt(2, "provider retries with error feedback")
    samples: int = opt(1, "programs requested from the provider; the first that passes the contract is used")

    def __post_init__(self) -> None:
        object.__setattr__(self, "at", tuple(int(a) for a in self.at))
        _require(len(self.at) >= 1 and all(a >= 1 for a in self.at),
                 f"shaping.at must be positive steps, got {self.at}")
        for name in ("q_steps", "policy_steps", "anneal_steps", "actor_hold", "retries", "trust_episodes"):
            _require(getattr(self, name) >= 0, f"shaping.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("batch_size", "n_states", "samples"):
            _require(getattr(self, name) >= 1, f"shaping.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lambda1", "lambda2", "bad_margin", "anneal_q_balance", "trust_margin"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v >= 0, f"shaping.{name} must be >= 0, got {v!r}")
        _require(0.0 <= self.anneal_gate <= 1.0, f"shaping.anneal_gate must be in [0, 1], got {self.anneal_gate!r}")


@dataclass(frozen=True)
class RewardShapingConfig:
    """The reward-shaping baseline (``qshaping.reward_shaping``): the same heuristic's triples, as a bonus
    ``weight * (1 - gamma) * Q_hat(s, a)`` on every training step of the run (evaluation: the true reward)."""

    heuristic: str = opt("library", HEURISTIC_HELP, "heuristic")  # one --heuristic flag for both methods
    weight: float = opt(1.0, "weight of the reward bonus", "rs-weight")
    n_states: int = opt(2_000, "states handed to the program at each labelling (the first: those of the "
                               "learning_starts random-action steps)", "rs-n-states")
    k: int = opt(8, "nearest triples in the bonus's Q estimate", "rs-k")
    support: float = opt(3.0, "distance (in bandwidths) at which a lone triple's estimate halves", "rs-support")
    relabel_at: tuple[int, ...] = opt((), "per-agent steps at which the program labels the members' visited states "
                                          "again and the bonus is refit on every set so far (the MetaWorld recipe: "
                                          "Q-shaping's re-shaping steps)", "rs-relabel-at")

    def __post_init__(self) -> None:
        object.__setattr__(self, "relabel_at", tuple(int(a) for a in self.relabel_at))
        _require(all(a >= 1 for a in self.relabel_at) and list(self.relabel_at) == sorted(set(self.relabel_at)),
                 f"reward_shaping.relabel_at must be increasing positive steps, got {self.relabel_at}")
        _require(math.isfinite(self.weight), f"reward_shaping.weight must be finite, got {self.weight!r}")
        for name in ("n_states", "k"):
            _require(getattr(self, name) >= 1, f"reward_shaping.{name} must be >= 1, got {getattr(self, name)}")
        _require(math.isfinite(self.support) and self.support > 0,
                 f"reward_shaping.support must be > 0, got {self.support!r}")


REWARD_HELP = "reward program provider: library | file:PATH | openai[:MODEL] | local | replay:DIR | corrupt:KIND:SPEC"


@dataclass(frozen=True)
class RewardDesignConfig:
    """LLM reward design on our TD3 backbone (``qshaping.reward_design.method``; methods ``eureka`` and
    ``text2reward``): each round asks the provider for ``samples`` reward programs, trains one population member
    per program for ``candidate_steps`` steps, and keeps the best by the task's own metric (success rate, else
    the true return); after ``rounds`` rounds the best program trains the run's members for the full budget.
    Eureka's defaults: 16 samples, and 1 round in the paper's comparison (docs/baselines.md)."""

    FLAG_PREFIX = "reward-"
    reward: str = opt("library", REWARD_HELP, "reward")
    samples: int = opt(16, "reward programs asked for per round (K; Eureka: 16; text2reward's default: 1, "
                           "Text2Reward's zero-shot program)")
    rounds: int = opt(1, "rounds (R); round r > 1 sends the round before's best program with its reward "
                         "reflection (per-component statistics and the training outcome)")
    candidate_steps: int = opt(10_000, "per-agent env steps each candidate trains before the comparison "
                                       "(must exceed td3.learning_starts)")

    def __post_init__(self) -> None:
        for name in ("samples", "rounds", "candidate_steps"):
            _require(getattr(self, name) >= 1, f"reward_design.{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True)
class SACConfig:
    """stable-baselines3's SAC with CleanRL's continuous-control settings (``sac_continuous_action.py``): 256-256,
    batch 256, gamma 0.99, tau 0.005, automatic entropy tuning; 5,000 random steps like our TD3. SB3 takes one
    learning rate for actor and critics (CleanRL: 3e-4 and 1e-3) and updates the actor every step (CleanRL:
    every 2nd, twice): docs/DEVIATIONS.md."""

    FLAG_PREFIX = "sac-"
    hidden: tuple[int, ...] = opt((256, 256), "hidden layer sizes of the actor and the critics")
    learning_rate: float = opt(3e-4, "learning rate of actor, critics and entropy coefficient (Adam)")
    batch_size: int = opt(256, "replay minibatch size")
    gamma: float = opt(0.99, "discount")
    tau: float = opt(0.005, "target network averaging rate")
    buffer_size: int = opt(1_000_000, "replay capacity (capped at the budget)")
    learning_starts: int = opt(5_000, "uniform random actions and no updates before this step")
    ent_coef: str = opt("auto", "entropy coefficient: auto (tuned to the target entropy -act_dim) or a number")
    scale_observations: bool = opt(True, "scale observations to [-1, 1] by the task's finite bounds, as our TD3")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _require(self.batch_size >= 1 and self.buffer_size >= 1 and self.learning_starts >= 0,
                 "sac.batch_size and sac.buffer_size must be >= 1, sac.learning_starts >= 0")
        _require(0.0 <= self.gamma < 1.0 and 0.0 < self.tau <= 1.0, "sac.gamma must be in [0, 1), sac.tau in (0, 1]")


@dataclass(frozen=True)
class CrossQConfig:
    """sbx's CrossQ (Bhatt et al. 2024; ``pip install -e ".[sbx]"``) with its published defaults: batch-renormalised
    critics of sbx's default width (1024-1024), a 256-256 actor, no target networks, learning rate 1e-3, actor
    every 3rd update; 5,000 random steps like our TD3."""

    FLAG_PREFIX = "crossq-"
    critic_hidden: tuple[int, ...] = opt((1024, 1024), "hidden layer sizes of the critics (sbx's default)")
    actor_hidden: tuple[int, ...] = opt((256, 256), "hidden layer sizes of the actor (sbx's default)")
    learning_rate: float = opt(1e-3, "learning rate (Adam)")
    batch_size: int = opt(256, "replay minibatch size")
    gamma: float = opt(0.99, "discount")
    policy_delay: int = opt(3, "the actor moves every K critic updates")
    buffer_size: int = opt(1_000_000, "replay capacity (capped at the budget)")
    learning_starts: int = opt(5_000, "uniform random actions and no updates before this step")
    scale_observations: bool = opt(True, "scale observations to [-1, 1] by the task's finite bounds, as our TD3")

    def __post_init__(self) -> None:
        _require(self.batch_size >= 1 and self.buffer_size >= 1 and self.learning_starts >= 0
                 and self.policy_delay >= 1, "crossq sizes must be >= 1 (learning_starts >= 0)")
        for name in ("critic_hidden", "actor_hidden"):
            _set_layer_sizes(self, name, f"crossq.{name}")


@dataclass(frozen=True)
class PPOConfig:
    """stable-baselines3's PPO with CleanRL's MuJoCo settings (``ppo_continuous_action.py``): separate 64-64 tanh
    actor and critic, 2,048 steps per rollout, 10 epochs of minibatches of 64, gamma 0.99, GAE 0.95, clip 0.2,
    no entropy bonus, value coefficient 0.5, gradient norm 0.5, learning rate annealed linearly to 0, and
    observations and rewards normalised (SB3's VecNormalize, clipped at 10, as CleanRL's wrappers)."""

    FLAG_PREFIX = "ppo-"
    hidden: tuple[int, ...] = opt((64, 64), "hidden layer sizes of the actor and the critic (tanh)")
    learning_rate: float = opt(3e-4, "initial learning rate (Adam)")
    anneal_lr: bool = opt(True, "anneal the learning rate linearly to 0 over the budget")
    n_steps: int = opt(2_048, "env steps per rollout")
    batch_size: int = opt(64, "minibatch size")
    n_epochs: int = opt(10, "epochs over each rollout")
    gamma: float = opt(0.99, "discount")
    gae_lambda: float = opt(0.95, "GAE lambda")
    clip_range: float = opt(0.2, "policy ratio clip")
    ent_coef: float = opt(0.0, "entropy bonus")
    vf_coef: float = opt(0.5, "value loss coefficient")
    max_grad_norm: float = opt(0.5, "gradient norm clip")
    normalize: bool = opt(True, "normalise observations and rewards (running statistics, clipped at 10)")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _require(self.n_steps >= 1 and self.batch_size >= 1 and self.n_epochs >= 1,
                 "ppo.n_steps, ppo.batch_size and ppo.n_epochs must be >= 1")


@dataclass(frozen=True)
class SelectionConfig:
    """High-performance agent selection: at per-agent step ``at``, keep the best ``keep`` members."""

    at: int = opt(15_000, "per-agent step of the selection", "select-at")
    keep: int = opt(10, "members kept by the selection (default: half the population)", "keep")

    def __post_init__(self) -> None:
        _require(self.at >= 1, f"selection.at must be >= 1, got {self.at}")
        _require(self.keep >= 1, f"selection.keep must be >= 1, got {self.keep}")


@dataclass(frozen=True)
class ExperimentalConfig:
    """Research variants outside the main path (``qshaping.experimental``); set with ``--set experimental.K=V``.

    A variant stays here until a measurement earns it a default; one that did not help is deleted (the research
    log in notebook/ keeps its table and the commit that ran it)."""

    actor_warmup: int = opt(0, "critic warm-up: the first N TD updates move the critics (and all targets) only; a "
                               "control for Q-shaping's critic-only start (docs/results.md)")
    gate_clock_cap: bool = opt(False, "gated anneal (shaping.anneal_gate > 0): cap each member's anneal clock at "
                                      "shaping.anneal_steps, so a member that falls below the gate after its "
                                      "anneal has ended gets Eq. 2 back at once (from weight 0, growing as the "
                                      "clock runs back) instead of after as many steps below the gate as its "
                                      "clock ran past anneal_steps")

    def __post_init__(self) -> None:
        _require(self.actor_warmup >= 0, f"experimental.actor_warmup must be >= 0, got {self.actor_warmup}")


# config.json's layout version. Version 1 (no "config_version" key) is every folder written before the
# main-path refactoring; GUARD_COMMIT is the last commit that resumes it.
CONFIG_VERSION = 2
LAST_COMMIT_FOR_VERSION = {1: "5afc4c1bf128"}


@dataclass(frozen=True)
class RunConfig:
    """One run: a task, a method, a population, a budget of per-agent env steps, and one master seed."""

    task: str = opt("Pendulum-v1", "task id (`qshaping tasks`), or gym:ID for any Gymnasium Box task")
    method: str = opt("td3", "the method: td3, td3-ln (LayerNorm critics), ddpg, qshaping, reward-shaping, sac, ppo, "
                             "crossq, eureka or text2reward")
    steps: int = opt(20_000, "per-agent env steps (default: the task's budget)")
    seed: int = opt(0, "master seed; member p draws every stream from seed + p")
    population: int = opt(1, "members (default: 20 for qshaping, else 1)")
    td3: TD3Config = opt(help="the TD3 backbone", factory=TD3Config)
    eval: EvalConfig = opt(help="the evaluation protocol", factory=EvalConfig)
    checkpoint_every: int = opt(0, "checkpoint every N steps (0: at every evaluation)")
    device: str = opt("cpu", "where networks, optimisers and replay live: auto (cuda if torch sees a GPU, else "
                             "cpu), cpu, cuda or cuda:N; envs step on the CPU (docs/algorithm.md, Devices)")
    shaping: Optional[ShapingConfig] = opt(None, "Q-shaping's phases (method qshaping only)")
    reward_shaping: Optional[RewardShapingConfig] = opt(None, "the reward bonus (method reward-shaping only)")
    reward_design: Optional[RewardDesignConfig] = opt(None, "LLM reward design (methods eureka and text2reward)")
    sac: Optional[SACConfig] = opt(None, "stable-baselines3's SAC (method sac only)")
    ppo: Optional[PPOConfig] = opt(None, "stable-baselines3's PPO (method ppo only)")
    crossq: Optional[CrossQConfig] = opt(None, "sbx's CrossQ (method crossq only)")
    selection: Optional[SelectionConfig] = opt(None, "keep the best `keep` of the population at step `at`")
    experimental: ExperimentalConfig = opt(help="research variants", factory=ExperimentalConfig)
    config_version: int = CONFIG_VERSION

    METHODS = ("td3", "td3-ln", "ddpg", "qshaping", "reward-shaping", "sac", "ppo", "crossq", "eureka", "text2reward")
    REWARD_DESIGN_METHODS = ("eureka", "text2reward")

    def __post_init__(self) -> None:
        _require(self.config_version == CONFIG_VERSION,
                 f"config_version {self.config_version!r} is not this qshaping's ({CONFIG_VERSION})")
        _require(isinstance(self.task, str) and self.task != "", "task must be a non-empty string")
        _require(self.method in self.METHODS, f"method must be one of {self.METHODS}, got {self.method!r}")
        _require(self.steps >= 1, f"steps must be >= 1, got {self.steps}")
        _require(self.population >= 1, f"population must be >= 1, got {self.population}")
        _require(self.checkpoint_every >= 0, f"checkpoint_every must be >= 0, got {self.checkpoint_every}")
        _require(isinstance(self.seed, int) and self.seed >= 0, f"seed must be an integer >= 0, got {self.seed!r}")
        try:
            check_device_name(self.device)
        except DeviceError as e:
            raise ConfigError(str(e)) from None
        _require((self.method == "qshaping") == (self.shaping is not None),
                 "method 'qshaping' needs a shaping config, and only it takes one")
        for method, section in (("reward-shaping", "reward_shaping"), ("sac", "sac"), ("ppo", "ppo"),
                                ("crossq", "crossq")):
            _require((self.method == method) == (getattr(self, section) is not None),
                     f"method {method!r} needs a {section} config, and only it takes one")
        _require((self.method in self.REWARD_DESIGN_METHODS) == (self.reward_design is not None),
                 f"methods {' and '.join(self.REWARD_DESIGN_METHODS)} need a reward_design config, and only they "
                 f"take one")
        if self.reward_design is not None:
            _require(self.reward_design.candidate_steps > self.td3.learning_starts,
                     f"reward_design.candidate_steps ({self.reward_design.candidate_steps}) must exceed "
                     f"td3.learning_starts ({self.td3.learning_starts}): a candidate must train to be compared")
        if self.reward_shaping is not None and self.reward_shaping.relabel_at:
            _require(self.reward_shaping.relabel_at[0] > self.td3.learning_starts,
                     f"reward_shaping.relabel_at ({self.reward_shaping.relabel_at}) must come after "
                     f"td3.learning_starts ({self.td3.learning_starts}): the first set labels those steps' states")
        if self.selection is not None:
            _require(self.selection.keep < self.population,
                     f"selection.keep ({self.selection.keep}) must be smaller than population ({self.population})")

    @property
    def checkpoint_interval(self) -> int:
        return self.checkpoint_every or self.eval.every


_NESTED = {"td3": TD3Config, "eval": EvalConfig, "shaping": ShapingConfig, "reward_shaping": RewardShapingConfig,
           "reward_design": RewardDesignConfig, "sac": SACConfig, "ppo": PPOConfig, "crossq": CrossQConfig, "selection": SelectionConfig,
           "experimental": ExperimentalConfig}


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
    version = data.get("config_version", 1) if isinstance(data, dict) else None
    if version != CONFIG_VERSION:
        last = LAST_COMMIT_FOR_VERSION.get(version)
        raise ConfigError(f"{path} has config version {version}; this qshaping reads version {CONFIG_VERSION}"
                          + (f". Commit {last} is the last that resumes it: check it out to continue that run"
                             if last else ""))
    return run_config_from_dict(data)
