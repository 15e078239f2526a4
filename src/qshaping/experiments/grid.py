"""The experiment grid: tasks x methods x seeds (x heuristic providers x ablation variants) from a TOML preset.

A **cell** is one run folder, ``<out>/runs/<cell-name>/``, built by :func:`qshaping.methods.open_run`, so a
cell that was killed resumes from its checkpoint and a finished one (``status.json`` says complete) is skipped.
Next to the run's own files the cell keeps ``grid_cell.json``: its key, its place in the grid and every attempt
(start, end, wall time, host, error). A failing cell is tried at most ``1 + retries`` times; a failure never
stops the others. The results store (``<out>/results.sqlite``, :mod:`qshaping.experiments.store`) indexes
the cells and can be rebuilt from the folders.

Backends: ``local`` is a process pool (``concurrent.futures``) sized to the cores, one torch thread per process,
one cell per process; ``ray`` submits the same cell function as Ray tasks to an existing cluster
(``--address auto``), with the run folders on a path every node sees. The driver alone writes the store.

Presets live in ``qshaping/experiments/presets/`` (``smoke``, ``cpu-small``, ``baselines-4task``, ``ablation``,
``paper``); any TOML file of the same form works (docs/experiments.md describes the keys).
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import importlib.util
import json
import os
import signal
import socket
import sys
import time
import tomllib
import traceback
from argparse import Namespace
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional, Sequence

from qshaping.config import ConfigError, RunConfig, config_to_dict, load_config, run_config_from_dict
from qshaping.fileio import atomic_write_text

PRESET_DIR = Path(__file__).resolve().parent / "presets"
SPEEDS = PRESET_DIR / "speeds.toml"
CELL_FILE = "grid_cell.json"
GRID_FILE = "grid.json"
STORE_FILE = "results.sqlite"
CELL_LOCK = "cell.lock"  # in a cell's run folder: flock-ed by the process that trains it
LOCK_FILE = "grid.lock"  # exists while a driver runs the grid: {"pid", "host", "started"}
HEURISTIC_METHODS = ("qshaping", "reward-shaping")  # methods that take a heuristic provider (add eureka, ...)
OPTIONAL_METHOD_MODULES = {"crossq": "sbx"}  # a method run only where this module imports
DEFAULT_VARIANT = "default"
NO_PROVIDER = "-"


class GridError(ValueError):
    """A preset that cannot be expanded (unknown key, task, method, bad override): nothing has run yet."""


# ---------------------------------------------------------------------------------------------- preset
@dataclass(frozen=True)
class Variant:
    """An ablation setting: extra cells of ``methods`` (on ``tasks``, or every task) with these overrides."""

    name: str
    label: str = ""
    methods: tuple[str, ...] = ()
    tasks: tuple[str, ...] = ()
    set: Mapping[str, Any] = field(default_factory=dict)
    population: Optional[int] = None
    keep: Optional[int] = None
    no_selection: bool = False


@dataclass(frozen=True)
class Preset:
    """A grid as its TOML file says (see docs/experiments.md for every key)."""

    name: str
    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: int = 1
    description: str = ""
    base_seed: int = 0
    seed_stride: int = 100
    providers: tuple[str, ...] = ("library",)
    retries: int = 1
    compare: str = "qshaping"
    budget: Mapping[str, int] = field(default_factory=dict)
    set: Mapping[str, Any] = field(default_factory=dict)
    method: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    variants: tuple[Variant, ...] = ()
    references: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    optional_methods: tuple[str, ...] = ()
    skipped_methods: tuple[str, ...] = ()  # optional methods left out here (their package does not import)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (``grid.json``), enough to rebuild the preset with :func:`preset_from_dict`."""
        return json.loads(json.dumps(dataclasses.asdict(self)))


PRESET_KEYS = {f.name for f in dataclasses.fields(Preset)} | {"variant"}
METHOD_KEYS = {"population", "keep", "no_selection", "seeds", "set"}
VARIANT_KEYS = {f.name for f in dataclasses.fields(Variant)}


def preset_names() -> list[str]:
    """The shipped presets (TOML files of the presets folder, without the shared tables)."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml") if p.stem not in ("speeds", "references"))


def resolve_preset_path(name_or_file: str) -> Path:
    """A shipped preset's path, or the given TOML file; :class:`GridError` names the shipped ones otherwise."""
    path = Path(name_or_file)
    if path.suffix == ".toml" and path.is_file():
        return path
    shipped = PRESET_DIR / f"{name_or_file}.toml"
    if shipped.is_file():
        return shipped
    raise GridError(f"no preset {name_or_file!r}: give a TOML file or one of {', '.join(preset_names())}")


