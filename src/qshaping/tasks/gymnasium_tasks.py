"""The eight Gymnasium tasks (classic control and MuJoCo) and ``gym:ID`` for any other Gymnasium Box env.

Every env is made with ``gymnasium.make`` (so it keeps Gymnasium's own ``TimeLimit`` and ``truncated`` is set at
``max_episode_steps``) and wrapped in :class:`~qshaping.tasks.wrappers.Float32BoxEnv` (float32 observations,
float32 actions in native units). Episodes are fully determined by ``reset(seed=...)`` and the actions: the
classic-control and MuJoCo envs draw their start states from the env's ``np_random``, which ``reset(seed=s)``
re-creates, and ``MujocoEnv.reset`` clears MuJoCo's whole ``mjData`` (warm starts included).

Budgets (``default_steps``, per agent) are judgement calls, not measured learning curves: this machine runs
TD3 at ~70 steps/s per agent (one gradient update per env step), i.e. ~5 minutes per 20k steps. Pendulum,
MountainCarContinuous and InvertedPendulum get 20k (published TD3/SAC curves solve Pendulum and
InvertedPendulum well within that, and FACTS.md shows plain TD3 stuck at MountainCar's do-nothing policy for
all of it while Q-shaping escapes at once); Reacher gets 30k (50-step episodes, most of the gain comes early);
the locomotion tasks get 100k (~25 minutes per agent), where published TD3 curves have clearly left their
starting level on Hopper, Walker2d and HalfCheetah, and Humanoid at least starts to move. All are far below the
usual 1M steps: the paper's full budgets are for a GPU or a cluster.

``q_scale`` (the magnitude of a discounted return with gamma = 0.99) is ``per-step reward magnitude x
sum_{t<T} gamma^t`` (see :func:`~qshaping.tasks.wrappers.q_scale_from`), where T is the episode length, with
the per-step magnitude stated next to each task. For unbounded locomotion rewards we use the per-step reward
of a well-trained policy, the top of the range a heuristic is likely to claim.
"""

from __future__ import annotations

import functools
import importlib
import inspect
from pathlib import Path
from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np

from qshaping.tasks.base import Task, TaskError
from qshaping.tasks.wrappers import Float32BoxEnv, class_source, fmt_num, fmt_range, package_dir, q_scale_from

GENERIC_DEFAULT_STEPS = 50_000
GENERIC_DEFAULT_EPISODE_STEPS = 1_000
GENERIC_DEFAULT_Q_SCALE = 100.0

# Gymnasium namespaces whose ids only exist once a package has been imported.
_NAMESPACE_MODULES = {"PyFlyt": "PyFlyt.gym_envs", "Meta-World": "metaworld"}


# ----------------------------------------------------------------------------------------------- makers
def make_gym_env(gym_id: str, max_episode_steps: Optional[int] = None, **kwargs: Any) -> gym.Env:
    """``gymnasium.make(gym_id)`` wrapped in :class:`Float32BoxEnv` (``max_episode_steps`` adds a TimeLimit)."""
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    return Float32BoxEnv(gym.make(gym_id, **kwargs))


def _entry_point_class(gym_id: str) -> Any:
    """The class (or factory function) a Gymnasium id's entry point names, imported without building an env."""
    entry = gym.spec(gym_id).entry_point
    if callable(entry):
        return entry
    module_name, _, attr = str(entry).partition(":")
    return getattr(importlib.import_module(module_name), attr)


def _classic_source(gym_id: str) -> str:
    """Python source file of a classic-control env (it defines the dynamics and the reward)."""
    return class_source(_entry_point_class(gym_id))


def _mujoco_xml_path(gym_id: str) -> Path:
    """Path of the MuJoCo XML a Gymnasium MuJoCo env loads by default (from Gymnasium's assets folder)."""
    cls = _entry_point_class(gym_id)
    xml_file = inspect.signature(cls.__init__).parameters["xml_file"].default
    return package_dir("gymnasium") / "envs" / "mujoco" / "assets" / xml_file


def _mujoco_xml(gym_id: str) -> str:
    """Text of the MuJoCo XML a Gymnasium MuJoCo env loads, with a header naming the file."""
    path = _mujoco_xml_path(gym_id)
    return f"<!-- ===== gymnasium/envs/mujoco/assets/{path.name} ({gym_id}) ===== -->\n" + path.read_text(
        encoding="utf-8")


