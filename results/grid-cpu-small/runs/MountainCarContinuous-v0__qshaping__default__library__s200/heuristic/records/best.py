"""Heuristic for MountainCarContinuous-v0. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "MountainCarContinuous-v0"
OBS_DIM = 2
ACT_DIM = 1

# obs = (position in [-1.2, 0.6], velocity in [-0.07, 0.07]); action = force in [-1, 1]; the goal is x >= 0.45
# (+100 once), minus 0.1 * force^2 per step. The engine is too weak to climb directly: pump energy by pushing
# along the velocity (and leftwards from rest, to start the swing).
Q_GOOD = 50.0
Q_BAD = 30.0
MAX_GIVEN = 2000


def _controller(s):
    pos, vel = s[:, 0], s[:, 1]
    u = np.where(vel > 1e-4, 1.0, np.where(vel < -1e-4, -1.0, np.where(pos > -0.5, -1.0, 1.0)))
    return u[:, None]


def _synthesise(n, rng):
    return np.stack([rng.uniform(-1.2, 0.5, n), rng.uniform(-0.07, 0.07, n)], axis=1)


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: full force along the velocity. Bad: force against the velocity, or doing (almost) nothing."""
    states = np.asarray(states, dtype=np.float64).reshape(-1, OBS_DIM)
    if len(states) > MAX_GIVEN:
        states = states[np.sort(rng.choice(len(states), MAX_GIVEN, replace=False))]
    s = np.concatenate([states, _synthesise(min(len(states), 500), rng)])
    a = _controller(s)
    # energy relative to the goal: kinetic + potential (height = sin(3x)), 0 at the bottom, 1 about the goal
    energy = np.clip((0.5 * (s[:, 1] / 0.07) ** 2 * 0.3 + (np.sin(3 * s[:, 0]) + 1.0) * 0.5), 0.0, 1.0)
    q_good = Q_GOOD * (0.5 + 0.5 * energy)

    a_weaker = np.clip(a * rng.uniform(0.6, 1.0, a.shape), -1.0, 1.0)
    good_states = np.concatenate([s, s])
    good_actions = np.concatenate([a, a_weaker])
    good_q = np.concatenate([q_good, 0.8 * q_good])

    a_opp = -a
    idle = rng.uniform(-0.1, 0.1, a.shape)          # "do nothing": TD3's local optimum, never reaches the flag
    bad_states = np.concatenate([s, s])
    bad_actions = np.concatenate([a_opp, idle])
    bad_q = np.concatenate([-Q_BAD * np.ones(len(s)), -0.3 * Q_BAD * np.ones(len(s))])
    return {
        "good_states": good_states, "good_actions": good_actions, "good_q": good_q,
        "bad_states": bad_states, "bad_actions": bad_actions, "bad_q": bad_q,
    }
