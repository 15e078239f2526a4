"""Heuristic for Pendulum-v1. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1

# Pendulum-v1 dynamics (g=10, m=1, l=1): theta_dd = 15 sin(theta) + 3 u, |u| <= 2, theta = 0 is upright.
# Rewards are -(theta^2 + 0.1 theta_d^2 + 0.001 u^2) per step (at most ~16.3), 200 steps.
MAX_TORQUE = 2.0
Q_GOOD = 60.0   # positive "promising" values; upright states get the most
Q_BAD = 60.0
MAX_GIVEN = 2000


def _controller(s):
    """Energy-pumping swing-up far from the top, PD stabilisation near it."""
    cos_t, sin_t, thd = s[:, 0], s[:, 1], s[:, 2]
    th = np.arctan2(sin_t, cos_t)
    energy = 0.5 * thd ** 2 + 15.0 * cos_t          # 15 at rest upright
    # pump: torque along the velocity while below the top's energy, against it when above
    pump = MAX_TORQUE * np.sign(thd * (15.0 - energy) + 1e-9 * (thd == 0))
    pump = np.where(np.absolute(thd) < 1e-3, MAX_TORQUE, pump)   # at rest at the bottom: kick
    pd = -(10.0 * th + 2.0 * thd)
    u = np.where(cos_t > 0.8, pd, pump)
    return np.clip(u, -MAX_TORQUE, MAX_TORQUE)[:, None]


def _synthesise(n, rng):
    th = rng.uniform(-np.pi, np.pi, n)
    thd = rng.uniform(-8.0, 8.0, n)
    return np.stack([np.cos(th), np.sin(th), thd], axis=1)


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: the swing-up/PD torque (and small perturbations of it). Bad: the opposite torque, far-off torques."""
    states = np.asarray(states, dtype=np.float64).reshape(-1, OBS_DIM)
    if len(states) > MAX_GIVEN:
        states = states[np.sort(rng.choice(len(states), MAX_GIVEN, replace=False))]
    s = np.concatenate([states, _synthesise(min(len(states), 500), rng)])
    a = _controller(s)
    upright = 0.5 * (1.0 + s[:, 0])                  # 1 at the top, 0 at the bottom
    q_good = Q_GOOD * (0.3 + 0.7 * upright)

    a_noisy = np.clip(a + rng.normal(0.0, 0.2, a.shape), -MAX_TORQUE, MAX_TORQUE)
    good_states = np.concatenate([s, s])
    good_actions = np.concatenate([a, a_noisy])
    good_q = np.concatenate([q_good, 0.8 * q_good])

    a_opp = np.clip(-a, -MAX_TORQUE, MAX_TORQUE)
    # a torque at least 1.5 away from the controller's (the far side of the range)
    far = np.where(a[:, 0] > 0, rng.uniform(-MAX_TORQUE, -0.5, len(s)), rng.uniform(0.5, MAX_TORQUE, len(s)))
    far = np.clip(far, np.maximum(-MAX_TORQUE, a[:, 0] - 4.0), MAX_TORQUE)[:, None]
    far = np.where(np.absolute(far - a) < 1.5, a_opp, far)
    bad_states = np.concatenate([s, s])
    bad_actions = np.concatenate([a_opp, far])
    q_bad = -Q_BAD * (0.3 + 0.7 * upright)
    bad_q = np.concatenate([q_bad, 0.8 * q_bad])
    return {
        "good_states": good_states, "good_actions": good_actions, "good_q": good_q,
        "bad_states": bad_states, "bad_actions": bad_actions, "bad_q": bad_q,
    }
