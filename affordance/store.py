"""A content-keyed folder of finished chunks of one job: resumable, validated, merged.

A long job (labelling a million rows by rollouts) is cut into chunks of rows. Each finished
chunk is written at once, atomically, as an :class:`~affordance.data.AffordanceDataset` archive
(checksummed), so a job killed at any moment loses at most the chunks it was computing. The
store is keyed by the job's content: a JSON-able ``key`` (the policy, the seed, the rollouts, the
measurements, a digest of the inputs: whatever decides the chunk's values). A chunk is reused
only when it loads cleanly, carries the same key and covers exactly the rows asked for; anything
else (a damaged file, another job's chunk, a chunk of other rows) is removed and recomputed.

On-disk layout::

    <root>/
      chunk-<first row>-<last row>.npz   one finished chunk (AffordanceDataset archive)

Each chunk's metadata holds ``"store_key"`` (the SHA-256 of the canonical JSON of ``key``) and
``"store_rows"`` (its row ids); :meth:`ChunkStore.merge` removes both, so the merged dataset's
metadata is the chunks' own.

Only one process may write a store at a time: take an :class:`affordance.locking.FolderLock` on
the folder that holds it (the callers in this library do).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from affordance.data import AffordanceDataset
from affordance.errors import DatasetError, InvalidInputError

__all__ = ["ChunkStore", "key_digest"]

_KEY = "store_key"
_ROWS = "store_rows"


def key_digest(key: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``key`` (sorted keys, no NaN)."""
    try:
        text = json.dumps(dict(key), sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"a chunk store's key must be JSON-serialisable without NaN: {exc}") from None
    return hashlib.sha256(text.encode()).hexdigest()


def _rows(rows: Sequence[int] | np.ndarray) -> list[int]:
    out = [int(r) for r in np.asarray(rows).reshape(-1)]
    if not out:
        raise InvalidInputError("a chunk needs at least one row")
    return out


class ChunkStore:
    """Finished chunks of one job under ``root``, reused only when their ``key`` matches.

    Args:
        root: the folder (created on first write).
        key: JSON-able description of everything that decides a chunk's values.
    """

    def __init__(self, root: str | os.PathLike[str], key: Mapping[str, Any]) -> None:
        self.root = Path(root)
        self.key = dict(key)
        self.digest = key_digest(self.key)

    def __repr__(self) -> str:
        return f"ChunkStore({str(self.root)!r}, key={self.digest[:12]})"

    def path(self, rows: Sequence[int] | np.ndarray) -> Path:
        """The file of the chunk of ``rows`` (named by its first and last row id)."""
        r = _rows(rows)
        return self.root / f"chunk-{r[0]:07d}-{r[-1]:07d}.npz"

    def load(self, rows: Sequence[int] | np.ndarray) -> AffordanceDataset | None:
        """The finished chunk of exactly ``rows`` made under this key, or None. A file at the
        chunk's path that is damaged, of another key or of other rows is removed."""
        r = _rows(rows)
        f = self.path(r)
        if not f.exists():
            return None
        try:
            part = AffordanceDataset.load(f)
        except DatasetError:
            f.unlink(missing_ok=True)
            return None
        if part.metadata.get(_KEY) != self.digest or part.metadata.get(_ROWS) != r or len(part) != len(r):
            f.unlink(missing_ok=True)
            return None
        return part

    def save(self, rows: Sequence[int] | np.ndarray, part: AffordanceDataset) -> Path:
        """Write the finished chunk of ``rows`` (atomic); its metadata gains the store's key."""
        r = _rows(rows)
        if len(part) != len(r):
            raise InvalidInputError(f"a chunk of {len(r)} rows got a dataset of {len(part)} rows")
        self.root.mkdir(parents=True, exist_ok=True)
        tagged = AffordanceDataset(part.X, part.Y, part.measurements, groups=part.groups,
                                   metadata={**part.metadata, _KEY: self.digest, _ROWS: r},
                                   extras=part.extras)
        return tagged.save(self.path(r))

    def finished(self, chunks: Sequence[Sequence[int] | np.ndarray]) -> dict[int, AffordanceDataset]:
        """The chunks (by position in ``chunks``) already finished under this key."""
        done: dict[int, AffordanceDataset] = {}
        for k, rows in enumerate(chunks):
            part = self.load(rows)
            if part is not None:
                done[k] = part
        return done

    @staticmethod
    def merge(parts: Sequence[AffordanceDataset], metadata: Mapping[str, Any] | None = None) -> AffordanceDataset:
        """The chunks stacked in order; metadata ``metadata`` or the first chunk's, without the
        store's bookkeeping entries."""
        if not parts:
            raise InvalidInputError("merge needs at least one chunk")
        merged = AffordanceDataset.concat(list(parts))
        meta = dict(parts[0].metadata if metadata is None else metadata)
        meta.pop(_KEY, None)
        meta.pop(_ROWS, None)
        return AffordanceDataset(merged.X, merged.Y, merged.measurements, groups=merged.groups,
                                 metadata=meta, extras=merged.extras)

    def clear(self) -> None:
        """Remove the store's folder and every chunk in it."""
        shutil.rmtree(self.root, ignore_errors=True)