def _gym_task(gym_id: str, *, obs: list[str], act: list[str], summary: str, per_step: float,
              episode_steps: int, default_steps: int, config: Callable[[], str], tags: tuple[str, ...],
              q_scale: Optional[float] = None) -> Task:
    """A :class:`Task` for a Gymnasium id whose spaces were checked by hand (and by tests/test_tasks.py)."""
    return Task(
        id=gym_id,
        suite="gymnasium",
        maker=functools.partial(make_gym_env, gym_id),
        obs_dim=len(obs),
        act_dim=len(act),
        obs_descriptions=tuple(obs),
        act_descriptions=tuple(act),
        summary=summary,
        config_source=config,
        success_key=None,
        default_steps=default_steps,
        q_scale=q_scale if q_scale is not None else q_scale_from(per_step, episode_steps),
        max_episode_steps=episode_steps,
        tags=tags,
    )


# ----------------------------------------------------------------------------------------------- classic control
def _pendulum() -> Task:
    return _gym_task(
        "Pendulum-v1",
        obs=[
            "cos(theta): cosine of the pendulum angle theta (theta = 0 is upright, pi is hanging down), in [-1, 1]",
            "sin(theta): sine of the pendulum angle (positive when theta is positive), in [-1, 1]",
            "theta_dot: angular velocity of the pendulum in rad/s (positive increases theta), in [-8, 8]",
        ],
        act=["torque applied at the pivot, in [-2, 2] N·m (positive torque increases theta)"],
        summary=(
            "Swing a pendulum (mass 1 kg, length 1 m, gravity 10 m/s^2, time step 0.05 s) up from a random "
            "angle and keep it balanced upright. The motor is weak: it cannot lift the pendulum straight up, so "
            "the pendulum must be swung back and forth to gain energy first. Reward each step: "
            "-(theta_n^2 + 0.1*theta_dot^2 + 0.001*torque^2), where theta_n is the angle wrapped to [-pi, pi]; "
            "it lies in [-16.27, 0] and is 0 only when the pendulum is upright, still and unpowered. Start: theta "
            "uniform in [-pi, pi], theta_dot uniform in [-1, 1]. The episode never terminates; it is truncated "
            "after 200 steps."
        ),
        # Worst per-step cost pi^2 + 0.1*8^2 + 0.001*2^2 = 16.27 over the 200-step horizon: ~1400.
        per_step=16.27,
        episode_steps=200,
        default_steps=20_000,
        config=functools.partial(_classic_source, "Pendulum-v1"),
        tags=("classic-control", "swing-up"),
    )


def _mountain_car() -> Task:
    return _gym_task(
        "MountainCarContinuous-v0",
        obs=[
            "car position x along the track, in [-1.2, 0.6] (track height is sin(3x): the valley bottom is at "
            "x = -0.52, the goal flag at x = 0.45 on the right hill, a wall at x = -1.2)",
            "car velocity (change of position per step, positive = to the right), in [-0.07, 0.07]",
        ],
        act=["engine force, in [-1, 1] (positive pushes right); each step velocity += 0.0015*force - "
             "0.0025*cos(3*position)"],
        summary=(
            "Drive an under-powered car out of a valley to the flag on top of the right hill (position >= "
            "0.45). The engine is too weak to climb directly: the car must rock back and forth (first up the "
            "left slope) to build momentum. Reward: +100 on the step the goal is reached, minus 0.1*force^2 on "
            "every step, so doing nothing scores 0 and a direct, efficient swing-up scores about 90-95. Start: "
            "position uniform in [-0.6, -0.4], velocity 0. Hitting the left wall at -1.2 stops the car. The "
            "episode terminates when the goal is reached and is truncated after 999 steps."
        ),
        # The +100 goal bonus dominates (discounted by 0.99^t it is worth 100 at most): q_scale 100.
        per_step=0.0,
        q_scale=100.0,
        episode_steps=999,
        default_steps=20_000,
        config=functools.partial(_classic_source, "MountainCarContinuous-v0"),
        tags=("classic-control", "sparse-reward", "exploration"),
    )


