"""The three PyFlyt tasks: a quadrotor hovering, a quadrotor flying through waypoints, a fixed-wing plane too.

Envs are ``gymnasium.make("PyFlyt/...")`` (after ``import PyFlyt.gym_envs``), the waypoint ones flattened with
``PyFlyt.gym_envs.FlattenWaypointEnv(env, context_length=2)`` (the next two waypoints, zero-padded when fewer
remain), then :class:`~qshaping.tasks.wrappers.Float32BoxEnv`. Quirks handled or documented here:

* Truncation: PyFlyt's own step counter truncates two steps late (it compares the count *before* it is
  incremented with ``> max_steps``: Hover ends on step 402, not 400). We add Gymnasium's ``TimeLimit`` at the
  nominal length (duration x agent rate: Hover 10 s x 40 Hz = 400, QuadX-Waypoints 10 s x 30 Hz = 300,
  Fixedwing-Waypoints 120 s x 30 Hz = 3600), which truncates first. Reaching the last waypoint also ends an
  episode with ``truncated=True`` (and ``info["env_complete"] = True``, the success key of the waypoint tasks).
* Actions are native and not in [-1, 1] for the quadrotor: body-rate setpoints in [-pi, pi] rad/s and a thrust
  setpoint in [0, 0.8]. The fixed-wing action is in [-1, 1]^4, but in PyFlyt 0.29.0 action[2] (documented as
  yaw) has no effect and action[1] moves the elevator and the rudder together (measured: see the action lines).
* Rewards accumulate over the physics sub-steps of one agent step (120 Hz physics; 3 sub-steps at 40 Hz, 4 at
  30 Hz), so per-step shaping terms are 3-4 times what the reward formula in the source reads.
* Each reset rebuilds the whole PyBullet world (a few tens of ms) and pybullet prints a line to stdout.
* Determinism: the start state is fixed, waypoints and motor noise come from the env's ``np_random``, which
  ``reset(seed=s)`` re-creates, and the physics world is new at every reset.

Budgets (``default_steps``, per agent): these envs run at only ~200-250 steps/s, so with TD3 (~70 steps/s) an
agent does ~55 steps/s: Hover 50k (~15 minutes), the waypoint tasks 100k (~30 minutes).

``q_scale`` (gamma 0.99): Hover pays up to ~2.9 per step (3 sub-steps of 1 - distance - tilt, minus 0.1) over
400 steps, ~290, and a crash costs -100. QuadX-Waypoints pays 100 per waypoint reached (4 of them, each
discounted by the ~50-100 steps it takes) plus small shaping terms, ~150. Fixedwing-Waypoints pays ~2 per step
for flying straight at the next waypoint (4 sub-steps of 3 x progress at ~20 m/s) and 100 per waypoint, ~300.
"""

from __future__ import annotations

import functools
import math
from typing import Callable, Optional

import gymnasium as gym

from qshaping.tasks.base import Task
from qshaping.tasks.wrappers import Float32BoxEnv, fmt_range, q_scale_from, read_package_files

QUADX_RATE_LIMIT = math.pi
QUADX_THRUST_LIMIT = 0.8


def make_pyflyt_env(gym_id: str, max_episode_steps: int, flatten_waypoints: bool) -> gym.Env:
    """A PyFlyt env with a TimeLimit at its nominal length, optionally flattened (2 waypoints), float32."""
    import PyFlyt.gym_envs  # noqa: F401  (registers the PyFlyt/... ids)
    from PyFlyt.gym_envs import FlattenWaypointEnv

    env = gym.make(gym_id, max_episode_steps=max_episode_steps, disable_env_checker=True)
    if flatten_waypoints:
        env = FlattenWaypointEnv(env, context_length=2)
    return Float32BoxEnv(env)


# ----------------------------------------------------------------------------------------------- descriptions
def _attitude_lines(aircraft: str) -> list[str]:
    """Angular velocity, attitude quaternion, linear velocity and position (13 values, PyBullet frames)."""
    lines = [
        f"{aircraft} roll rate p: angular velocity about its body x axis (forward), rad/s",
        f"{aircraft} pitch rate q: angular velocity about its body y axis (left), rad/s",
        f"{aircraft} yaw rate r: angular velocity about its body z axis (up), rad/s",
    ]
    lines += [f"{aircraft} attitude quaternion, {c} component (order x, y, z, w; level and facing +x is "
              f"0, 0, 0, 1)" for c in ("x", "y", "z", "w")]
    lines += [
        f"{aircraft} velocity along its body x axis (forward), m/s",
        f"{aircraft} velocity along its body y axis (left), m/s",
        f"{aircraft} velocity along its body z axis (up), m/s",
        f"{aircraft} position x in the world, m",
        f"{aircraft} position y in the world, m",
        f"{aircraft} position z in the world (height above the ground), m",
    ]
    return lines


