"""Learning-curve figure of a DQN run: greedy evaluation return (and success when the
environment reports it) against environment steps, from the rows of ``curve.csv``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from domains.hooks.figures import save_figure

__all__ = ["plot_curve"]


def plot_curve(rows: Sequence[dict[str, float]], path: Path, title: str = "double DQN") -> Path:
    """Write the curve of ``rows`` (each with ``step`` and ``return``) to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = [k for k in ("success", "drop", "out_of_workspace") if rows and k in rows[0]]
    fig, axes = plt.subplots(1, 2 if rates else 1, figsize=(9 if rates else 5, 3.4), squeeze=False)
    steps = [r["step"] for r in rows]
    ax: Any = axes[0][0]
    ax.plot(steps, [r["return"] for r in rows], marker="o", ms=3)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("mean greedy return")
    ax.grid(alpha=0.3)
    if rates:
        ax2: Any = axes[0][1]
        for k in rates:
            ax2.plot(steps, [r[k] for r in rows], marker="o", ms=3, label=k)
        ax2.set_xlabel("environment steps")
        ax2.set_ylabel("rate (validation episodes)")
        ax2.set_ylim(-0.02, 1.02)
        ax2.legend(fontsize=8)
        ax2.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    try:
        return save_figure(fig, path)
    finally:
        plt.close(fig)