# ----------------------------------------------------------------------------------------------- MuJoCo
def _inverted_pendulum() -> Task:
    return _gym_task(
        "InvertedPendulum-v5",
        obs=[
            "cart position along the rail in m (slider joint; the rail spans [-1, 1], the cart starts near 0)",
            "pole angle from vertical in rad (hinge joint; 0 = upright, positive = pole top tilted towards +x); "
            "the episode ends when |angle| > 0.2",
            "cart velocity along the rail in m/s",
            "pole angular velocity in rad/s",
        ],
        act=["push on the cart along the rail (+x), in [-3, 3] (motor gear 100: force = 100 x command)"],
        summary=(
            "Keep a pole balanced upright on a cart by pushing the cart left and right along a 1-D rail (MuJoCo, "
            "time step 0.04 s). Reward: +1 for every step on which the pole is still upright (|pole angle| <= "
            "0.2 rad). The episode terminates as soon as |pole angle| > 0.2 rad (or the state becomes "
            "non-finite) and is truncated after 1000 steps, so the best return is 1000. Start: cart position, "
            "pole angle and both velocities uniform within +-0.01 of zero."
        ),
        # +1 per step over a 1000-step horizon: 1/(1-0.99) ~ 100.
        per_step=1.0,
        episode_steps=1000,
        default_steps=20_000,
        config=functools.partial(_mujoco_xml, "InvertedPendulum-v5"),
        tags=("mujoco", "balance"),
    )


def _reacher() -> Task:
    return _gym_task(
        "Reacher-v5",
        obs=[
            "cos of the shoulder angle (joint0: rotation of the first link about the vertical axis at the base)",
            "cos of the elbow angle (joint1: angle of the second link relative to the first)",
            "sin of the shoulder angle (joint0)",
            "sin of the elbow angle (joint1)",
            "target x position in m (fixed for the episode, within 0.2 m of the arm base at the origin)",
            "target y position in m (fixed for the episode, within 0.2 m of the arm base at the origin)",
            "shoulder (joint0) angular velocity in rad/s",
            "elbow (joint1) angular velocity in rad/s",
            "fingertip x minus target x in m (0 when the fingertip is on the target)",
            "fingertip y minus target y in m (0 when the fingertip is on the target)",
        ],
        act=[
            "torque command on the shoulder joint (joint0), in [-1, 1] (motor gear 200)",
            "torque command on the elbow joint (joint1), in [-1, 1] (motor gear 200)",
        ],
        summary=(
            "Move a two-link planar arm (links 0.1 m and 0.11 m to the fingertip, MuJoCo, time step 0.02 s) so "
            "that its fingertip reaches a randomly placed target. Reward each step: -(distance from fingertip "
            "to target in m) - (sum of squared action components); it is 0 only at the target with no effort. "
            "Start: both joint angles uniform within +-0.1 rad of 0 (arm stretched along +x), small random "
            "joint velocities, target uniform in the disc of radius 0.2 m around the base. The episode never "
            "terminates; it is truncated after 50 steps."
        ),
        # Per-step |reward| about 1 (distance <= 0.41 m plus a typical control cost) over 50 steps: ~40.
        per_step=1.0,
        episode_steps=50,
        default_steps=30_000,
        config=functools.partial(_mujoco_xml, "Reacher-v5"),
        tags=("mujoco", "goal-reaching"),
    )


def _hopper() -> Task:
    return _gym_task(
        "Hopper-v5",
        obs=[
            "torso height z in m (starts at 1.25; the episode ends when it drops to 0.7 or below)",
            "torso pitch angle in rad (0 = upright; the episode ends outside (-0.2, 0.2))",
            "thigh (hip) joint angle in rad, range [-2.62, 0]",
            "leg (knee) joint angle in rad, range [-2.62, 0]",
            "foot (ankle) joint angle in rad, range [-0.785, 0.785]",
            "torso forward (x) velocity in m/s (clipped to [-10, 10]; the reward pays for it)",
            "torso vertical (z) velocity in m/s (clipped to [-10, 10])",
            "torso pitch angular velocity in rad/s (clipped to [-10, 10])",
            "thigh joint angular velocity in rad/s (clipped to [-10, 10])",
            "leg joint angular velocity in rad/s (clipped to [-10, 10])",
            "foot joint angular velocity in rad/s (clipped to [-10, 10])",
        ],
        act=[
            "torque command on the thigh (hip) joint, in [-1, 1] (motor gear 200)",
            "torque command on the leg (knee) joint, in [-1, 1] (motor gear 200)",
            "torque command on the foot (ankle) joint, in [-1, 1] (motor gear 200)",
        ],
        summary=(
            "Make a one-legged 2-D robot (torso, thigh, leg, foot; MuJoCo, time step 0.008 s) hop forward "
            "(+x) as fast as possible without falling. Reward each step: 1 (for staying healthy) + forward "
            "velocity of the torso in m/s - 0.001 * sum of squared actions. The episode terminates when the "
            "robot is unhealthy: torso height <= 0.7 m, |torso angle| >= 0.2 rad, or any angle or (unclipped) "
            "velocity in observation[1:] outside [-100, 100]; it is truncated after 1000 steps. Start: standing "
            "upright with positions and velocities perturbed uniformly by +-0.005. The x position itself is not "
            "observed."
        ),
        # A good TD3 policy earns ~3.5 per step (healthy 1 + ~2.5 m/s), 1000-step horizon: ~350.
        per_step=3.5,
        episode_steps=1000,
        default_steps=100_000,
        config=functools.partial(_mujoco_xml, "Hopper-v5"),
        tags=("mujoco", "locomotion"),
    )


