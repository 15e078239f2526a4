"""The results store: one SQLite file indexing every cell's run folder of a grid.

One row per cell: its key and place in the grid, status (``pending``, ``running``, ``done``, ``failed``), failed
attempts and the last error, config hash and config, provenance, the cost (env steps of every member, wall
time, LLM calls and tokens), the heuristic's provenance, final metrics and the threshold metrics (steps to 80% of
the task's peak, first hit and sustained, per agent and per reported agent). Every value is read from the run
folder (``config.json``, ``status.json``, ``provenance.json``, ``metrics.csv``, ``heuristic/``,
``grid_cell.json``), so a deleted store is rebuilt from the folders with :meth:`ResultsStore.sync`. Only the
grid's driver writes it (Ray workers write their run folders only).
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence

import numpy as np

COLUMNS = {
    "key": "TEXT PRIMARY KEY", "task": "TEXT", "suite": "TEXT", "method": "TEXT", "variant": "TEXT",
    "provider": "TEXT", "seed": "INTEGER", "grp": "TEXT", "run_dir": "TEXT", "same_as": "TEXT",
    "status": "TEXT", "failures": "INTEGER", "error": "TEXT", "config_hash": "TEXT", "config_json": "TEXT",
    "provenance_json": "TEXT", "steps": "INTEGER", "step": "INTEGER", "population": "INTEGER",
    "reported": "INTEGER", "env_steps": "INTEGER", "wall_s": "REAL", "llm_calls": "INTEGER",
    "llm_network_calls": "INTEGER", "llm_tokens": "INTEGER", "heuristic_json": "TEXT", "final_return": "REAL",
    "final_success": "REAL", "threshold": "REAL", "first_steps": "REAL", "sustained_steps": "REAL",
    "first_cost": "REAL", "sustained_cost": "REAL", "updated": "TEXT",
}


def _read_json(path: Path) -> Optional[Any]:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def llm_usage(run_dir: Path) -> tuple[int, int, int]:
    """(provider calls, calls that went to the network, tokens) of a run's heuristic records (every
    ``summary.json`` under ``heuristic/`` and ``reward_shaping/``)."""
    calls = network = tokens = 0
    for sub in ("heuristic", "reward_shaping"):
        for s in sorted((Path(run_dir) / sub).glob("**/summary.json")):
            data = _read_json(s) or {}
            attempts = data.get("attempts", [])
            calls += len(attempts)
            network += sum(1 for a in attempts if not a.get("cached"))
            tokens += int((data.get("usage") or {}).get("total_tokens", 0) or 0)
    return calls, network, tokens


def heuristic_provenance(run_dir: Path) -> Optional[dict[str, Any]]:
    """Where a run's heuristic program came from: provider, model, sha256 of the program, contract summary."""
    run_dir = Path(run_dir)
    programs = [p for p in (run_dir / "heuristic" / "program.py", *sorted((run_dir / "reward_shaping").glob("*.py")))
                if p.is_file()]
    if not programs:
        return None
    code = programs[0].read_bytes()
    out: dict[str, Any] = {"program": str(programs[0].relative_to(run_dir)),
                           "sha256": hashlib.sha256(code).hexdigest()[:16]}
    head = code.decode("utf-8", "replace").splitlines()[:6]
    label = [line.split("Provenance:", 1)[1].strip(" \"#") for line in head if "Provenance:" in line]
    if label:
        out["written_by"] = label[0]
    for s in sorted(run_dir.glob("**/records/summary.json")):
        data = _read_json(s) or {}
        out.update(provider=data.get("provider"), model=data.get("model"), prompt_sha256=data.get("prompt_sha256"),
                   status=data.get("status"))
        break
    return out