def _waypoint_lines(which: str) -> list[str]:
    """Body-frame offset to one of the next two waypoints (3 values)."""
    pad = " (0 when fewer than 2 waypoints remain)" if which == "second" else " (0 once all are reached)"
    axes = {"x": "forward", "y": "left", "z": "up"}
    return [f"{which} upcoming waypoint minus the aircraft position, along the body {a} axis ({d}), m{pad}"
            for a, d in axes.items()]


_QUADX_ACT_NAMES = (
    "roll rate setpoint p (about the body x axis) for the onboard rate controller, rad/s",
    "pitch rate setpoint q (about the body y axis) for the onboard rate controller, rad/s",
    "yaw rate setpoint r (about the body z axis) for the onboard rate controller, rad/s",
)


def _quadx_act() -> list[str]:
    rates = [f"{name}, in {fmt_range(-QUADX_RATE_LIMIT, QUADX_RATE_LIMIT)} (i.e. +-pi)" for name in _QUADX_ACT_NAMES]
    thrust = (f"collective thrust setpoint (normalised throttle of all four motors), in "
              f"{fmt_range(0.0, QUADX_THRUST_LIMIT)}; hovering needs roughly 0.3-0.4 (0.3 sinks, 0.4 climbs)")
    return rates + [thrust]


def _quadx_obs(waypoints: bool) -> list[str]:
    lines = _attitude_lines("drone")
    lines += [f"previous action[{i}]: the {name.split(' (')[0]} commanded on the last step"
              for i, name in enumerate(_QUADX_ACT_NAMES)]
    lines.append("previous action[3]: the collective thrust setpoint commanded on the last step")
    lines += [f"motor {k} throttle level (first-order lag behind the command, with noise), about 0-1"
              for k in range(1, 5)]
    if waypoints:
        lines += _waypoint_lines("first") + _waypoint_lines("second")
    return lines


_FIXEDWING_ACT = (
    "aileron command (roll): deflects the left and right ailerons in opposite directions, in [-1, 1]; "
    "+1 rolls towards positive roll rate p",
    "tail command (pitch, with yaw coupled): deflects the horizontal tail (elevator) and the vertical tail "
    "(rudder) together, in [-1, 1]; +1 gives positive pitch rate q and positive yaw rate r",
    "yaw command, in [-1, 1]: has no effect in PyFlyt 0.29.0 (it is mapped to the main wing with zero gain)",
    "throttle command, in [-1, 1]: motor throttle setpoint = (command + 1) / 2, so -1 is idle and +1 is full",
)


def _fixedwing_obs() -> list[str]:
    lines = _attitude_lines("plane")
    names = ("aileron command", "tail command", "yaw command (no effect)", "throttle command")
    lines += [f"previous action[{i}]: the {name} given on the last step, in [-1, 1]" for i, name in enumerate(names)]
    lines += [
        "left aileron deflection state, in [-1, 1] (follows the command with a lag)",
        "right aileron deflection state, in [-1, 1] (follows the command with a lag)",
        "horizontal tail (elevator) deflection state, in [-1, 1]",
        "vertical tail (rudder) deflection state, in [-1, 1]",
        "main wing flap deflection state (always 0: the main wing has no control surface)",
        "motor throttle level, about 0-1 (first-order lag behind the throttle setpoint, with noise)",
    ]
    lines += _waypoint_lines("first") + _waypoint_lines("second")
    return lines


# ----------------------------------------------------------------------------------------------- tasks
def _pyflyt_task(task_id: str, *, gym_id: str, obs: list[str], act: list[str], summary: str, episode_steps: int,
                 flatten: bool, success_key: Optional[str], default_steps: int, q_scale: float,
                 sources: list[str], tags: tuple[str, ...]) -> Task:
    return Task(
        id=task_id,
        suite="pyflyt",
        maker=functools.partial(make_pyflyt_env, gym_id, episode_steps, flatten),
        obs_dim=len(obs),
        act_dim=len(act),
        obs_descriptions=tuple(obs),
        act_descriptions=tuple(act),
        summary=summary,
        config_source=functools.partial(read_package_files, "PyFlyt", sources),
        success_key=success_key,
        default_steps=default_steps,
        q_scale=q_scale,
        max_episode_steps=episode_steps,
        tags=tags,
    )


_QUADX_BASE = "gym_envs/quadx_envs/quadx_base_env.py"
_FIXEDWING_BASE = "gym_envs/fixedwing_envs/fixedwing_base_env.py"
_WAYPOINTS = "gym_envs/utils/waypoint_handler.py"
_FLATTEN = "gym_envs/utils/flatten_waypoint_env.py"

_QUADX_CONTROL = (
    "The action goes to the drone's onboard controller (flight mode 0): three body-rate setpoints, which PID "
    "loops track, and a collective thrust setpoint."
)