def _walker2d() -> Task:
    return _gym_task(
        "Walker2d-v5",
        obs=[
            "torso height z in m (starts at 1.25; healthy while in (0.8, 2.0))",
            "torso pitch angle in rad (0 = upright; healthy while in (-1, 1))",
            "right thigh (hip, thigh_joint) angle in rad, range [-2.62, 0]",
            "right leg (knee, leg_joint) angle in rad, range [-2.62, 0]",
            "right foot (ankle, foot_joint) angle in rad, range [-0.785, 0.785]",
            "left thigh (hip, thigh_left_joint) angle in rad, range [-2.62, 0]",
            "left leg (knee, leg_left_joint) angle in rad, range [-2.62, 0]",
            "left foot (ankle, foot_left_joint) angle in rad, range [-0.785, 0.785]",
            "torso forward (x) velocity in m/s (clipped to [-10, 10]; the reward pays for it)",
            "torso vertical (z) velocity in m/s (clipped to [-10, 10])",
            "torso pitch angular velocity in rad/s (clipped to [-10, 10])",
            "right thigh joint angular velocity in rad/s (clipped to [-10, 10])",
            "right leg joint angular velocity in rad/s (clipped to [-10, 10])",
            "right foot joint angular velocity in rad/s (clipped to [-10, 10])",
            "left thigh joint angular velocity in rad/s (clipped to [-10, 10])",
            "left leg joint angular velocity in rad/s (clipped to [-10, 10])",
            "left foot joint angular velocity in rad/s (clipped to [-10, 10])",
        ],
        act=[
            "torque command on the right thigh (hip) joint, in [-1, 1] (motor gear 100)",
            "torque command on the right leg (knee) joint, in [-1, 1] (motor gear 100)",
            "torque command on the right foot (ankle) joint, in [-1, 1] (motor gear 100)",
            "torque command on the left thigh (hip) joint, in [-1, 1] (motor gear 100)",
            "torque command on the left leg (knee) joint, in [-1, 1] (motor gear 100)",
            "torque command on the left foot (ankle) joint, in [-1, 1] (motor gear 100)",
        ],
        summary=(
            "Make a two-legged 2-D robot (torso plus two legs of thigh, leg and foot; MuJoCo, time step "
            "0.008 s) walk forward (+x) as fast as possible without falling. Reward each step: 1 (for staying "
            "healthy) + forward velocity of the torso in m/s - 0.001 * sum of squared actions. The episode "
            "terminates when the torso height leaves (0.8, 2.0) m or the torso angle leaves (-1, 1) rad; it is "
            "truncated after 1000 steps. Start: standing upright with positions and velocities perturbed "
            "uniformly by +-0.005. The x position itself is not observed."
        ),
        # A good TD3 policy earns ~5 per step (healthy 1 + ~4 m/s), 1000-step horizon: ~500.
        per_step=5.0,
        episode_steps=1000,
        default_steps=100_000,
        config=functools.partial(_mujoco_xml, "Walker2d-v5"),
        tags=("mujoco", "locomotion"),
    )


