"""Methods as schedules: which phases (events) a run of each method has on top of the TD3 loop.

``td3`` and ``ddpg`` have none. Q-shaping adds its phases here (see ``qshaping.shaping``). Keeping this a
plain mapping lets ``Trainer.resume`` rebuild the same schedule from a run's ``config.json``.
"""

from __future__ import annotations

from typing import Callable, Sequence

from qshaping.config import RunConfig
from qshaping.run import Event

ScheduleBuilder = Callable[[RunConfig], Sequence[Event]]


def _no_events(cfg: RunConfig) -> Sequence[Event]:
    return ()


SCHEDULES: dict[str, ScheduleBuilder] = {"td3": _no_events, "ddpg": _no_events}


def events_for(cfg: RunConfig) -> Sequence[Event]:
    """The phases of ``cfg.method`` for this run configuration."""
    try:
        builder = SCHEDULES[cfg.method]
    except KeyError:
        raise ValueError(f"method {cfg.method!r} is not available (known: {', '.join(SCHEDULES)})") from None
    return builder(cfg)
