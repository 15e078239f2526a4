"""The nine MetaWorld v3 tasks (Sawyer arm, single task, object and goal placement drawn from the reset seed).

Which MetaWorld env, and why: ``Meta-World/MT1`` re-samples one of 50 goal variations at every reset, from a
random generator that ``reset(seed=...)`` does not re-seed (``SawyerXYZEnv.reset`` ignores its seed; the task
is picked by a wrapper from the env's ``np_random`` before that). The variation of an episode would then depend
on how many resets the env has seen, and an episode replayed in a fresh env (how runs resume) would start
elsewhere. ``Meta-World/goal_observable`` instead draws one variation (object and goal positions) when the env
is built, from its ``seed`` argument, and keeps it; the goal position is part of the observation. We build it
with the fixed seed :data:`GOAL_SEED` and wrap it in :class:`SeededPlacement`, which re-draws the placement
from the task's random reset space with a generator seeded by ``reset(seed=s)``: episodes vary (as in MT1, but
over the whole reset space rather than 50 presampled variations), and ``reset(seed=s)`` followed by the same
actions is bit-identical, in this env or a fresh one (MuJoCo adds no noise).

Episode end: the Sawyer env sets ``truncated=True`` by itself on step 500 (``max_path_length``) and raises if
stepped further; we add Gymnasium's ``TimeLimit(500)`` too, which truncates on the same step, so the limit is
also visible as ``env.spec.max_episode_steps``. Success never terminates an episode; ``info["success"]`` is
1.0 on every step where the task's success test holds (it is only in step infos, not in reset infos).

Observation space: ``goal_observable`` envs declare zero bounds for the goal entries (the space is computed
before the goal is made observable), while ``step()`` clips observations to the recomputed space
(``sawyer_observation_space``, with the goal's real bounds). We declare that recomputed space.

Budgets (``default_steps``, per agent, ~70 TD3 steps/s here) are judgement calls from published single-task
MetaWorld curves, not measured here: 30k (~7 minutes) for door-close and drawer-close, usually among the
first solved; 50k for reach, button-press, window-close and window-open; 100k for drawer-open, door-open and
sweep-into, which need the handle or puck to be hooked or caged first.

``q_scale``: every v3 (``reward_function_version="v2"``) reward lies in [0, 10], the top value being held on
success; 10 per step over the 500-step horizon with gamma 0.99 gives ~990.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np

from qshaping.tasks.base import Task
from qshaping.tasks.wrappers import Float32BoxEnv, q_scale_from, read_package_files

GOAL_SEED = 0
"""Seed of the one goal variation per task (``Meta-World/goal_observable``'s ``seed``)."""

MAX_EPISODE_STEPS = 500
OBS_DIM = 39
ACT_DIM = 4
Q_SCALE = q_scale_from(10.0, MAX_EPISODE_STEPS)

_XYZ = ("x", "y", "z")
_AXES = {"x": "x (sideways)", "y": "y (forward, away from the robot's base)", "z": "z (up)"}


@dataclass(frozen=True)
class _Spec:
    """What differs between the MetaWorld tasks."""

    task_id: str
    env_file: str        # under metaworld/envs/
    xml_file: str        # under metaworld/assets/sawyer_xyz/
    obj: str             # what obs[4:7] is the position of
    quat: str            # "xyzw" (scipy order), "wxyz" (MuJoCo order) or "zero" (not filled in)
    quat_of: str         # what the quaternion is the orientation of
    goal: str            # what obs[36:39] is
    aim: str             # goal of the task, one sentence
    reward: str          # reward in plain language
    success: str         # success test in plain language
    default_steps: int
    note: str = ""       # task-specific quirk


_SPECS: tuple[_Spec, ...] = (
    _Spec(
        "door-close", "sawyer_door_close_v3.py", "sawyer_door_pull.xml",
        obj="door handle", quat="xyzw", quat_of="door handle",
        goal="target position of the door handle when the door is closed",
        aim="Close a door that starts swung open by 90 degrees, by pushing it shut; the door hinges about a "
            "vertical axis and the handle must reach the goal position.",
        reward="3*H + 6*P, where H in [0, 1] grows (Gaussian) as the gripper approaches the goal point and "
               "P in [0, 1] grows (Gaussian) as the handle approaches the goal; the reward is 10 whenever the "
               "handle is within 0.05 m of the goal",
        success="the handle is within 0.08 m of the goal",
        default_steps=30_000,
    ),
    _Spec(
        "drawer-open", "sawyer_drawer_open_v3.py", "sawyer_drawer.xml",
        obj="drawer handle", quat="wxyz", quat_of="drawer",
        goal="target position of the drawer handle when the drawer is pulled fully open (0.2 m out)",
        aim="Pull a closed drawer open: grip its handle and draw it 0.2 m towards the robot (-y).",
        reward="5*(C + O), where C in [0, 1] grows as the gripper approaches the handle (x and y errors "
               "weighted 3 times more than z) and O in [0, 1] grows as the handle approaches the open position "
               "(full within 0.02 m)",
        success="the handle is within 0.03 m of the goal",
        default_steps=100_000,
    ),
    _Spec(
        "window-close", "sawyer_window_close_v3.py", "sawyer_window_horizontal.xml",
        obj="window handle", quat="zero", quat_of="window handle",
        goal="reference position of the window; only its x matters: the handle's x must come within 0.05 m "
             "of it",
        aim="Close a sliding window that starts open: push its handle sideways by 0.2 m along -x.",
        reward="10 * (R soft-AND P) (a Hamacher product: high only when both are), where R in [0, 1] grows as "
               "the gripper approaches the handle (full within 0.02 m) and P in [0, 1] grows as the handle's x "
               "approaches the goal's x (full within 0.05 m)",
        success="the handle's x is within 0.05 m of the goal's x",
        default_steps=50_000,
        note="Right after reset obs[4:7] still shows the handle where it is when the window is closed; from "
             "the first step on it shows the real (open) position, 0.2 m further along +x.",
    ),
    _Spec(
        "sweep-into", "sawyer_sweep_into_goal_v3.py", "sawyer_table_with_hole.xml",
        obj="puck", quat="xyzw", quat_of="puck",
        goal="position of the hole in the table that the puck must be swept into",
        aim="Sweep a small puck (radius 0.02 m) lying on the table into a hole in the table.",
        reward="2*G + 6*(G soft-AND P), where G in [0, 1] rewards caging the puck between the fingers (fingers "
               "on both sides of it along y, gripper centred on it in x and z, plus credit for closing the "
               "gripper once caged) and P in [0, 1] grows as the puck's x-y position approaches the hole; the "
               "reward is 10 whenever the puck is within 0.05 m of the hole",
        success="the puck is within 0.05 m of the hole (horizontally)",
        default_steps=100_000,
    ),
    _Spec(
        "reach", "sawyer_reach_v3.py", "sawyer_reach_v3.xml",
        obj="puck (a distractor: the task ignores it)", quat="xyzw", quat_of="puck",
        goal="target point in space that the gripper must reach",
        aim="Move the gripper to a target point in free space.",
        reward="10*P, where P in [0, 1] grows as the gripper centre approaches the target (full within "
               "0.05 m)",
        success="the gripper centre is within 0.05 m of the target",
        default_steps=50_000,
    ),
    _Spec(
        "button-press", "sawyer_button_press_v3.py", "sawyer_button_press.xml",
        obj="button", quat="wxyz", quat_of="button",
        goal="position of the button when it is pressed all the way in (the button moves along +y)",
        aim="Press a button mounted on a box in front of the robot: push it in along +y.",
        reward="2*(gripper opening obs[3] soft-AND N) + (8*B when the gripper centre is within 0.05 m of the "
               "button), where N in [0, 1] grows as the gripper approaches the button (full within 0.05 m) and "
               "B in [0, 1] grows as the button's y approaches the pressed position (full within 0.005 m)",
        success="the button's y is within 0.02 m of the pressed position",
        default_steps=50_000,
    ),
    _Spec(
        "door-open", "sawyer_door_v3.py", "sawyer_door_pull.xml",
        obj="door handle", quat="xyzw", quat_of="door handle",
        goal="target position of the door handle when the door is swung open",
        aim="Open a closed door by pulling its handle so that the door swings open about its vertical hinge.",
        reward="2*(Ready soft-AND Grab) + 8*Opened, where Ready in [0, 1] rewards placing the hand next to the "
               "handle while staying above a funnel-shaped 'floor' around it, Grab = (action[3] + 1)/2 is the "
               "gripper effort, and Opened is 0.2 once the door has turned by more than 2 degrees plus up to "
               "0.8 as the door angle approaches 90-120 degrees; the reward is 10 whenever the handle's x is "
               "within 0.08 m of the goal's x",
        success="the handle's x is within 0.08 m of the goal's x",
        default_steps=100_000,
    ),
    _Spec(
        "drawer-close", "sawyer_drawer_close_v3.py", "sawyer_drawer.xml",
        obj="drawer handle", quat="zero", quat_of="drawer",
        goal="target position of the drawer handle when the drawer is closed",
        aim="Push an open drawer (pulled out 0.15 m) closed, along +y.",
        reward="10 * (Reach soft-AND In), where Reach is closeness of the gripper centre to the handle "
               "(Gaussian, full within 0.005 m) soft-AND the gripper-closing effort max(0, action[3]), and In "
               "in [0, 1] grows as the handle approaches the closed position (full within 0.05 m); the reward "
               "is 10 whenever the handle is within 0.065 m of the goal",
        success="the handle is within 0.065 m of the goal",
        default_steps=30_000,
    ),
    _Spec(
        "window-open", "sawyer_window_open_v3.py", "sawyer_window_horizontal.xml",
        obj="window handle", quat="zero", quat_of="window handle",
        goal="target position of the window handle when the window is open (0.2 m along +x); only its x "
             "matters",
        aim="Open a closed sliding window: push its handle sideways by 0.2 m along +x.",
        reward="10 * (R soft-AND P) (a Hamacher product: high only when both are), where R in [0, 1] grows as "
               "the gripper approaches the handle (full within 0.02 m) and P in [0, 1] grows as the handle's x "
               "approaches the goal's x (full within 0.05 m)",
        success="the handle's x is within 0.05 m of the goal's x",
        default_steps=50_000,
    ),
)


def _frame_descriptions(spec: _Spec) -> list[str]:
    """The 18 lines of one frame: hand, gripper, first object (position, orientation), empty second slot."""
    lines = [f"gripper (end-effector) position {_AXES[a]} in m" for a in _XYZ]
    lines.append("gripper opening: distance between the two fingers / 0.1 m, clipped to [0, 1] (1 = fully open, "
                 "0 = closed)")
    lines += [f"{spec.obj} position {a} in m" for a in _XYZ]
    if spec.quat == "zero":
        lines += [f"orientation slot {k} of the {spec.quat_of} (not filled in by this task: always 0)"
                  for k in range(4)]
    else:
        order = ("x", "y", "z", "w") if spec.quat == "xyzw" else ("w", "x", "y", "z")
        label = "x, y, z, w" if spec.quat == "xyzw" else "w, x, y, z"
        lines += [f"orientation quaternion of the {spec.quat_of}, {c} component (order {label})" for c in order]
    slot = ("position x", "position y", "position z", "quaternion 1", "quaternion 2", "quaternion 3",
            "quaternion 4")
    lines += [f"second-object slot, {s}: unused in this task (always 0)" for s in slot]
    return lines


def obs_descriptions(spec: _Spec) -> list[str]:
    """The 39 observation lines: current frame (18), the previous step's frame (18), goal position (3)."""
    current = _frame_descriptions(spec)
    previous = [f"previous step's value of obs[{i}] ({line}); equal to obs[{i}] right after reset"
                for i, line in enumerate(current)]
    goal = [f"goal: {spec.goal}, {a} in m (constant within an episode; drawn anew at each reset)" for a in _XYZ]
    return current + previous + goal


ACT_DESCRIPTIONS = (
    "move the gripper along x (sideways): its target moves by 0.01 m x action per step, in [-1, 1]",
    "move the gripper along y (forward, away from the robot's base): 0.01 m x action per step, in [-1, 1]",
    "move the gripper along z (up): 0.01 m x action per step, in [-1, 1]",
    "gripper finger command, in [-1, 1]: +1 closes the two fingers, -1 opens them (position-controlled)",
)


def make_metaworld_env(env_name: str) -> gym.Env:
    """``Meta-World/goal_observable`` for ``env_name`` (e.g. ``door-close-v3``): seeded placement, float32 spaces."""
    import metaworld  # noqa: F401  (registers the Meta-World/... ids)

    env = gym.make("Meta-World/goal_observable", env_name=env_name, seed=GOAL_SEED,
                   max_episode_steps=MAX_EPISODE_STEPS, disable_env_checker=True)
    # The declared space has zero bounds for the (observable) goal; step() clips to this recomputed one.
    return SeededPlacement(Float32BoxEnv(env, observation_space=env.unwrapped.sawyer_observation_space))


class SeededPlacement(gym.Wrapper):
    """Object and goal placement drawn from the reset seed: varied episodes that replay exactly.

    MetaWorld's own reset ignores its seed. This wrapper unfreezes the Sawyer env's placement vector and
    re-seeds the generator it is drawn from (``np_random``) with the reset seed, so ``reset(seed=s)`` gives
    placement ``s`` from the task's random reset space, in any env, whatever came before. Without a seed the
    fixed placement of ``GOAL_SEED`` is used.
    """

    def reset(self, *, seed=None, options=None):
        inner = self.env.unwrapped
        if seed is not None:
            inner._freeze_rand_vec = False
            inner.seeded_rand_vec = True
            inner.np_random = np.random.Generator(np.random.PCG64(seed))
        return self.env.reset(seed=seed, options=options)


def _summary(spec: _Spec) -> str:
    note = f" {spec.note}" if spec.note else ""
    return (
        f"MetaWorld v3 task {spec.task_id}-v3: a Sawyer robot arm with a two-finger gripper at a table "
        f"(MuJoCo, 0.0125 s per step). {spec.aim} Control: each step moves the gripper's position target by "
        f"0.01 m x action[0:3] along x (sideways), y (forward, away from the robot's base) and z (up); the "
        f"target is kept within x in [-0.5, 0.5], y in [0.4, 1.0], z in [0.05, 0.5] m; action[3] closes (+1) "
        f"or opens (-1) the fingers. Reward each step, in [0, 10]: "
        f"{spec.reward}. Success (info['success'] = 1.0) when {spec.success}; success does not end the "
        f"episode. The episode never terminates; it is truncated after {MAX_EPISODE_STEPS} steps. Each "
        f"episode draws a new object and goal placement (the goal is shown in obs[36:39]); the gripper starts "
        f"open. The observation stacks the current frame (obs[0:18]), the "
        f"previous step's frame (obs[18:36]) and the goal.{note}"
    )


def _task(spec: _Spec) -> Task:
    """The :class:`Task` for one MetaWorld spec (no env is built)."""
    env_name = f"{spec.task_id}-v3"
    return Task(
        id=spec.task_id,
        suite="metaworld",
        maker=functools.partial(make_metaworld_env, env_name),
        obs_dim=OBS_DIM,
        act_dim=ACT_DIM,
        obs_descriptions=tuple(obs_descriptions(spec)),
        act_descriptions=ACT_DESCRIPTIONS,
        summary=_summary(spec),
        config_source=functools.partial(
            read_package_files, "metaworld", [f"envs/{spec.env_file}", f"assets/sawyer_xyz/{spec.xml_file}"]),
        success_key="success",
        default_steps=spec.default_steps,
        q_scale=Q_SCALE,
        max_episode_steps=MAX_EPISODE_STEPS,
        tags=("metaworld", "manipulation", "fixed-goal"),
        recipe="metaworld",  # qshaping.recipes: re-shaping without Eq. 1, gated anchor, n-step 20 / delay 8
    )


CONFIG_FILES: dict[str, tuple[str, str]] = {s.task_id: (s.env_file, s.xml_file) for s in _SPECS}
"""Task id -> (env source file under ``metaworld/envs``, XML under ``metaworld/assets/sawyer_xyz``)."""

TASKS: dict[str, Callable[[], Task]] = {s.task_id: functools.partial(_task, s) for s in _SPECS}
"""This suite's tasks, in the registry's order (``qshaping.tasks.registry`` reads it)."""