def _method_available(method: str) -> bool:
    module = OPTIONAL_METHOD_MODULES.get(method)
    return module is None or importlib.util.find_spec(module) is not None


def load_preset(name_or_file: str) -> Preset:
    """Read and check a preset (shipped name or TOML path); its reference table is read in too."""
    path = resolve_preset_path(name_or_file)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise GridError(f"{path}: not valid TOML: {e}") from e
    refs = data.get("references", {})
    if isinstance(refs, str):
        ref_path = (path.parent / refs) if not Path(refs).is_absolute() else Path(refs)
        if not ref_path.is_file():
            ref_path = PRESET_DIR / refs
        try:
            refs = tomllib.loads(ref_path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise GridError(f"{path}: cannot read its references {ref_path}: {e}") from e
    data["references"] = refs
    return preset_from_dict(data, where=str(path))


def preset_from_dict(data: Mapping[str, Any], where: str = "preset") -> Preset:
    """A :class:`Preset` from plain data (a TOML file's or ``grid.json``'s), every key and name checked."""
    unknown = sorted(set(data) - PRESET_KEYS)
    if unknown:
        raise GridError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(PRESET_KEYS))})")
    for key in ("name", "tasks", "methods"):
        if key not in data:
            raise GridError(f"{where}: missing key {key!r}")
    raw_variants = list(data.get("variant", [])) + list(data.get("variants", []))
    variants = []
    for v in raw_variants:
        bad = sorted(set(v) - VARIANT_KEYS)
        if bad or "name" not in v:
            raise GridError(f"{where}: a [[variant]] needs a name and takes {', '.join(sorted(VARIANT_KEYS))}"
                            + (f" (unknown: {', '.join(bad)})" if bad else ""))
        variants.append(Variant(**{**v, "methods": tuple(v.get("methods", ())), "tasks": tuple(v.get("tasks", ()))}))
    if len({v.name for v in variants} | {DEFAULT_VARIANT}) != len(variants) + 1:
        raise GridError(f"{where}: variant names must be unique and not {DEFAULT_VARIANT!r}")
    for m, opts in dict(data.get("method", {})).items():
        bad = sorted(set(opts) - METHOD_KEYS)
        if bad:
            raise GridError(f"{where}: [method.{m}] takes {', '.join(sorted(METHOD_KEYS))} (unknown: {', '.join(bad)})")
    optional = tuple(data.get("optional_methods", ()))
    methods = list(data["methods"])
    skipped = list(data.get("skipped_methods", ()))
    if "skipped_methods" not in data:
        for m in optional:
            (methods if _method_available(m) else skipped).append(m)
    for m in methods:
        if m not in RunConfig.METHODS:
            raise GridError(f"{where}: unknown method {m!r} (known: {', '.join(RunConfig.METHODS)})")
    kw = {k: v for k, v in data.items() if k not in ("variant", "variants", "methods", "skipped_methods")}
    preset = Preset(**{**kw, "tasks": tuple(data["tasks"]), "methods": tuple(dict.fromkeys(methods)),
                       "providers": tuple(data.get("providers", ("library",))), "variants": tuple(variants),
                       "optional_methods": optional, "skipped_methods": tuple(skipped)})
    if preset.seeds < 1 or preset.seed_stride < 1 or preset.retries < 0:
        raise GridError(f"{where}: seeds and seed_stride must be >= 1, retries >= 0")
    return preset


# ----------------------------------------------------------------------------------------------- cells
@dataclass(frozen=True)
class Cell:
    """One run of the grid: where it sits (task, method, variant, provider, seed) and its full config."""

    task: str
    method: str
    variant: str
    provider: str
    seed: int
    config: RunConfig
    same_as: Optional[str] = None  # a variant whose config equals another cell's: that cell's key (not run twice)

    @property
    def key(self) -> str:
        """``task/method/variant/provider/s<seed>``: the cell's identity in the store and the report."""
        return f"{self.task}/{self.method}/{self.variant}/{self.provider}/s{self.seed}"

    @property
    def dirname(self) -> str:
        """The run folder's name under ``<out>/runs/`` (the key with unsafe characters replaced)."""
        return "".join(c if c.isalnum() or c in "-_." else "_" for c in self.key.replace("/", "__"))

    @property
    def group(self) -> str:
        """The curve a cell belongs to: ``method``, plus ``[variant]`` and ``{provider}`` where not the default."""
        g = self.method
        if self.variant != DEFAULT_VARIANT:
            g += f"[{self.variant}]"
        if self.provider not in (NO_PROVIDER, "library"):
            g += f"{{{self.provider}}}"
        return g