def _hover() -> Task:
    return _pyflyt_task(
        "QuadX-Hover-v4",
        gym_id="PyFlyt/QuadX-Hover-v4",
        obs=_quadx_obs(waypoints=False),
        act=_quadx_act(),
        summary=(
            "A quadrotor drone (PyBullet, 40 agent steps per second) starts level at (0, 0, 1) m and must hover "
            "there: stay near that point, level and without spinning, for as long as possible. "
            + _QUADX_CONTROL
            + " Reward each step: -0.1 + the sum over the 3 physics sub-steps of (1 - distance to (0, 0, 1) in "
            "m - |(roll, pitch)| in rad - 0.01 * yaw rate^2), so about 2.9 when hovering perfectly. Touching "
            "the ground or leaving the 3 m dome around the origin sets the step's reward to about -100 and "
            "terminates the episode. Otherwise it is truncated after 400 steps (10 s). There is no success "
            "flag (surviving is the goal)."
        ),
        episode_steps=400,
        flatten=False,
        success_key=None,
        default_steps=50_000,
        q_scale=q_scale_from(2.9, 400),
        sources=["gym_envs/quadx_envs/quadx_hover_env.py", _QUADX_BASE],
        tags=("pyflyt", "aerial", "slow-env"),
    )


def _quadx_waypoints() -> Task:
    return _pyflyt_task(
        "QuadX-Waypoints-v4",
        gym_id="PyFlyt/QuadX-Waypoints-v4",
        obs=_quadx_obs(waypoints=True),
        act=_quadx_act(),
        summary=(
            "A quadrotor drone (PyBullet, 30 agent steps per second) starts at (0, 0, 1) m and must fly through "
            "4 waypoints in order; a waypoint counts as reached within 0.2 m. Waypoints are random (from the "
            "reset seed), between 1 and 4.5 m from the origin and at least 0.1 m high. "
            + _QUADX_CONTROL
            + " The observation ends with the body-frame offsets to the next two waypoints. Reward each step: "
            "-0.1 + the sum over the 4 physics sub-steps of (3 * progress towards the next waypoint in m, if "
            "positive, + 0.1 / distance to it - 0.01 * yaw rate^2); reaching a waypoint sets the step's reward "
            "to 100. Touching the ground or leaving the 5 m dome sets it to about -100 and terminates the "
            "episode. Reaching the last waypoint ends the episode with truncated=True and info['env_complete'] "
            "= True (success); otherwise it is truncated after 300 steps (10 s)."
        ),
        episode_steps=300,
        flatten=True,
        success_key="env_complete",
        default_steps=100_000,
        # ~100 per waypoint, discounted over the ~50-100 steps each takes, 4 waypoints: ~150.
        q_scale=150.0,
        sources=["gym_envs/quadx_envs/quadx_waypoints_env.py", _QUADX_BASE, _WAYPOINTS, _FLATTEN],
        tags=("pyflyt", "aerial", "goal-reaching", "slow-env"),
    )


def _fixedwing_waypoints() -> Task:
    return _pyflyt_task(
        "Fixedwing-Waypoints-v3",
        gym_id="PyFlyt/Fixedwing-Waypoints-v3",
        obs=_fixedwing_obs(),
        act=list(_FIXEDWING_ACT),
        summary=(
            "A small fixed-wing plane (PyBullet, 30 agent steps per second) starts at (0, 0, 10) m flying "
            "forward (+x) at about 20 m/s and must fly through 4 waypoints in order; a waypoint counts as "
            "reached within 2 m. Waypoints are random (from the reset seed), between 1 and 90 m from the "
            "origin and at least 0.5 m high. The actions drive the control surfaces and the motor directly "
            "(ailerons, tail, throttle; see each action line). The observation ends with the body-frame offsets "
            "to the next two waypoints. Reward each step: -0.1 + the sum over the 4 physics sub-steps of (3 * "
            "progress towards the next waypoint in m, if positive, + 1 / distance to it); reaching a waypoint "
            "sets the step's reward to 100. Any collision (e.g. with the ground) or leaving the 100 m dome "
            "sets it to about -100 and terminates the episode. Reaching the last waypoint ends the episode "
            "with truncated=True and info['env_complete'] = True (success); otherwise it is truncated after "
            "3600 steps (120 s)."
        ),
        episode_steps=3600,
        flatten=True,
        success_key="env_complete",
        default_steps=100_000,
        # ~2 per step while flying at the next waypoint (100-step discounted horizon) + 100 per waypoint: ~300.
        q_scale=300.0,
        sources=["gym_envs/fixedwing_envs/fixedwing_waypoints_env.py", _FIXEDWING_BASE, _WAYPOINTS, _FLATTEN],
        tags=("pyflyt", "aerial", "goal-reaching", "slow-env"),
    )


TASKS: dict[str, Callable[[], Task]] = dict((
    ("QuadX-Hover-v4", _hover),
    ("QuadX-Waypoints-v4", _quadx_waypoints),
    ("Fixedwing-Waypoints-v3", _fixedwing_waypoints),
))
"""This suite's tasks, in the registry's order (``qshaping.tasks.registry`` reads it)."""
