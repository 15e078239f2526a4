"""Task registry: the paper's 20 tasks plus any Gymnasium Box env as ``gym:ID``."""

from qshaping.tasks.base import Task, TaskError
from qshaping.tasks.registry import get_task, register, task_ids

__all__ = ["Task", "TaskError", "get_task", "register", "task_ids"]