def budget_for(preset: Preset, task: str) -> int:
    """Per-agent steps of ``task``: its own ``[budget]`` entry, else its suite's, else the task's default."""
    from qshaping.tasks import get_task

    t = get_task(task)
    return int(preset.budget.get(task, preset.budget.get(t.suite, t.default_steps)))


def _set_items(values: Mapping[str, Any]) -> list[str]:
    """``{"td3.hidden": [64, 64]}`` -> ``["td3.hidden=[64, 64]"]`` (the ``--set`` form, parsed by options.py)."""
    return [f"{k}={json.dumps(v)}" for k, v in values.items()]


def cell_config(preset: Preset, task: str, method: str, seed: int, provider: str,
                variant: Optional[Variant] = None) -> RunConfig:
    """The RunConfig of one cell: the task's recipe, then the preset's ``set``, the method's and the variant's."""
    from qshaping.options import config_from_args

    mopts = dict(preset.method.get(method, {}))
    sets = {**preset.set, **mopts.get("set", {}), **(variant.set if variant else {})}
    population = (variant.population if variant and variant.population else None) or mopts.get("population")
    keep = (variant.keep if variant and variant.keep else None) or mopts.get("keep")
    no_selection = bool((variant and variant.no_selection) or mopts.get("no_selection", False))
    override: dict[str, Any] = {}
    if keep is not None and not no_selection:
        override["selection.keep"] = int(keep)
    args = Namespace(task=task, method=method, steps=budget_for(preset, task), seed=seed, population=population,
                     no_selection=no_selection, set=_set_items(sets),
                     heuristic=provider if method in HEURISTIC_METHODS else None)
    try:
        return config_from_args(args, **override)
    except (ConfigError, TypeError) as e:
        raise GridError(f"cell {task}/{method}/{variant.name if variant else DEFAULT_VARIANT}: {e}") from e


def config_hash(cfg: RunConfig) -> str:
    """First 12 hex digits of the SHA-256 of the config's sorted JSON (the store's ``config_hash``)."""
    return hashlib.sha256(json.dumps(config_to_dict(cfg), sort_keys=True).encode()).hexdigest()[:12]


def expand(preset: Preset) -> list[Cell]:
    """Every cell of the preset, in a stable order (task, method, variant, provider, seed).

    Cell ``i`` of a method has the master seed ``base_seed + i * seed_stride``; its members use the seeds
    after it (``member p = seed + p``), so the stride must exceed every population. A variant whose config
    equals another cell's (e.g. "without Eq. 1" under the MetaWorld recipe, which has no Eq. 1) is kept with
    ``same_as`` set and is not run twice."""
    from qshaping.tasks import TaskError, get_task

    for task in preset.tasks:
        try:
            get_task(task)
        except TaskError as e:
            raise GridError(str(e)) from e
    cells: list[Cell] = []
    by_hash: dict[str, str] = {}
    variants: list[Optional[Variant]] = [None, *preset.variants]
    for task in preset.tasks:
        for method in preset.methods:
            for variant in variants:
                if variant is not None and (method not in (variant.methods or (preset.compare,))
                                            or (variant.tasks and task not in variant.tasks)):
                    continue
                providers = preset.providers if method in HEURISTIC_METHODS else (NO_PROVIDER,)
                seeds = int(preset.method.get(method, {}).get("seeds", preset.seeds))
                for provider in providers:
                    for i in range(seeds):
                        seed = preset.base_seed + i * preset.seed_stride
                        cfg = cell_config(preset, task, method, seed, provider, variant)
                        if cfg.population > preset.seed_stride:
                            raise GridError(f"{task}/{method}: population {cfg.population} exceeds seed_stride "
                                            f"{preset.seed_stride}: members of different seeds would coincide")
                        cell = Cell(task, method, variant.name if variant else DEFAULT_VARIANT, provider, seed, cfg)
                        h = config_hash(cfg)
                        if h in by_hash:
                            cell = dataclasses.replace(cell, same_as=by_hash[h])
                        else:
                            by_hash[h] = cell.key
                        cells.append(cell)
    return cells


