"""Command-line options generated from the configuration dataclasses: each option is declared once, in config.py.

Every field with help text in ``RunConfig``, ``TD3Config``, ``EvalConfig``, ``ShapingConfig`` and
``SelectionConfig`` becomes a flag (``--field-name``, or the name its ``opt(..., flag=...)`` gives; booleans get
``--x/--no-x``). A flag left out keeps the default of :func:`qshaping.recipes.default_config` (the dataclass
default under the task's recipe). ``--set SECTION.FIELD=VALUE`` sets any field, the experimental ones
included (they have no flag of their own: the main path does not read them).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import typing
from typing import Any, Iterator, Optional

from qshaping.config import (ConfigError, CrossQConfig, EvalConfig, ExperimentalConfig, PPOConfig, RewardDesignConfig,
                             RewardShapingConfig, RunConfig, SACConfig, SelectionConfig, ShapingConfig, TD3Config)
from qshaping.recipes import RECIPE_SECTIONS, RECIPES, default_config

SECTIONS: dict[str, type] = {"td3": TD3Config, "eval": EvalConfig, "shaping": ShapingConfig,
                             "reward_shaping": RewardShapingConfig, "reward_design": RewardDesignConfig,
                             "sac": SACConfig, "ppo": PPOConfig,
                             "crossq": CrossQConfig,
                             "selection": SelectionConfig, "experimental": ExperimentalConfig}
RUN_FIELDS = ("task", "method", "steps", "seed", "population", "checkpoint_every", "device")
FLAGGED = ("td3", "eval", "shaping", "reward_shaping", "reward_design", "sac", "ppo", "crossq", "selection")  # experimental: --set only
GROUPS = {"td3": "TD3 backbone (every method)", "eval": "evaluation", "shaping": "Q-shaping (method qshaping)",
          "reward_shaping": "reward shaping (method reward-shaping)",
          "reward_design": "LLM reward design (methods eureka and text2reward)",
          "sac": "SAC (method sac, stable-baselines3)", "ppo": "PPO (method ppo, stable-baselines3)",
          "crossq": "CrossQ (method crossq, sbx: the optional extra .[sbx])",
          "selection": "selection (Algorithm 1; any method with --keep)"}
SHARED = ("heuristic",)  # fields of several sections behind one flag (each method reads its own section)


def _fields(section: Optional[str]) -> Iterator[dataclasses.Field]:
    """The fields of a section (``None``: the run-level ones) that have help text, so a flag."""
    cls = RunConfig if section is None else SECTIONS[section]
    for f in dataclasses.fields(cls):
        if f.metadata.get("help") and (section is not None or f.name in RUN_FIELDS):
            yield f


def _type(section: Optional[str], f: dataclasses.Field) -> Any:
    """A field's annotation, resolved (config.py uses postponed evaluation, so ``f.type`` is a string)."""
    return typing.get_type_hints(RunConfig if section is None else SECTIONS[section])[f.name]


def flag_name(section: Optional[str], f: dataclasses.Field) -> str:
    """The flag of a field: ``--`` + its ``flag`` metadata, else the section's ``FLAG_PREFIX`` and its name."""
    prefix = getattr(SECTIONS[section], "FLAG_PREFIX", "") if section else ""
    return "--" + f.metadata.get("flag", prefix + f.name.replace("_", "-"))


def dest(section: Optional[str], f: dataclasses.Field) -> str:
    return f.name if section is None or f.name in SHARED else f"{section}.{f.name}"


