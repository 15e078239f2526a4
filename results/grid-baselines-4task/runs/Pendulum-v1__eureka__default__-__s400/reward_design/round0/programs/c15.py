"""Reward for Pendulum-v1. Provenance: written by the qshaping developers, not an LLM (2026-12-16), from the
task description: the task's own cost (angle, velocity, torque) plus an energy term for the swing-up."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1
# Observation bounds (per index, as the env declares them): 0: [-1, 1], 1: [-1, 1], 2: [-8, 8]
# Action bounds: low [-2], high [2]

# A uniform rod (m = 1 kg, l = 1 m, g = 10 m/s^2) about its pivot: E = (m l^2 / 3) w^2 / 2 + m g (l / 2) cos(th)
# = w^2 / 6 + 5 cos(th); upright and still, E = 5. The motor cannot lift the rod directly, so a term that
# rewards reaching the upright energy guides the back-and-forth swing that the angle cost alone does not.
E_UP = 5.0
W_ENERGY = 0.2


def reward(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> tuple:
    """Angle, velocity and torque costs of the reached state (as the task scores them), plus an energy cost."""
    theta = np.arctan2(next_obs[:, 1], next_obs[:, 0])       # wrapped to [-pi, pi], 0 = upright
    theta_dot = next_obs[:, 2]
    torque = action[:, 0]
    upright = -theta ** 2
    velocity = -0.1 * theta_dot ** 2
    effort = -0.001 * torque ** 2
    energy = theta_dot ** 2 / 6.0 + 5.0 * next_obs[:, 0]
    energy_gap = -W_ENERGY * np.abs(energy - E_UP)
    total = upright + velocity + effort + energy_gap
    return total, {"upright": upright, "velocity": velocity, "effort": effort, "energy_gap": energy_gap}