# ------------------------------------------------------------------------------------------------ cost
def cell_env_steps(cfg: RunConfig) -> int:
    """Training env steps of a run, every member counted (dropped ones up to the selection step)."""
    P, T = cfg.population, cfg.steps
    if cfg.selection is None:
        return P * T
    at = min(cfg.selection.at, T)
    return P * at + cfg.selection.keep * (T - at)


def load_speeds(path: Path = SPEEDS) -> dict[str, dict[str, float]]:
    """The steps/s table (``presets/speeds.toml``): ``{"suite": {...}, "method": {...}}``."""
    return tomllib.loads(Path(path).read_text())


@dataclass(frozen=True)
class CostEstimate:
    """What a grid will take: cells, env steps (members included) and hours, total and per suite."""

    cells: int
    to_run: int
    duplicates: int  # variant cells whose config is another cell's (run once)
    env_steps: int
    hours: float
    workers: int
    by_suite: Mapping[str, tuple[int, int, float]]  # suite -> (cells, env steps, hours with `workers`)
    measured: Mapping[str, float]  # "suite/method" -> measured steps/s used instead of the table

    @staticmethod
    def _time(hours: float) -> str:
        return f"{hours:.1f} h" if hours >= 1 else f"{hours * 60:.1f} min"

    def format(self) -> str:
        """The lines ``grid run`` prints before it starts."""
        dup = f", {self.duplicates} with another cell's config (run once)" if self.duplicates else ""
        lines = [f"{self.cells} cells ({self.to_run} to run{dup}), {self.env_steps:,} env steps (every member counted), "
                 f"about {self._time(self.hours)} with {self.workers} worker(s) on this machine"]
        for suite, (n, steps, h) in sorted(self.by_suite.items()):
            lines.append(f"  {suite:10s} {n:4d} cells  {steps:>13,} env steps  {self._time(h):>9s}")
        src = "steps/s from presets/speeds.toml" + (
            f"; measured in this grid: {', '.join(f'{k} {v:.0f}' for k, v in sorted(self.measured.items()))}"
            if self.measured else "")
        lines.append(f"  ({src})")
        return "\n".join(lines)


def estimate_cost(cells: Sequence[Cell], workers: int, done: Iterable[str] = (),
                  measured: Optional[Mapping[str, float]] = None, speeds: Optional[Mapping[str, Any]] = None
                  ) -> CostEstimate:
    """Env steps and hours of the cells not in ``done``; rates from ``measured`` ("suite/method" -> steps/s of
    this grid's finished cells) where given, else from the speeds table. Hours assume ``workers`` processes
    running side by side at the one-process rate (measured: two one-thread processes ~130 steps/s together)."""
    from qshaping.tasks import get_task

    speeds = speeds or load_speeds()
    measured = dict(measured or {})
    done = set(done)
    by_suite: dict[str, list[float]] = {}
    total_steps, seconds, to_run, used = 0, 0.0, 0, {}
    for c in cells:
        if c.same_as is not None:
            continue
        suite = get_task(c.task).suite
        steps = cell_env_steps(c.config)
        key = f"{suite}/{c.method}"
        rate = measured.get(key) or speeds["suite"].get(suite, 60.0) * speeds["method"].get(c.method, 1.0)
        if key in measured:
            used[key] = measured[key]
        entry = by_suite.setdefault(suite, [0, 0, 0.0])
        entry[0] += 1
        if c.key in done:
            continue
        to_run += 1
        entry[1] += steps
        entry[2] += steps / rate
        total_steps += steps
        seconds += steps / rate
    w = max(1, workers)
    return CostEstimate(cells=len(cells), to_run=to_run, duplicates=sum(1 for c in cells if c.same_as), env_steps=total_steps, hours=seconds / 3600 / w, workers=w,
                        by_suite={s: (int(n), int(st), sec / 3600 / w) for s, (n, st, sec) in by_suite.items()},
                        measured=used)


# ------------------------------------------------------------------------------------------- one cell
def left_to_run(store: Any, cells: Sequence[Cell], workers: int, also_done: Iterable[str] = ()) -> CostEstimate:
    """The cost of the cells that ``store`` (synced with the grid's run folders) does not have as done (nor
    ``also_done``), at this grid's measured rates where it has some."""
    done = {r["key"] for r in store.rows() if r["status"] == "done"} | set(also_done)
    return estimate_cost(cells, workers, done=done, measured=store.measured_rates())