def _half_cheetah() -> Task:
    return _gym_task(
        "HalfCheetah-v5",
        obs=[
            "torso vertical position relative to its start height, in m (rootz slider)",
            "torso pitch angle in rad (rooty hinge; 0 = level)",
            "back thigh joint angle (bthigh) in rad, range [-0.52, 1.05]",
            "back shin joint angle (bshin) in rad, range [-0.785, 0.785]",
            "back foot joint angle (bfoot) in rad, range [-0.4, 0.785]",
            "front thigh joint angle (fthigh) in rad, range [-1, 0.7]",
            "front shin joint angle (fshin) in rad, range [-1.2, 0.87]",
            "front foot joint angle (ffoot) in rad, range [-0.5, 0.5]",
            "torso forward (x) velocity in m/s (the reward pays for it)",
            "torso vertical (z) velocity in m/s",
            "torso pitch angular velocity in rad/s",
            "back thigh joint angular velocity in rad/s",
            "back shin joint angular velocity in rad/s",
            "back foot joint angular velocity in rad/s",
            "front thigh joint angular velocity in rad/s",
            "front shin joint angular velocity in rad/s",
            "front foot joint angular velocity in rad/s",
        ],
        act=[
            "torque command on the back thigh joint (bthigh), in [-1, 1] (motor gear 120)",
            "torque command on the back shin joint (bshin), in [-1, 1] (motor gear 90)",
            "torque command on the back foot joint (bfoot), in [-1, 1] (motor gear 60)",
            "torque command on the front thigh joint (fthigh), in [-1, 1] (motor gear 120)",
            "torque command on the front shin joint (fshin), in [-1, 1] (motor gear 60)",
            "torque command on the front foot joint (ffoot), in [-1, 1] (motor gear 30)",
        ],
        summary=(
            "Make a 2-D cheetah-like robot (torso with a back and a front leg of thigh, shin and foot; MuJoCo, "
            "time step 0.05 s) run forward (+x) as fast as possible. Reward each step: forward velocity of the "
            "torso in m/s - 0.1 * sum of squared actions. The robot cannot fall over in a way that ends the "
            "episode: it never terminates and is truncated after 1000 steps. Start: positions perturbed "
            "uniformly by +-0.1 and velocities by 0.1 * standard normal noise. The x position itself is not "
            "observed."
        ),
        # A well-trained TD3 cheetah runs at ~10 m/s, 1000-step horizon: ~1000.
        per_step=10.0,
        episode_steps=1000,
        default_steps=100_000,
        config=functools.partial(_mujoco_xml, "HalfCheetah-v5"),
        tags=("mujoco", "locomotion"),
    )


_XYZ = ("x", "y", "z")
_CINERT = (
    "rotational inertia I_xx", "rotational inertia I_yy", "rotational inertia I_zz",
    "rotational inertia I_xy", "rotational inertia I_xz", "rotational inertia I_yz",
)


def humanoid_descriptions(model: Any) -> tuple[list[str], list[str]]:
    """Observation and action lines of Humanoid-v5, generated from its MuJoCo model's body and joint names.

    The observation is ``qpos[2:]`` (22), ``qvel`` (23), ``cinert[1:]`` (13 bodies x 10), ``cvel[1:]``
    (13 x 6), ``qfrc_actuator[6:]`` (17) and ``cfrc_ext[1:]`` (13 x 6): 348 values.
    """
    hinge_by_qpos: dict[int, str] = {}
    hinge_by_dof: dict[int, str] = {}
    for j in range(model.njnt):
        if int(model.jnt_type[j]) == 3:  # mjJNT_HINGE
            name = model.joint(j).name
            lo, hi = model.jnt_range[j]
            hinge_by_qpos[int(model.jnt_qposadr[j])] = f"{name} joint angle in rad, range {fmt_range(lo, hi)}"
            hinge_by_dof[int(model.jnt_dofadr[j])] = name
    obs: list[str] = []
    # qpos[2:]: root height, root quaternion, hinge angles.
    obs.append("torso height z in m (root free joint; healthy while in (1.0, 2.0), else the episode ends)")
    for c in ("w", "x", "y", "z"):
        obs.append(f"torso orientation quaternion, {c} component (root free joint; upright is w=1, x=y=z=0)")
    for adr in range(7, model.nq):
        obs.append(hinge_by_qpos[adr])
    # qvel: root linear (world frame), root angular (torso frame), hinge velocities.
    for axis in _XYZ:
        extra = " (forward is +x)" if axis == "x" else ""
        obs.append(f"torso linear velocity along world {axis} in m/s{extra}")
    for axis in _XYZ:
        obs.append(f"torso angular velocity about its own {axis} axis in rad/s")
    for dof in range(6, model.nv):
        obs.append(f"{hinge_by_dof[dof]} joint angular velocity in rad/s")
    bodies = [model.body(b).name for b in range(1, model.nbody)]
    for body in bodies:
        for entry in _CINERT:
            obs.append(f"{body} body: {entry} about the whole-body centre of mass (world axes), kg·m^2")
        for axis in _XYZ:
            obs.append(f"{body} body: mass times the {axis} offset of its centre of mass from the whole-body "
                       f"centre of mass, kg·m")
        obs.append(f"{body} body: mass in kg (constant)")
    for body in bodies:
        for axis in _XYZ:
            obs.append(f"{body} body: angular velocity about world {axis} in rad/s (com-based cvel)")
        for axis in _XYZ:
            obs.append(f"{body} body: linear velocity along world {axis} of its point at the whole-body centre "
                       f"of mass, m/s (com-based cvel)")
    for dof in range(6, model.nv):
        obs.append(f"actuator torque currently applied to the {hinge_by_dof[dof]} joint, N·m")
    for body in bodies:
        for axis in _XYZ:
            obs.append(f"{body} body: external (contact) torque about world {axis}, N·m (com-based cfrc_ext)")
        for axis in _XYZ:
            obs.append(f"{body} body: external (contact) force along world {axis}, N (com-based cfrc_ext)")
    act: list[str] = []
    for a in range(model.nu):
        joint = model.joint(int(model.actuator_trnid[a, 0])).name
        lo, hi = model.actuator_ctrlrange[a]
        gear = float(model.actuator_gear[a, 0])
        act.append(f"torque command on the {joint} joint, in {fmt_range(lo, hi)} (motor gear {fmt_num(gear)}: "
                   f"torque = {fmt_num(gear)} x command N·m)")
    return obs, act


