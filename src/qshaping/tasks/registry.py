"""The task registry: task id -> :class:`~qshaping.tasks.base.Task`.

Suites register their tasks at import (``gymnasium_tasks``, ``metaworld_tasks``, ``pyflyt_tasks``). Any other
Gymnasium id with Box spaces works as ``gym:ID`` with a generic description.
"""

from __future__ import annotations

import difflib
from typing import Callable

from qshaping.tasks.base import Task, TaskError

_REGISTRY: dict[str, Callable[[], Task]] = {}
_CACHE: dict[str, Task] = {}


def register(task_id: str, factory: Callable[[], Task]) -> None:
    """Register a task factory under ``task_id`` (factories run lazily, at the first :func:`get_task`)."""
    if task_id in _REGISTRY:
        raise TaskError(f"task {task_id!r} is registered twice")
    _REGISTRY[task_id] = factory


def _load_suites() -> None:
    # Imported for their side effect: each suite module calls register() for its tasks.
    from qshaping.tasks import gymnasium_tasks, metaworld_tasks, pyflyt_tasks  # noqa: F401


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