# ------------------------------------------------------------------------------ cells of other grids
REUSE_SKIPPED = ("checkpoints", "tb", CELL_LOCK)  # not copied: large or of the process that trained it


def reusable_cells(cells: Sequence[Cell], runs_root: Path, sources: Sequence[Path]) -> list[tuple[Cell, Path]]:
    """``(cell, finished run folder)`` for every cell of this grid that is not started here and that a grid in
    ``sources`` has finished with the same configuration: its ``config.json`` read with today's defaults for
    the fields it predates (so a field added since, at the value it had before, does not hide a cell)."""
    from qshaping.run import run_complete

    finished: dict[str, Path] = {}
    for src in sources:
        root = Path(src) / "runs"
        if not root.is_dir():
            raise GridError(f"--reuse {src}: no grid there (no {root})")
        for d in sorted(root.iterdir()):
            if read_cell_record(d) and (d / "config.json").exists() and run_complete(d):
                finished.setdefault(config_hash(load_config(d / "config.json")), d)
    return [(c, finished[h]) for c in cells if c.same_as is None and not (Path(runs_root) / c.dirname).exists()
            and (h := config_hash(_stored_config(c.config))) in finished]


def copy_finished_cell(cell: Cell, src: Path, runs_root: Path) -> None:
    """Copy ``src``'s run folder (without checkpoints and TensorBoard files) as ``cell``'s, named as this grid
    names it; its ``grid_cell.json`` keeps the attempts that trained it and says where it came from. Atomic:
    the folder appears whole or not at all. The copy cannot be extended to a longer budget (no checkpoints)."""
    import shutil

    dst = Path(runs_root) / cell.dirname
    tmp = dst.with_name(dst.name + ".copying")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp, ignore=shutil.ignore_patterns(*REUSE_SKIPPED))
    record = read_cell_record(src) or {}
    origin = record.get("reused_from") or {"run_dir": str(src), "key": record.get("key")}  # a copy's: its origin
    record.update(key=cell.key, task=cell.task, method=cell.method, variant=cell.variant, provider=cell.provider,
                  seed=cell.seed, group=cell.group, reused_from={**origin, "copied": _now()})
    _write_record(tmp, record)
    tmp.rename(dst)


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def read_cell_record(run_dir: Path) -> Optional[dict[str, Any]]:
    """``grid_cell.json`` of a run folder (None if there is none or it is unreadable)."""
    try:
        return json.loads((Path(run_dir) / CELL_FILE).read_text())
    except (OSError, ValueError):
        return None


def _write_record(run_dir: Path, record: Mapping[str, Any]) -> None:
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(run_dir) / CELL_FILE, json.dumps(record, indent=2) + "\n")


def close_open_attempt(run_dir: Path, error: str) -> None:
    """Record ``error`` on a cell's unfinished attempt (its worker died before it could): a failed attempt."""
    record = read_cell_record(run_dir)
    if record and record.get("attempts") and "ended" not in record["attempts"][-1]:
        record["attempts"][-1].update(ended=_now(), wall_s=None, error=error)
        _write_record(run_dir, record)


def job_for(cell: Cell, runs_root: Path) -> dict[str, Any]:
    """What a worker needs to run a cell (plain data: it crosses process and machine boundaries)."""
    return {"key": cell.key, "task": cell.task, "method": cell.method, "variant": cell.variant,
            "provider": cell.provider, "seed": cell.seed, "group": cell.group,
            "run_dir": str(Path(runs_root) / cell.dirname), "config": config_to_dict(cell.config),
            "config_hash": config_hash(cell.config)}


def _stored_config(cfg: RunConfig) -> RunConfig:
    """The config as the run folder stores it (reward shaping stores its shaped task's id)."""
    if cfg.method == "reward-shaping":
        from qshaping.reward_shaping.heuristic_reward import SHAPED_SUFFIX

        return dataclasses.replace(cfg, task=cfg.task + SHAPED_SUFFIX)
    return cfg


def _holds_other_config(run_dir: Path, cfg: RunConfig) -> bool:
    """Whether ``run_dir`` holds a run whose stored configuration is not ``cfg``'s."""
    path = Path(run_dir) / "config.json"
    return path.exists() and load_config(path) != _stored_config(cfg)