class ResultsStore:
    """The SQLite index of a grid's cells (``<out>/results.sqlite``)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path)
        self.db.row_factory = sqlite3.Row
        cols = ", ".join(f"{k} {v}" for k, v in COLUMNS.items())
        self.db.execute(f"CREATE TABLE IF NOT EXISTS cells ({cols})")
        self.db.commit()

    def close(self) -> None:
        self.db.close()

    # -- writing ---------------------------------------------------------------------------------------
    def _upsert(self, row: Mapping[str, Any]) -> None:
        row = {**row, "updated": time.strftime("%Y-%m-%dT%H:%M:%S")}
        keys = [k for k in row if k in COLUMNS]
        sql = (f"INSERT INTO cells ({', '.join(keys)}) VALUES ({', '.join('?' for _ in keys)}) "
               f"ON CONFLICT(key) DO UPDATE SET {', '.join(f'{k}=excluded.{k}' for k in keys if k != 'key')}")
        self.db.execute(sql, [row[k] for k in keys])
        self.db.commit()

    def sync(self, cells: Sequence[Any], runs_root: Path) -> None:
        """One row per cell of the grid, each read from its run folder (pending where there is none yet)."""
        from qshaping.config import config_to_dict
        from qshaping.experiments.grid import config_hash
        from qshaping.tasks import get_task

        for c in cells:
            base = {"key": c.key, "task": c.task, "suite": get_task(c.task).suite, "method": c.method,
                    "variant": c.variant, "provider": c.provider, "seed": c.seed, "grp": c.group,
                    "run_dir": str(Path(runs_root) / c.dirname), "same_as": c.same_as,
                    "config_hash": config_hash(c.config), "config_json": json.dumps(config_to_dict(c.config)),
                    "steps": c.config.steps, "population": c.config.population,
                    "reported": c.config.selection.keep if c.config.selection else c.config.population}
            self._upsert(base)
            self.index(Path(runs_root) / c.dirname, c.key)

    def index(self, run_dir: Path, key: str) -> None:
        """Update a cell's row from its run folder (status, cost, final metrics, provenance)."""
        from qshaping.experiments.grid import cell_is_training
        from qshaping.run import read_metrics, run_complete

        run_dir = Path(run_dir)
        row: dict[str, Any] = {"key": key}
        record = _read_json(run_dir / "grid_cell.json") or {}
        attempts = record.get("attempts", [])
        failed = [a for a in attempts if a.get("error") and not a.get("interrupted")]
        status = _read_json(run_dir / "status.json") or {}
        if run_complete(run_dir):
            row["status"] = "done"
        elif attempts and "ended" not in attempts[-1] and cell_is_training(run_dir):
            row["status"] = "running"
        elif attempts and attempts[-1].get("error") and not attempts[-1].get("interrupted"):
            row["status"] = "failed"
        else:
            row["status"] = "pending"
        row.update(failures=len(failed), error=failed[-1]["error"] if failed else None,
                   wall_s=sum(float(a.get("wall_s") or 0.0) for a in attempts) or None,
                   step=status.get("step"), env_steps=status.get("total_env_steps"))
        prov = _read_json(run_dir / "provenance.json")
        if prov is not None:
            row["provenance_json"] = json.dumps(prov)
        calls, network, tokens = llm_usage(run_dir)
        row.update(llm_calls=calls, llm_network_calls=network, llm_tokens=tokens)
        h = heuristic_provenance(run_dir)
        row["heuristic_json"] = json.dumps(h) if h else None
        if (run_dir / "metrics.csv").exists():
            rows = read_metrics(run_dir)
            if rows:
                last = max(int(r["step"]) for r in rows)
                final = [r for r in rows if int(r["step"]) == last]
                row["final_return"] = float(np.mean([float(r["return_mean"]) for r in final]))
                succ = [float(r["success_rate"]) for r in final if r["success_rate"] != ""]
                row["final_success"] = float(np.mean(succ)) if succ else None
        self._upsert(row)

    def mark(self, key: str, status: str) -> None:
        """Set a cell's status (the driver marks a cell ``running`` when it hands it to a worker)."""
        self._upsert({"key": key, "status": status})

    def refresh_thresholds(self, preset: Any) -> None:
        """Steps to 80% of each task's peak for every done cell (the peak spans every default-variant method)."""
        from qshaping.experiments.metrics import comparison_threshold, mean_curve, run_curves, steps_to_threshold

        by_task: dict[str, list[dict]] = defaultdict(list)
        for r in self.rows():
            if r["status"] == "done":
                by_task[r["task"]].append(r)
        for task, rows in by_task.items():
            curves = {r["key"]: run_curves(Path(r["run_dir"])) for r in rows}
            groups: dict[str, list] = defaultdict(list)
            for r in rows:
                if r["variant"] == "default" and r["provider"] in ("-", "library") and curves[r["key"]]:
                    groups[r["grp"]].extend(curves[r["key"]])
            if not groups:
                continue
            _, _, thr = comparison_threshold({g: mean_curve(c) for g, c in groups.items()})
            for r in rows:
                if curves[r["key"]]:
                    self._upsert({"key": r["key"], "threshold": thr, **steps_to_threshold(curves[r["key"]], thr)})

    # -- reading ---------------------------------------------------------------------------------------
    def rows(self, where: str = "", params: Iterable[Any] = ()) -> list[dict[str, Any]]:
        """Every row as a dict (optionally filtered by an SQL ``where`` clause)."""
        sql = "SELECT * FROM cells" + (f" WHERE {where}" if where else "") + " ORDER BY key"
        return [dict(r) for r in self.db.execute(sql, list(params))]

    def counts(self) -> dict[str, int]:
        """Cells by status (cells that only alias another cell's config are not counted)."""
        return {r[0]: r[1] for r in self.db.execute(
            "SELECT status, COUNT(*) FROM cells WHERE same_as IS NULL GROUP BY status")}

    def measured_rates(self) -> dict[str, float]:
        """Training env steps per second of wall time over the done cells, by ``suite/method``."""
        acc: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0])
        for r in self.rows("status = 'done' AND wall_s > 0 AND env_steps > 0"):
            a = acc[f"{r['suite']}/{r['method']}"]
            a[0] += r["env_steps"]
            a[1] += r["wall_s"]
        return {k: s / w for k, (s, w) in acc.items() if w > 0}


def open_store(out: Path) -> ResultsStore:
    """The store of the grid in ``out``; rebuilt from the run folders (and ``grid.json``) if it is missing.

    A cell the store lists as running is read again from its folder, so a cell whose process died since (a
    killed or paused grid) reads as pending or failed, never as running."""
    from qshaping.experiments.grid import STORE_FILE, expand, read_grid_file

    path = Path(out) / STORE_FILE
    existed = path.exists()
    store = ResultsStore(path)
    if not existed:
        preset = read_grid_file(out)
        store.sync(expand(preset), Path(out) / "runs")
        store.refresh_thresholds(preset)
    for r in store.rows("status = 'running'"):
        store.index(Path(r["run_dir"]), r["key"])
    return store
