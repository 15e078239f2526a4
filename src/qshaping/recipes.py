"""The one source of defaults: the dataclasses' own defaults, and one named recipe per task family that needs
other values. ``qshaping train``, ``heuristics verify``, ``demo`` and the benchmarks all build their
configuration with :func:`default_config`; ``qshaping options`` prints every default and every recipe.

- ``classic`` (Gymnasium classic control and MuJoCo, PyFlyt): ``TD3Config()`` and ``ShapingConfig()`` as they
  are; Q-shaping with a population of 20 that keeps 10 at 15,000 steps (the paper's Algorithm 1).
- ``metaworld``: re-shaping on the shaped policy's own states (4 phases), no Eq. 1 (the literal heuristic Q
  fights the TD targets there), a balanced Eq. 2 anchor whose annealing is gated on the training return; and a
  backbone with 20-step TD targets and policy delay 8 for every method alike (docs/algorithm.md, measured in
  docs/results.md). The reward-shaping baseline asks the program about the members' states at the same steps
  (``reward_shaping.relabel_at``), so both methods get the same number of program calls on their own states.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Optional

from qshaping.config import (ConfigError, CrossQConfig, EvalConfig, ExperimentalConfig, PPOConfig, RewardDesignConfig,
                             RewardShapingConfig, RunConfig, SACConfig, SelectionConfig, ShapingConfig, TD3Config)
from qshaping.tasks import Task, get_task


@dataclass(frozen=True)
class Recipe:
    """Fields that differ from the dataclass defaults on one task family (``td3`` for every method alike)."""

    name: str
    td3: Mapping[str, Any] = field(default_factory=dict)
    shaping: Mapping[str, Any] = field(default_factory=dict)
    reward_shaping: Mapping[str, Any] = field(default_factory=dict)


RECIPE_SECTIONS = ("td3", "shaping", "reward_shaping")  # the config sections a recipe may set
METAWORLD_PHASES = (5_000, 7_500, 10_000, 12_500)  # Q-shaping's phases; reward shaping relabels at the later ones
RECIPES: dict[str, Recipe] = {r.name: r for r in (
    Recipe("classic"),
    Recipe("metaworld", td3={"n_step": 20, "policy_delay": 8},
           shaping={"at": METAWORLD_PHASES, "q_shaping": False, "anneal_q_balance": 2.5, "anneal_gate": 0.8},
           reward_shaping={"relabel_at": METAWORLD_PHASES[1:]}),
)}
QSHAPING_POPULATION = 20  # Algorithm 1: 20 agents, the better half kept at SelectionConfig.at
# Baselines that are TD3 with a changed backbone (a named method, so that reports show them on their own).
METHOD_TD3: dict[str, Mapping[str, Any]] = {"td3-ln": {"critic_layer_norm": True}}
# LLM reward design: Eureka samples 16 programs per round (the dataclass default); Text2Reward writes one, zero-shot.
METHOD_REWARD_DESIGN: dict[str, Mapping[str, Any]] = {"text2reward": {"samples": 1}}


def recipe_for(task: Task) -> Recipe:
    """The recipe of ``task``'s family (``Task.recipe``)."""
    if task.recipe not in RECIPES:
        raise ConfigError(f"task {task.id} names an unknown recipe {task.recipe!r} (known: {', '.join(RECIPES)})")
    return RECIPES[task.recipe]


def default_config(task: str, method: str = "td3", *, steps: Optional[int] = None, seed: int = 0,
                   population: Optional[int] = None, td3: Mapping[str, Any] = (), eval: Mapping[str, Any] = (),
                   shaping: Mapping[str, Any] = (), reward_shaping: Mapping[str, Any] = (),
                   reward_design: Mapping[str, Any] = (), sac: Mapping[str, Any] = (), ppo: Mapping[str, Any] = (), crossq: Mapping[str, Any] = (),
                   selection: Mapping[str, Any] = (), no_selection: bool = False,
                   experimental: Mapping[str, Any] = (), checkpoint_every: int = 0,
                   device: str = RunConfig.device) -> RunConfig:
    """The configuration of a run: the dataclass defaults, then the task's recipe, then the given values.

    ``population`` defaults to 20 for Q-shaping (1 otherwise). Selection is on for a Q-shaping population
    (keep half) unless ``no_selection``; a baseline gets it when ``selection`` names ``keep``."""
    t = get_task(task)  # unknown tasks fail here, before anything is created
    recipe = recipe_for(t)
    backbone = dict(recipe.td3)
    if method == "ddpg":
        backbone.pop("policy_delay", None)  # DDPG updates its actor at every step by definition
    td3_cfg = (TD3Config.ddpg if method == "ddpg" else TD3Config)(**{**backbone, **METHOD_TD3.get(method, {}),
                                                                     **dict(td3)})
    qshaping = method == "qshaping"
    population = population or (QSHAPING_POPULATION if qshaping else 1)
    selection = dict(selection)
    sel = None
    if not no_selection and ((qshaping and population > 1) or "keep" in selection):
        sel = SelectionConfig(**{"keep": max(1, population // 2), **selection})
    return RunConfig(task=t.id, method=method, steps=t.default_steps if steps is None else steps, seed=seed,
                     population=population, td3=td3_cfg, eval=EvalConfig(**dict(eval)),
                     checkpoint_every=checkpoint_every, device=device,
                     shaping=ShapingConfig(**{**recipe.shaping, **dict(shaping)}) if qshaping else None,
                     reward_shaping=RewardShapingConfig(**{**recipe.reward_shaping, **dict(reward_shaping)}) if method == "reward-shaping" else None,
                     reward_design=RewardDesignConfig(**{**METHOD_REWARD_DESIGN.get(method, {}),
                                                         **dict(reward_design)})
                     if method in RunConfig.REWARD_DESIGN_METHODS else None,
                     sac=SACConfig(**dict(sac)) if method == "sac" else None,
                     ppo=PPOConfig(**dict(ppo)) if method == "ppo" else None,
                     crossq=CrossQConfig(**dict(crossq)) if method == "crossq" else None,
                     selection=sel, experimental=ExperimentalConfig(**dict(experimental)))