def cell_is_training(run_dir: Path) -> bool:
    """Whether some process holds the cell's lock now, i.e. trains it (a cell whose last attempt never ended
    and whose lock is free was killed with its process: it resumes when a driver hands it out again)."""
    path = Path(run_dir) / CELL_LOCK
    if not path.exists():
        return False
    with open(path, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
        return False


def run_cell(job: Mapping[str, Any]) -> dict[str, Any]:
    """Run (or resume, or skip if finished) one cell in the current process; never raises for a failing run.

    Returns ``{"key", "status": "done" | "failed", "error", "wall_s"}``; the attempt is also recorded in the
    run folder's ``grid_cell.json`` (so the store can be rebuilt from the folders)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    run_dir = Path(job["run_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = open(run_dir / CELL_LOCK, "a")  # held while this process trains the cell; released when it ends
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.close()
        return {"key": job["key"], "status": "busy", "wall_s": 0.0,
                "error": f"another process is training this cell (it holds {run_dir / CELL_LOCK}); left to it"}
    with lock:
        return _run_locked_cell(job, run_dir)


def _run_locked_cell(job: Mapping[str, Any], run_dir: Path) -> dict[str, Any]:
    """:func:`run_cell` once this process holds the cell's lock."""
    from qshaping.methods import open_run
    from qshaping.run import run_complete

    record = read_cell_record(run_dir) or {k: job[k] for k in ("key", "task", "method", "variant", "provider",
                                                                "seed", "group", "config_hash")}
    record.setdefault("attempts", [])
    for a in record["attempts"]:  # an attempt without an end was killed with its process (or the grid's)
        if "ended" not in a:
            a.update(ended=None, interrupted=True, error="interrupted (its process was killed); resumed from its "
                                                         "checkpoint")
    attempt: dict[str, Any] = {"started": _now(), "host": socket.gethostname(), "pid": os.getpid()}
    record["attempts"].append(attempt)
    _write_record(run_dir, record)
    t0 = time.time()
    error = None
    try:
        cfg = run_config_from_dict(job["config"])
        if _holds_other_config(run_dir, cfg):
            raise GridError(f"{run_dir} holds a run with another configuration than this cell's; move it away "
                            f"(nothing was changed in it)")
        if not run_complete(run_dir):
            run = open_run(cfg, run_dir, argv=["qshaping", "grid", "cell", job["key"]])
            run.prepare()
            run.train(progress=False)
    except KeyboardInterrupt:
        raise
    except BaseException as e:  # noqa: BLE001 - a cell's failure is data; the grid goes on
        tb = traceback.format_exc().strip().splitlines()
        error = f"{type(e).__name__}: {e}" + ("\n" + "\n".join(tb[-6:]) if tb else "")
    wall = time.time() - t0
    attempt.update(ended=_now(), wall_s=round(wall, 2), error=error)
    _write_record(run_dir, record)
    return {"key": job["key"], "status": "failed" if error else "done", "error": error, "wall_s": wall}


# ------------------------------------------------------------------------------------------- backends
Progress = Callable[[str], None]


def _die_with_parent() -> None:
    """A pool worker is killed (SIGKILL) when the driver dies, however it dies (Linux ``PR_SET_PDEATHSIG``), so
    a killed grid leaves no orphan training a cell that the next driver starts again; the cell resumes from its
    checkpoint."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() == 1:  # the driver died before the call
            os._exit(1)


def _run_local(jobs: Sequence[dict[str, Any]], workers: int, on_result: Callable[[dict], None],
               on_start: Callable[[dict], None], tick: Callable[[], None], tick_s: float) -> None:
    """A process pool of ``workers`` (spawned, one cell per process); a pool broken by a dying worker is rebuilt
    and its in-flight cells count a failed attempt."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = list(jobs)
    while queue:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), max_tasks_per_child=1,
                                   initializer=_die_with_parent)
        inflight = {}
        broken = False
        try:
            while queue or inflight:
                while queue and len(inflight) < workers:
                    job = queue.pop(0)
                    on_start(job)
                    inflight[pool.submit(run_cell, job)] = job
                finished, _ = wait(list(inflight), timeout=tick_s, return_when=FIRST_COMPLETED)
                if not finished:
                    tick()
                for fut in finished:
                    job = inflight.pop(fut)
                    try:
                        res = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        res = {"key": job["key"], "status": "failed", "wall_s": None,
                               "error": "a worker process died (killed or crashed); the cell resumes on retry"}
                    requeue = on_result(res)
                    if requeue:
                        queue.append(job)
                if broken:
                    for fut, job in list(inflight.items()):
                        inflight.pop(fut)
                        if on_result({"key": job["key"], "status": "failed", "wall_s": None,
                                      "error": "its worker pool broke (another worker died)"}):
                            queue.append(job)
                    break
        finally:
            pool.shutdown(wait=not broken, cancel_futures=True)


