"""Learning-curve figure of a DQN run: greedy evaluation return (and success when the
environment reports it) against environment steps, from the rows of ``curve.csv``."""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from domains.hooks.figures import save_figure

__all__ = ["plot_curve", "plot_seed_curves", "read_curve"]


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
    return _save(fig, path, title)


def _save(fig: Any, path: Path, title: str) -> Path:
    import matplotlib.pyplot as plt

    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    try:
        return save_figure(fig, path)
    finally:
        plt.close(fig)


def read_curve(path: str | Path) -> list[dict[str, float]]:
    """The rows of a ``curve.csv`` as floats (an empty list for a header-only file)."""
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(f)]


def plot_seed_curves(curves: Mapping[str, Sequence[dict[str, float]]], path: Path,
                     title: str = "double DQN, one line per training seed") -> Path:
    """Several runs' curves in one figure (greedy return, and success on the validation
    episodes when present): ``curves`` maps a label (e.g. "CM seed 0") to its rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    has_success = any(rows and "success" in rows[0] for rows in curves.values())
    fig, axes = plt.subplots(1, 2 if has_success else 1, figsize=(9 if has_success else 5, 3.4), squeeze=False)
    for label, rows in curves.items():
        steps = [r["step"] for r in rows]
        axes[0][0].plot(steps, [r["return"] for r in rows], marker="o", ms=3, label=label)
        if has_success and rows and "success" in rows[0]:
            axes[0][1].plot(steps, [r["success"] for r in rows], marker="o", ms=3, label=label)
    axes[0][0].set_ylabel("mean greedy return")
    if has_success:
        axes[0][1].set_ylabel("success (validation episodes)")
        axes[0][1].set_ylim(-0.02, 1.02)
    for ax in axes[0]:
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, path, title)
