"""The task registry: task id -> :class:`~qshaping.tasks.base.Task`.

The suites are a literal table (:data:`SUITES`): each suite module lists its tasks in ``TASKS`` and imports
nothing from here, so the registry imports the suites and never the other way round. :func:`register` adds
tasks of your own. Any other Gymnasium id with Box spaces works as ``gym:ID`` with a generic description.
"""

from __future__ import annotations

import difflib
import importlib
from typing import Callable

from qshaping.tasks.base import Task, TaskError

SUITES = ("qshaping.tasks.gymnasium_tasks", "qshaping.tasks.metaworld_tasks", "qshaping.tasks.pyflyt_tasks")
_REGISTRY: dict[str, Callable[[], Task]] = {}
_CACHE: dict[str, Task] = {}
_loaded = False


def register(task_id: str, factory: Callable[[], Task]) -> None:
    """Register a task factory under ``task_id`` (factories run lazily, at the first :func:`get_task`)."""
    if task_id in _REGISTRY:
        raise TaskError(f"task {task_id!r} is registered twice")
    _REGISTRY[task_id] = factory


def _load_suites() -> None:
    """Import every suite of :data:`SUITES` once (at the first lookup) and register its ``TASKS``."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    for module in SUITES:
        for task_id, factory in importlib.import_module(module).TASKS.items():
            register(task_id, factory)


def task_ids() -> list[str]:
    """Ids of every registered task, in registration order (the paper's 20)."""
    _load_suites()
    return list(_REGISTRY)


def get_task(task_id: str) -> Task:
    """The :class:`Task` for ``task_id``; ``gym:ID`` builds a generic one. Unknown ids raise :class:`TaskError`."""
    _load_suites()
    if task_id in _CACHE:
        return _CACHE[task_id]
    if task_id.startswith("gym:"):
        from qshaping.tasks.gymnasium_tasks import generic_gym_task

        task = generic_gym_task(task_id[len("gym:"):])
    elif task_id in _REGISTRY:
        task = _REGISTRY[task_id]()
    else:
        close = difflib.get_close_matches(task_id, list(_REGISTRY), n=3)
        hint = f" Did you mean: {', '.join(close)}?" if close else ""
        raise TaskError(f"unknown task {task_id!r}.{hint} `qshaping tasks` lists them; "
                        f"any Gymnasium id with Box spaces works as gym:ID.")
    _CACHE[task_id] = task
    return task