def _run_ray(jobs: Sequence[dict[str, Any]], workers: int, address: Optional[str],
             on_result: Callable[[dict], Any], on_start: Callable[[dict], None], tick: Callable[[], None],
             tick_s: float) -> None:
    """The same cells as Ray tasks (one CPU each) on the cluster at ``address`` (None: a local Ray instance
    with ``workers`` CPUs). Ray schedules them; a task lost with its node counts a failed attempt."""
    try:
        import ray
    except ImportError as e:
        raise GridError("the ray backend needs Ray: pip install 'qshaping[ray]'") from e
    started_here = not ray.is_initialized()
    if started_here:
        env = {"OMP_NUM_THREADS": "1"}
        if os.environ.get("PYTHONPATH"):
            env["PYTHONPATH"] = os.environ["PYTHONPATH"]
        kw: dict[str, Any] = {"address": address} if address else {"num_cpus": workers, "include_dashboard": False}
        ray.init(runtime_env={"env_vars": env}, log_to_driver=False, **kw)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_cell)
        inflight = {}
        for job in jobs:
            on_start(job)
            inflight[remote.remote(job)] = job
        while inflight:
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=tick_s)
            if not ready:
                tick()
            for ref in ready:
                job = inflight.pop(ref)
                try:
                    res = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - a worker or node lost: a failed attempt
                    res = {"key": job["key"], "status": "failed", "wall_s": None, "error": f"ray: {e}"}
                if on_result(res):
                    on_start(job)
                    inflight[remote.remote(job)] = job
    finally:
        if started_here:
            ray.shutdown()


# ---------------------------------------------------------------------------------------------- driver
def default_workers() -> int:
    """The cores this process may use (one cell per core)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def grid_dir_default(preset: Preset) -> Path:
    return Path("runs") / f"grid-{preset.name}"


def write_grid_file(out: Path, preset: Preset) -> None:
    """``<out>/grid.json``: the preset (with its reference values) the grid was started with."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / GRID_FILE
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("preset", {}).get("name") != preset.name:
            raise GridError(f"{out} holds the grid of preset {old.get('preset', {}).get('name')!r}; use another --out")
    atomic_write_text(path, json.dumps({"preset": preset.to_dict(), "written": _now()}, indent=2) + "\n")


def read_grid_file(out: Path) -> Preset:
    """The preset of the grid in ``out`` (its ``grid.json``)."""
    path = Path(out) / GRID_FILE
    if not path.exists():
        raise GridError(f"{out} holds no grid (no {GRID_FILE}); start one with `qshaping grid run PRESET --out {out}`")
    return preset_from_dict(json.loads(path.read_text())["preset"], where=str(path))


