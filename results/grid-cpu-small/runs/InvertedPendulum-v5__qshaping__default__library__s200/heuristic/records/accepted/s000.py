"""Heuristic for InvertedPendulum-v5. Provenance: hand-written reference program by the qshaping developers (not LLM output), 2026-12-12."""
import numpy as np
# Allowed imports: numpy, math, random, itertools, functools, collections, dataclasses, typing.
# No file, network or process access; no attribute names that start with "_" (except __init__).

TASK = "InvertedPendulum-v5"
OBS_DIM = 4
ACT_DIM = 1

# obs = (cart position, pole angle, cart velocity, pole angular velocity); action = force on the cart in [-3, 3].
# +1 reward per step while |angle| <= 0.2, up to 1,000 steps. Pushing the cart towards +x tips the pole towards
# negative angles, so the balancing force pushes the cart under the pole: u = +k1*angle + k2*angle_vel, plus
# small cart terms (with the same, "non-minimum-phase" sign) that keep the cart near the centre.
GAINS = np.array([0.5, 20.0, 1.0, 3.0])   # on (x, angle, x_vel, angle_vel)
MAX_FORCE = 3.0
Q_GOOD = 60.0
Q_BAD = 40.0
MAX_GIVEN = 2000


def _controller(s):
    return np.clip(s @ GAINS, -MAX_FORCE, MAX_FORCE)[:, None]


def _synthesise(n, rng):
    return np.stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.2, 0.2, n),
                     rng.uniform(-1.0, 1.0, n), rng.uniform(-2.0, 2.0, n)], axis=1)


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: the balancing force (and small perturbations). Bad: the opposite force, full force the wrong way."""
    states = np.asarray(states, dtype=np.float64).reshape(-1, OBS_DIM)
    if len(states) > MAX_GIVEN:
        states = states[np.sort(rng.choice(len(states), MAX_GIVEN, replace=False))]
    s = np.concatenate([states, _synthesise(min(len(states), 500), rng)])
    a = _controller(s)
    margin = np.clip(1.0 - np.absolute(s[:, 1]) / 0.2, 0.0, 1.0)     # how far from falling over
    q_good = Q_GOOD * (0.3 + 0.7 * margin)

    a_noisy = np.clip(a + rng.normal(0.0, 0.3, a.shape), -MAX_FORCE, MAX_FORCE)
    good_states = np.concatenate([s, s])
    good_actions = np.concatenate([a, a_noisy])
    good_q = np.concatenate([q_good, 0.8 * q_good])

    wrong_way = np.where(a >= 0, -1.0, 1.0)
    a_opp = np.clip(-a, -MAX_FORCE, MAX_FORCE)
    a_full_wrong = wrong_way * rng.uniform(0.6 * MAX_FORCE, MAX_FORCE, a.shape)
    bad_states = np.concatenate([s, s])
    bad_actions = np.concatenate([a_opp, a_full_wrong])
    q_bad = -Q_BAD * (0.3 + 0.7 * (1.0 - margin))
    bad_q = np.concatenate([q_bad, q_bad])
    return {
        "good_states": good_states, "good_actions": good_actions, "good_q": good_q,
        "bad_states": bad_states, "bad_actions": bad_actions, "bad_q": bad_q,
    }
