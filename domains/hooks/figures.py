"""Figure writing: images and matplotlib figures to PNG, atomically
(:mod:`affordance.atomic`: a reader never sees a half-written picture)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from affordance.atomic import write_bytes_atomic

__all__ = ["save_figure", "save_png"]


def save_png(image: np.ndarray, path: Path | str) -> Path:
    """Write an (H, W, 3) uint8 image to ``path`` atomically; returns the path."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG", optimize=True)
    write_bytes_atomic(path, buf.getvalue())
    return Path(path)


def save_figure(fig: Any, path: Path | str) -> Path:
    """Write a matplotlib figure to ``path`` as PNG atomically; returns the path."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    write_bytes_atomic(path, buf.getvalue())
    return Path(path)
