"""Reward for MountainCarContinuous-v0. Provenance: written by the qshaping developers, not an LLM (2026-12-16),
from the task description: the goal bonus and the engine cost of the task, plus the gain in mechanical energy."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "MountainCarContinuous-v0"
OBS_DIM = 2
ACT_DIM = 1
# Observation bounds (per index, as the env declares them): 0: [-1.2, 0.6], 1: [-0.07, 0.07]
# Action bounds: low [-1], high [1]

GOAL_X = 0.45
# Each step velocity += 0.0015 * force - 0.0025 * cos(3 x): gravity derives from the potential
# V(x) = 0.0025 / 3 * sin(3 x), so E = v^2 / 2 + V(x) only grows through the engine. From the valley floor
# (E ~ -0.00083) to the flag (E ~ +0.00081) is ENERGY_SPAN; the energy term pays ENERGY_SCALE for all of it,
# summed over the steps that earn it (a difference of a potential: rocking back and forth does not pay twice).
ENERGY_SPAN = 0.00165
ENERGY_SCALE = 50.0


def energy(state: np.ndarray) -> np.ndarray:
    """Mechanical energy per unit mass of each state, in the env's units."""
    return 0.5 * state[:, 1] ** 2 + 0.0025 / 3.0 * np.sin(3.0 * state[:, 0])


def reward(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> tuple:
    """The task's +100 on reaching the flag and -0.1 force^2, plus the energy gained this step."""
    goal = np.where(next_obs[:, 0] >= GOAL_X, 100.0, 0.0)
    effort = -0.1 * action[:, 0] ** 2
    energy_gain = ENERGY_SCALE * (energy(next_obs) - energy(obs)) / ENERGY_SPAN
    total = goal + effort + energy_gain
    return total, {"goal": goal, "effort": effort, "energy_gain": energy_gain}
