"""The arrays of a saved archive (an ``.npz`` zip of ``.npy`` members) by a digest of each, for
tests that compare outputs array by array rather than by the file's bytes (a manifest may change
form while no array does)."""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np


def archive_arrays(path: Path, digest: Callable[[np.ndarray], str]) -> dict[str, str]:
    """``{member name: digest(array)}`` for every ``.npy`` member of the archive ``path``, in name order."""
    out = {}
    with zipfile.ZipFile(path) as zf:
        for name in sorted(zf.namelist()):
            if name.endswith(".npy"):
                with zf.open(name) as fh:
                    out[name] = digest(np.lib.format.read_array(fh, allow_pickle=False))
    return out
