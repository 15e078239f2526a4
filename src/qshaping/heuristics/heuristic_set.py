"""The only thing the agent side receives from a heuristic: arrays of good and bad (state, action, Q) triples.

States are raw observations and actions are in the task's native units, exactly as the heuristic program
returned them (after validation). :meth:`HeuristicSet.normalized_actions` maps actions to the agent's
[-1, 1] box. Nothing here knows about LLMs, prompts or code.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

ARRAY_KEYS = ("good_states", "good_actions", "good_q", "bad_states", "bad_actions", "bad_q")


class HeuristicSetError(ValueError):
    """Arrays that do not form a valid heuristic set for the task."""


@dataclass(frozen=True)
class HeuristicSet:
    """Good triples (Q > 0) and bad triples (Q <= 0), float32, plus where they came from."""

    good_states: np.ndarray
    good_actions: np.ndarray
    good_q: np.ndarray
    bad_states: np.ndarray
    bad_actions: np.ndarray
    bad_q: np.ndarray
    provenance: Mapping[str, Any] = field(default_factory=dict)

    @property
    def n_good(self) -> int:
        return int(self.good_q.shape[0])

    @property
    def n_bad(self) -> int:
        return int(self.bad_q.shape[0])

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, Any], obs_dim: int, act_dim: int,
                    low: np.ndarray, high: np.ndarray, provenance: Mapping[str, Any] | None = None,
                    bound_tol: float = 1e-6) -> "HeuristicSet":
        """Validate raw arrays (shapes, finiteness, Q signs, action bounds) and build a set.

        Raises :class:`HeuristicSetError` naming the first problem found.
        """
        missing = [k for k in ARRAY_KEYS if k not in arrays]
        if missing:
            raise HeuristicSetError(f"missing key(s): {', '.join(missing)}")
        out: dict[str, np.ndarray] = {}
        for k in ARRAY_KEYS:
            try:
                a = np.asarray(arrays[k], dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise HeuristicSetError(f"{k} is not a numeric array: {e}") from e
            if not np.all(np.isfinite(a)):
                raise HeuristicSetError(f"{k} contains NaN or inf")
            out[k] = a
        low = np.asarray(low, dtype=np.float64)
        high = np.asarray(high, dtype=np.float64)
        for kind in ("good", "bad"):
            s, a, q = out[f"{kind}_states"], out[f"{kind}_actions"], out[f"{kind}_q"]
            if q.ndim == 2 and q.shape[1] == 1:
                q = out[f"{kind}_q"] = q[:, 0]
            if s.ndim != 2 or s.shape[1] != obs_dim:
                raise HeuristicSetError(f"{kind}_states has shape {s.shape}, expected (N, {obs_dim})")
            if a.ndim != 2 or a.shape[1] != act_dim:
                raise HeuristicSetError(f"{kind}_actions has shape {a.shape}, expected (N, {act_dim})")
            if q.ndim != 1:
                raise HeuristicSetError(f"{kind}_q has shape {q.shape}, expected (N,)")
            if not (s.shape[0] == a.shape[0] == q.shape[0]):
                raise HeuristicSetError(f"{kind} arrays disagree in length: states {s.shape[0]}, "
                                        f"actions {a.shape[0]}, q {q.shape[0]}")
            if a.size and (np.any(a < low - bound_tol) or np.any(a > high + bound_tol)):
                raise HeuristicSetError(f"{kind}_actions fall outside the action bounds [{low.tolist()}, {high.tolist()}]")
        if out["good_q"].shape[0] == 0:
            raise HeuristicSetError("no good triples (good_q is empty)")
        if np.any(out["good_q"] <= 0):
            raise HeuristicSetError("good_q must be > 0 everywhere")
        if np.any(out["bad_q"] > 0):
            raise HeuristicSetError("bad_q must be <= 0 everywhere")
        return cls(**{k: out[k].astype(np.float32) for k in ARRAY_KEYS}, provenance=dict(provenance or {}))

    def normalized_actions(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(good, bad) actions mapped from native [low, high] to the agent's [-1, 1]."""
        low = np.asarray(low, np.float32)
        span = np.asarray(high, np.float32) - low

        def f(a: np.ndarray) -> np.ndarray:
            return np.clip(2.0 * (a - low) / span - 1.0, -1.0, 1.0).astype(np.float32)

        return f(self.good_actions), f(self.bad_actions)

    def save(self, path: Path) -> None:
        """Write the arrays as ``.npz`` and the provenance as a JSON sidecar (``path`` + ``.json``)."""
        path = Path(path)
        with open(path, "wb") as fh:
            np.savez(fh, **{k: getattr(self, k) for k in ARRAY_KEYS})
        Path(str(path) + ".json").write_text(json.dumps(dict(self.provenance), indent=2, default=str) + "\n")

    @classmethod
    def load(cls, path: Path) -> "HeuristicSet":
        """Read a set written by :meth:`save`."""
        path = Path(path)
        with np.load(path) as z:
            arrays = {k: z[k] for k in ARRAY_KEYS}
        side = Path(str(path) + ".json")
        prov = json.loads(side.read_text()) if side.exists() else {}
        return cls(**arrays, provenance=prov)
