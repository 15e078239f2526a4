"""Learning-curve plots from run folders (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Optional, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from qshaping.experiments.metrics import Curve, run_curves  # noqa: E402


def plot_learning_curves(runs: Mapping[str, Path], out: Path, title: str = "",
                         threshold: Optional[float] = None) -> Path:
    """One PNG, two panels: mean +- std eval return of each run's reported members against per-agent steps
    (left) and against env steps per reported agent, dropped members included (right)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for label, run_dir in runs.items():
        curves: Sequence[Curve] = run_curves(Path(run_dir))
        if not curves:
            continue
        n = min(len(c.returns) for c in curves)
        ys = np.array([c.returns[-n:] for c in curves])
        for ax, axis in zip(axes, ("steps", "cost")):
            x = getattr(curves[0], axis)[-n:]
            m, s = ys.mean(axis=0), ys.std(axis=0)
            ax.plot(x, m, marker="o", ms=3, label=f"{label} (n={len(curves)})")
            ax.fill_between(x, m - s, m + s, alpha=0.2)
    for ax, xl in zip(axes, ("per-agent env steps", "env steps per reported agent (all members counted)")):
        ax.set_xlabel(xl)
        ax.grid(alpha=0.3)
        if threshold is not None:
            ax.axhline(threshold, color="grey", ls="--", lw=1, label="80% of peak")
    axes[0].set_ylabel("eval return (deterministic episodes)")
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