def _default(section: Optional[str], f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()  # type: ignore[misc]


def _recipe_values(section: str, name: str) -> str:
    vals = [f"{r.name}: {getattr(r, section)[name]}" for r in RECIPES.values()
            if section in RECIPE_SECTIONS and name in getattr(r, section)]
    return f"; {', '.join(vals)}" if vals else ""


def _add(group: argparse._ArgumentGroup, section: Optional[str], f: dataclasses.Field) -> None:
    help_ = f"{f.metadata['help']} (default {_default(section, f)!r}" + \
        (_recipe_values(section, f.name) if section else "") + ")"
    kw: dict[str, Any] = dict(dest=dest(section, f), default=None, help=help_.replace("%", "%%"))
    hint = _type(section, f)
    if hint is bool:
        group.add_argument(flag_name(section, f), action=argparse.BooleanOptionalAction, **kw)
        return
    origin = typing.get_origin(hint)
    if origin is tuple:
        group.add_argument(flag_name(section, f), nargs="+", type=typing.get_args(hint)[0], metavar="N", **kw)
        return
    base = hint if origin is None else next(a for a in typing.get_args(hint) if a is not type(None))
    if f.name == "method":
        kw["choices"] = RunConfig.METHODS
    group.add_argument(flag_name(section, f), type=base, metavar=f.name.upper(), **kw)


def add_run_options(p: argparse.ArgumentParser, exclude: tuple[str, ...] = ()) -> None:
    """Every configuration flag, plus ``--no-selection`` and ``--set`` (``qshaping train`` and the benchmarks).

    ``exclude``: run-level fields a script sets itself (e.g. ``method``, ``population``)."""
    seen: set[str] = set()
    groups = [(None, p.add_argument_group("run"))] + [(s, p.add_argument_group(GROUPS[s])) for s in FLAGGED]
    for section, group in groups:
        for f in _fields(section):
            if section is None and f.name in exclude:
                continue
            name = flag_name(section, f)
            if name in seen and f.name in SHARED:
                continue
            if name in seen:
                raise AssertionError(f"two config fields share the flag {name}")
            seen.add(name)
            _add(group, section, f)
    p.add_argument("--no-selection", action="store_true", help="ablation: keep every member (no selection)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="set any config field, e.g. --set experimental.actor_warmup=1500 (repeatable)")


def parse_set(item: str) -> tuple[str, str, Any]:
    """``SECTION.FIELD=VALUE`` (``--set``) as (section, field, value): VALUE as JSON, else a plain string."""
    key, sep, raw = item.partition("=")
    section, _, name = key.partition(".")
    if not sep or section not in SECTIONS or not name:
        raise ConfigError(f"--set {item!r}: expected SECTION.FIELD=VALUE with SECTION one of {', '.join(SECTIONS)}")
    known = {f.name for f in dataclasses.fields(SECTIONS[section])}
    if name not in known:
        raise ConfigError(f"--set {item!r}: {section} has no field {name!r} (known: {', '.join(sorted(known))})")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw  # a plain string
    return section, name, value


def config_from_args(args: argparse.Namespace, **override: Any) -> RunConfig:
    """A validated RunConfig from the generated flags: recipe defaults under the given values.

    ``override`` replaces parsed values by destination (``method="qshaping"``, ``**{"shaping.at": (5000,)}``)."""
    args = argparse.Namespace(**{**vars(args), **override})
    given: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    for section in FLAGGED:
        for f in _fields(section):
            v = getattr(args, dest(section, f), None)
            if v is not None:
                given[section][f.name] = tuple(v) if isinstance(v, list) else v
    for item in getattr(args, "set", []) or []:
        section, name, value = parse_set(item)
        given[section][name] = value
    run = {k: getattr(args, k) for k in RUN_FIELDS if getattr(args, k, None) is not None}
    return default_config(run.pop("task", RunConfig.task), run.pop("method", "td3"), **run,
                          no_selection=getattr(args, "no_selection", False), **given)


MARKDOWN_INTRO = """# Options

Every option of `qshaping train` (the benchmark scripts take the same flags), its default, and the value of
the one recipe that differs from the defaults (`qshaping.recipes`: MetaWorld). Generated by
`qshaping options --markdown > docs/options.md`; a test checks that this page is current. Options without a
flag of their own are set with `--set SECTION.FIELD=VALUE`.
"""


def options_table(markdown: bool = False) -> str:
    """Every option: its flag, default and recipe values (``qshaping options``; docs/options.md)."""
    recipes = [r for r in RECIPES.values() if any(getattr(r, s) for s in RECIPE_SECTIONS)]
    lines = [MARKDOWN_INTRO, "| option | flag | default | " + " | ".join(r.name for r in recipes)
             + " | what it does |", "|---|---|---|" + "---|" * len(recipes) + "---|"] if markdown else []
    for section in (None, *SECTIONS):
        for f in _fields(section):
            recipe_cols = [str(getattr(r, section).get(f.name, "")) if section in RECIPE_SECTIONS else ""
                           for r in recipes]
            flag = flag_name(section, f) if section != "experimental" else f"--set experimental.{f.name}=V"
            key = dest(section, f)
            if markdown:
                lines.append(f"| `{key}` | `{flag}` | `{_default(section, f)!r}` | "
                             + " | ".join(f"`{c}`" if c else "" for c in recipe_cols)
                             + f" | {f.metadata['help'].replace('|', chr(92) + '|')} |")
            else:
                extra = "".join(f"  [{r.name}: {c}]" for r, c in zip(recipes, recipe_cols) if c)
                lines.append(f"{key:32s} {flag:36s} {_default(section, f)!r}{extra}\n    {f.metadata['help']}")
    return "\n".join(lines) + "\n"