def _humanoid() -> Task:
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(_mujoco_xml_path("Humanoid-v5")))
    obs, act = humanoid_descriptions(model)
    return _gym_task(
        "Humanoid-v5",
        obs=obs,
        act=act,
        summary=(
            "Make a 3-D humanoid (torso, abdomen, pelvis, two legs and two arms, 17 hinge joints; MuJoCo, time "
            "step 0.015 s) walk forward (+x) as fast as possible without falling. Reward each step: 5 (for "
            "staying healthy) + 1.25 * forward velocity of the whole-body centre of mass in m/s - 0.1 * sum of "
            "squared actions - min(5e-7 * sum of squared external contact forces, 10). The episode terminates "
            "when the torso height leaves (1.0, 2.0) m (the humanoid fell) and is truncated after 1000 steps. "
            "Start: standing, with positions and velocities perturbed uniformly by +-0.01. The x and y "
            "position are not observed."
        ),
        # A good policy earns ~6 per step (healthy 5 + ~1 m/s), 1000-step horizon: ~600.
        per_step=6.0,
        episode_steps=1000,
        default_steps=100_000,
        config=functools.partial(_mujoco_xml, "Humanoid-v5"),
        tags=("mujoco", "locomotion", "high-dimensional"),
    )


# ----------------------------------------------------------------------------------------------- gym:ID
def _import_namespace(gym_id: str) -> None:
    namespace = gym_id.split("/", 1)[0] if "/" in gym_id else None
    module = _NAMESPACE_MODULES.get(namespace or "")
    if module is not None:
        try:
            importlib.import_module(module)
        except Exception as exc:  # a broken optional package: report it as a task error
            raise TaskError(f"gym:{gym_id}: importing {module} (which registers {namespace}/...) failed: "
                            f"{exc}") from exc


def _registered_hint(gym_id: str) -> str:
    """A pointer to a registered task when ``gym_id`` names the same env (e.g. a PyFlyt waypoint id)."""
    from qshaping.tasks.registry import task_ids

    short = gym_id.split("/", 1)[-1]
    return f" The registered task {short!r} wraps it for qshaping: use that id." if short in task_ids() else ""


def _generic_source(gym_id: str) -> str:
    try:
        cls = _entry_point_class(gym_id)
    except Exception as exc:
        return f"# The entry point of {gym_id} could not be imported here ({exc}); no source is available."
    return class_source(cls)