def run_grid(preset: Preset, out: Path, backend: str = "local", workers: Optional[int] = None,
             address: Optional[str] = None, retry_failed: bool = False, say: Progress = print,
             tick_s: float = 60.0, reuse: Sequence[Path] = ()) -> dict[str, int]:
    """Run every cell of ``preset`` that is not done into ``out``; returns the final counts by status.

    Cells done before are skipped; failed cells whose attempts are used up are skipped unless
    ``retry_failed`` (then they get ``1 + retries`` more). Ctrl-C or a kill loses nothing: run again.
    A cell that a grid in ``reuse`` has finished with the same configuration is copied from it, not trained."""
    from qshaping.experiments.store import ResultsStore

    if backend not in ("local", "ray"):
        raise GridError(f"unknown backend {backend!r} (local or ray)")
    out = Path(out)
    if driver_alive(out):
        raise GridError(f"another grid driver runs {out} now ({_read_lock(out)}); wait for it or stop it first")
    cells = expand(preset)
    write_grid_file(out, preset)
    runs_root = out / "runs"
    copies = reusable_cells(cells, runs_root, reuse)
    for cell, src in copies:
        copy_finished_cell(cell, src, runs_root)
    if copies:
        say(f"copied {len(copies)} finished cell(s) with the same configuration from {', '.join(map(str, reuse))}")
    store = ResultsStore(out / STORE_FILE)
    store.sync(cells, runs_root)
    rows = {r["key"]: r for r in store.rows()}
    workers = workers or default_workers()
    max_attempts = 1 + preset.retries
    est = left_to_run(store, cells, workers)
    say(f"grid {preset.name} -> {out} ({backend} backend, {workers} worker(s))")
    say(est.format())
    budget_left: dict[str, int] = {}
    jobs = []
    # Seed by seed (each seed: the preset's task and method order): a grid stopped part-way has every method
    # on the same seeds, and a method that fails shows itself in the first round.
    for c in sorted(cells, key=lambda c: c.seed):
        r = rows[c.key]
        if c.same_as is not None or r["status"] == "done":
            continue
        failed_before = r["failures"] if not retry_failed else 0
        if failed_before >= max_attempts:
            say(f"skip {c.key}: failed {failed_before} time(s) (--retry-failed to try again): {r['error']}")
            continue
        budget_left[c.key] = max_attempts - failed_before
        jobs.append(job_for(c, runs_root))
    total = len(jobs)
    counts = {"done": 0, "failed": 0}
    t0 = time.time()

    def on_start(job: dict) -> None:
        store.mark(job["key"], "running")

    def on_result(res: dict) -> bool:
        key = res["key"]
        store.index(runs_root / next(c.dirname for c in cells if c.key == key), key)
        if res["status"] == "done":
            counts["done"] += 1
            say(f"[{counts['done'] + counts['failed']}/{total}] done   {key} ({res['wall_s']:.0f} s)")
            return False
        if res["status"] == "busy":  # another process trains it (a second driver, an orphan): not an attempt
            say(f"busy   {key}: {res['error']}")
            return False
        budget_left[key] -= 1
        if res["wall_s"] is None:  # the worker died before it could record its attempt: record it here
            close_open_attempt(runs_root / next(c.dirname for c in cells if c.key == key), res["error"])
            store.index(runs_root / next(c.dirname for c in cells if c.key == key), key)
        first = (res["error"] or "").splitlines()[0]
        if budget_left[key] > 0:
            say(f"retry  {key}: {first}")
            return True
        counts["failed"] += 1
        say(f"[{counts['done'] + counts['failed']}/{total}] FAILED {key}: {first}")
        return False

    def tick() -> None:
        say(progress_line(store, runs_root, cells, time.time() - t0))

    lock = out / LOCK_FILE
    atomic_write_text(lock, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": _now()}) + "\n")
    try:
        if jobs and backend == "local":
            _run_local(jobs, min(workers, len(jobs)), on_result, on_start, tick, tick_s)
        elif jobs:
            _run_ray(jobs, workers, address, on_result, on_start, tick, tick_s)
    finally:
        lock.unlink(missing_ok=True)
    store.refresh_thresholds(preset)
    final = store.counts()
    say(f"finished in {time.time() - t0:.0f} s: " + ", ".join(f"{k} {v}" for k, v in sorted(final.items())))
    return final


def driver_alive(out: Path) -> bool:
    """Whether a driver is running the grid in ``out`` now (its lock names a live process on this host; a
    driver on another host counts as alive while its lock exists)."""
    info = _read_lock(out)
    if info is None:
        return False
    if info.get("host") != socket.gethostname():
        return True
    try:
        os.kill(int(info["pid"]), 0)
        return True
    except (OSError, ValueError, KeyError):
        return False


def _read_lock(out: Path) -> Optional[dict[str, Any]]:
    try:
        return json.loads((Path(out) / LOCK_FILE).read_text())
    except (OSError, ValueError):
        return None


def cell_progress(run_dir: Path) -> Optional[tuple[int, int]]:
    """(step, steps) of a run from its ``status.json`` (None before the run exists)."""
    try:
        s = json.loads((Path(run_dir) / "status.json").read_text())
        return int(s.get("step", 0)), int(s.get("steps", 0))
    except (OSError, ValueError):
        return None


def progress_line(store: Any, runs_root: Path, cells: Sequence[Cell], elapsed: float) -> str:
    """One line: counts by status and the step of every running cell."""
    counts = store.counts()
    running = [r["key"] for r in store.rows() if r["status"] == "running"]
    parts = []
    for key in running:
        cell = next(c for c in cells if c.key == key)
        p = cell_progress(runs_root / cell.dirname)
        parts.append(f"{key} {p[0]}/{p[1]}" if p else f"{key} starting")
    return (f"[{elapsed / 60:.0f} min] " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
            + (" | " + "; ".join(parts) if parts else ""))