def generic_gym_task(gym_id: str) -> Task:
    """A :class:`Task` for any Gymnasium id with 1-D ``Box`` observation and action spaces (``gym:ID``).

    Builds the env once to read its spaces. Descriptions are generic ("observation component i"); the episode
    limit is the id's ``max_episode_steps`` (a 1000-step TimeLimit is added when the id has none); ``q_scale``
    is estimated from the id's ``reward_threshold`` when it has one. Raises :class:`TaskError` for unknown ids,
    ids that fail to build, and non-Box or multi-dimensional spaces.
    """
    _import_namespace(gym_id)
    try:
        spec = gym.spec(gym_id)
    except gym.error.Error as exc:
        raise TaskError(f"gym:{gym_id}: not a registered Gymnasium id ({exc}). Registered tasks are listed by "
                        f"`qshaping tasks`.") from exc
    episode_steps = spec.max_episode_steps
    added_limit = episode_steps is None
    if added_limit:
        episode_steps = GENERIC_DEFAULT_EPISODE_STEPS
    maker = functools.partial(make_gym_env, gym_id, GENERIC_DEFAULT_EPISODE_STEPS if added_limit else None)
    try:
        raw = gym.make(gym_id)
    except Exception as exc:
        raise TaskError(f"gym:{gym_id}: gymnasium.make failed: {type(exc).__name__}: {exc}."
                        f"{_registered_hint(gym_id)}") from exc
    try:
        obs_space, act_space = raw.observation_space, raw.action_space
    finally:
        raw.close()
    for kind, space in (("observation", obs_space), ("action", act_space)):
        if not isinstance(space, gym.spaces.Box):
            raise TaskError(f"gym:{gym_id}: its {kind} space is {space}, not a Box; qshaping (TD3) needs "
                            f"continuous Box observations and actions.{_registered_hint(gym_id)}")
        if len(space.shape) != 1:
            raise TaskError(f"gym:{gym_id}: its {kind} space has shape {space.shape}; only 1-D Box spaces are "
                            f"supported.{_registered_hint(gym_id)}")
    obs_dim, act_dim = int(obs_space.shape[0]), int(act_space.shape[0])

    def bounds(space: gym.spaces.Box, i: int) -> str:
        lo, hi = float(space.low[i]), float(space.high[i])
        if np.isinf(lo) and np.isinf(hi):
            return "unbounded"
        return f"in {fmt_range(lo, hi)}"

    obs = [f"observation component {i} (no description available), {bounds(obs_space, i)}" for i in range(obs_dim)]
    act = [f"action component {i} (no description available), {bounds(act_space, i)}" for i in range(act_dim)]
    if spec.reward_threshold is not None and episode_steps > 0:
        # The threshold is an undiscounted episode return: spread it over the episode, then discount.
        q_scale = max(1.0, q_scale_from(float(spec.reward_threshold) / episode_steps, episode_steps))
    else:
        q_scale = GENERIC_DEFAULT_Q_SCALE
    limit_note = (f"qshaping adds a time limit of {episode_steps} steps (the id has none)" if added_limit
                  else f"truncated after {episode_steps} steps")
    summary = (
        f"Gymnasium environment {gym_id}, used through gym:{gym_id} with generic descriptions: read its "
        f"configuration (source code) for the goal, the reward and the meaning of each component. Observation: "
        f"{obs_dim} values; action: {act_dim} values in native units. The episode ends when the env terminates; "
        f"{limit_note}. The q_scale of {fmt_num(q_scale)} is a rough estimate"
        + (" from the id's reward threshold." if spec.reward_threshold is not None else " (no reward threshold).")
    )
    return Task(
        id=f"gym:{gym_id}",
        suite="gymnasium",
        maker=maker,
        obs_dim=obs_dim,
        act_dim=act_dim,
        obs_descriptions=tuple(obs),
        act_descriptions=tuple(act),
        summary=summary,
        config_source=functools.partial(_generic_source, gym_id),
        success_key=None,
        default_steps=GENERIC_DEFAULT_STEPS,
        q_scale=q_scale,
        max_episode_steps=int(episode_steps),
        tags=("generic",),
    )


# ----------------------------------------------------------------------------------------------- registration
TASKS: dict[str, Callable[[], Task]] = dict((
    ("Pendulum-v1", _pendulum),
    ("MountainCarContinuous-v0", _mountain_car),
    ("InvertedPendulum-v5", _inverted_pendulum),
    ("Reacher-v5", _reacher),
    ("Hopper-v5", _hopper),
    ("Walker2d-v5", _walker2d),
    ("HalfCheetah-v5", _half_cheetah),
    ("Humanoid-v5", _humanoid),
))
"""This suite's tasks, in the registry's order (``qshaping.tasks.registry`` reads it)."""
