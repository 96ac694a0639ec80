"""One content-keyed store of finished chunks of a job: resumable, checksummed, validated, aligned.

A long job (labelling a million rows by rollouts, collecting shards of scenes, evaluating a
policy on thousands of TAGs) is cut into chunks. Each finished chunk is written at once,
atomically and checksummed, so a job killed at any moment loses at most the chunks it was
computing, and a rerun computes only the missing ones. The store is keyed by the job's
*content*: a JSON-able ``key`` holding whatever decides the chunks' values (a configuration
fingerprint, the policy, the seeds, a digest of the inputs). A chunk's own key is the SHA-256 of
the canonical JSON of ``{"store": <the store key's digest>, "chunk": <the chunk's identity>}``
(its index, its rows, whatever tells it from its siblings), so a changed input anywhere gives a
new key and the old chunk is never mistaken for the new one.

A chunk is reused only when it loads cleanly (every array's SHA-256, dtype and shape, and the
manifest's own digest, :mod:`affordance.archive`), carries the expected key and covers what was
asked for. A chunk of another key is stale and removed silently; a *damaged* one (truncated,
flipped bytes, junk) is removed with a :class:`DamagedChunkWarning` and recomputed, or, with
``on_damage="raise"``, raises :class:`ChunkIntegrityError` naming the file.

Two kinds of chunk, one key scheme:

* **arrays** (:meth:`ChunkStore.put`, :meth:`ChunkStore.get`, :meth:`ChunkStore.aligned`): a
  chunk is a mapping of named arrays; :meth:`~ChunkStore.aligned` returns, for each name, the
  arrays of every chunk concatenated in the order given (a missing chunk raises
  :class:`ChunkMissingError`); :meth:`~ChunkStore.retain` removes the chunks of earlier keys;
* **datasets** (:meth:`ChunkStore.save`, :meth:`ChunkStore.load`, :meth:`ChunkStore.merge`): a
  chunk of rows is an :class:`~affordance.data.AffordanceDataset` (what
  :func:`affordance.estimate_consequences` and the labels of a domain keep).

On-disk layout::

    <root>/
      chunk-<first row>-<last row>.npz   a dataset chunk (AffordanceDataset archive); its
                                         metadata holds "store_key" and "store_rows"
      part-<chunk key, 24 hex>.npz       an arrays chunk (archive of format "gam-chunk"); its
                                         manifest holds "store_key", "chunk_key", "chunk", "meta"

:meth:`ChunkStore.merge` removes the bookkeeping entries, so a merged dataset's metadata is the
chunks' own. A store that keeps its chunk list in a manifest of its own (a published dataset
format, e.g. a domain's sharded dataset) uses the same checksummed-file primitives:
:func:`write_checksummed` (atomic write, returns the :class:`ChunkFile` record of name, size and
SHA-256) and :func:`verify_checksummed` (the file exists with that size and SHA-256, else
:class:`ChunkIntegrityError`).

Only one process may write a store at a time: take an :class:`affordance.locking.FolderLock` on
the folder that holds it (the callers in this library do).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from affordance.atomic import write_bytes_atomic
from affordance.data import AffordanceDataset
from affordance.errors import DatasetError, DatasetIntegrityError, InvalidInputError

__all__ = [
    "CHUNK_FORMAT",
    "ChunkFile",
    "ChunkIntegrityError",
    "ChunkMissingError",
    "ChunkStore",
    "DamagedChunkWarning",
    "concat_aligned",
    "key_digest",
    "sha256_file",
    "verify_checksummed",
    "write_checksummed",
]

_KEY = "store_key"
_ROWS = "store_rows"
CHUNK_FORMAT = "gam-chunk"
"""The archive format of an arrays chunk (:meth:`ChunkStore.put`)."""
_CHUNK_VERSION = 1


class ChunkIntegrityError(DatasetIntegrityError):
    """A chunk on disk is truncated, tampered with, or not what its record says."""


class ChunkMissingError(DatasetError):
    """A chunk asked for is not finished in the store."""


class DamagedChunkWarning(UserWarning):
    """A damaged chunk was removed from a store; it is recomputed."""


def _plain(value: Any) -> Any:
    """``value`` with numpy scalars and arrays as Python numbers and lists (for JSON)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def key_digest(key: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``key`` (sorted keys, no whitespace, no NaN; numpy
    scalars and arrays as numbers and lists)."""
    try:
        text = json.dumps(_plain(dict(key)), sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"a chunk store's key must be JSON-serialisable without NaN: {exc}") from None
    return hashlib.sha256(text.encode()).hexdigest()


def _rows(rows: Sequence[int] | np.ndarray) -> list[int]:
    out = [int(r) for r in np.asarray(rows).reshape(-1)]
    if not out:
        raise InvalidInputError("a chunk needs at least one row")
    return out


# -- checksummed files (for stores that keep their own manifest) ------------------------------
@dataclass(frozen=True)
class ChunkFile:
    """One checksummed file of a chunk: its name (relative to the store's folder), size in
    bytes and SHA-256 (hex)."""

    name: str
    bytes: int
    sha256: str


def sha256_file(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of the file at ``path``, read in blocks."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_checksummed(path: str | os.PathLike[str], data: bytes) -> ChunkFile:
    """Write ``data`` to ``path`` atomically (:func:`affordance.atomic.write_bytes_atomic`) and
    return its record (name, size, SHA-256)."""
    target = Path(path)
    write_bytes_atomic(target, data)
    return ChunkFile(name=target.name, bytes=len(data), sha256=hashlib.sha256(data).hexdigest())


def verify_checksummed(root: str | os.PathLike[str], record: Any, *, checksum: bool = True) -> Path:
    """The path of ``record``'s file under ``root`` (``record``: anything with ``name``,
    ``bytes`` and ``sha256``, e.g. a :class:`ChunkFile`) after checking that it exists, has
    the recorded size and (``checksum``) SHA-256; else :class:`ChunkIntegrityError` saying
    which check failed."""
    path = Path(root) / record.name
    if not path.is_file():
        raise ChunkIntegrityError(f"file {record.name} listed in the manifest is missing")
    size = path.stat().st_size
    if size != record.bytes:
        raise ChunkIntegrityError(
            f"{record.name} has {size} bytes, the manifest says {record.bytes} (truncated or replaced)")
    if checksum:
        digest = sha256_file(path)
        if digest != record.sha256:
            raise ChunkIntegrityError(
                f"{record.name} SHA-256 {digest[:12]}... does not match the manifest's "
                f"{record.sha256[:12]}... (tampered or corrupted)")
    return path


# -- the store --------------------------------------------------------------------------------
class ChunkStore:
    """Finished chunks of one job under ``root``, reused only when their key matches.

    Args:
        root: the folder (created on first write).
        key: JSON-able description of everything that decides the chunks' values.
        on_damage: what a damaged chunk file does: ``"recompute"`` (default: removed with a
            :class:`DamagedChunkWarning`, reported as not finished) or ``"raise"``
            (:class:`ChunkIntegrityError`).
    """

    def __init__(self, root: str | os.PathLike[str], key: Mapping[str, Any], *,
                 on_damage: Literal["recompute", "raise"] = "recompute") -> None:
        if on_damage not in ("recompute", "raise"):
            raise InvalidInputError(f"on_damage must be 'recompute' or 'raise', got {on_damage!r}")
        self.root = Path(root)
        self.key = dict(key)
        self.digest = key_digest(self.key)
        self.on_damage = on_damage

    def __repr__(self) -> str:
        return f"ChunkStore({str(self.root)!r}, key={self.digest[:12]})"

    def _damaged(self, path: Path, err: Exception) -> None:
        if self.on_damage == "raise":
            raise ChunkIntegrityError(f"damaged chunk {str(path)!r}: {err}") from err
        warnings.warn(f"removed the damaged chunk {str(path)!r} ({err}); it is recomputed",
                      DamagedChunkWarning, stacklevel=3)
        path.unlink(missing_ok=True)

    # -- arrays chunks ----------------------------------------------------------------------
    def chunk_key(self, chunk: Any) -> str:
        """The key of the chunk whose identity is ``chunk`` (JSON-able: an index, rows, a
        mapping): SHA-256 of the canonical JSON of the store's key digest and ``chunk``."""
        return key_digest({"store": self.digest, "chunk": chunk})

    def chunk_path(self, chunk: Any) -> Path:
        """The file of the arrays chunk ``chunk`` (named by its key)."""
        return self.root / f"part-{self.chunk_key(chunk)[:24]}.npz"

    def put(self, chunk: Any, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any] | None = None) -> Path:
        """Write the finished arrays chunk ``chunk`` (atomic, checksummed); ``meta``: JSON-able
        notes kept beside the arrays (:meth:`get_meta`)."""
        from affordance.archive import write_archive

        if not arrays:
            raise InvalidInputError("a chunk needs at least one array")
        self.root.mkdir(parents=True, exist_ok=True)
        manifest = {"format": CHUNK_FORMAT, "format_version": _CHUNK_VERSION, _KEY: self.digest,
                    "chunk_key": self.chunk_key(chunk), "chunk": _plain(chunk), "meta": _plain(dict(meta or {}))}
        return write_archive(self.chunk_path(chunk), manifest, {str(k): np.asarray(v) for k, v in arrays.items()})

    def _read(self, chunk: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
        from affordance.archive import read_archive

        f = self.chunk_path(chunk)
        if not f.exists():
            return None
        try:
            manifest, arrays = read_archive(f, expected_format=CHUNK_FORMAT, supported_versions=(_CHUNK_VERSION,))
        except DatasetIntegrityError as err:
            self._damaged(f, err)
            return None
        except DatasetError:  # another file at this name (another format): not this chunk
            f.unlink(missing_ok=True)
            return None
        if manifest.get(_KEY) != self.digest or manifest.get("chunk_key") != self.chunk_key(chunk):
            f.unlink(missing_ok=True)  # (a prefix collision of another key: stale)
            return None
        return manifest, arrays

    def get(self, chunk: Any) -> dict[str, np.ndarray] | None:
        """The arrays of the finished chunk ``chunk`` made under this key, or None."""
        found = self._read(chunk)
        return None if found is None else found[1]

    def get_meta(self, chunk: Any) -> dict[str, Any] | None:
        """The ``meta`` the finished chunk ``chunk`` was written with, or None."""
        found = self._read(chunk)
        return None if found is None else dict(found[0].get("meta", {}))

    def finished_arrays(self, chunks: Sequence[Any]) -> dict[int, dict[str, np.ndarray]]:
        """The arrays chunks (by position in ``chunks``) already finished under this key."""
        done: dict[int, dict[str, np.ndarray]] = {}
        for k, chunk in enumerate(chunks):
            arrays = self.get(chunk)
            if arrays is not None:
                done[k] = arrays
        return done

    def aligned(self, chunks: Sequence[Any]) -> dict[str, np.ndarray]:
        """Per array name, the arrays of every chunk of ``chunks`` concatenated along the
        first axis in the order given. Raises :class:`ChunkMissingError` naming the chunks
        not finished, :class:`ChunkIntegrityError` if the chunks disagree on the names,
        dtypes or trailing shapes of their arrays."""
        if not chunks:
            raise InvalidInputError("aligned needs at least one chunk")
        parts = [self.get(c) for c in chunks]
        missing = [k for k, p in enumerate(parts) if p is None]
        if missing:
            raise ChunkMissingError(f"{len(missing)} of {len(chunks)} chunks are not finished in {str(self.root)!r} "
                                    f"(positions {missing[:10]}{' ...' if len(missing) > 10 else ''})")
        return concat_aligned([p for p in parts if p is not None])

    def retain(self, chunks: Sequence[Any]) -> list[Path]:
        """Remove every arrays chunk file in the folder but those of ``chunks`` (stale chunks of
        earlier keys, e.g. after a setting changed); returns the files removed."""
        keep = {self.chunk_path(c).name for c in chunks}
        gone = [f for f in sorted(self.root.glob("part-*.npz")) if f.name not in keep]
        for f in gone:
            f.unlink(missing_ok=True)
        return gone

    # -- dataset chunks ---------------------------------------------------------------------
    def path(self, rows: Sequence[int] | np.ndarray) -> Path:
        """The file of the dataset chunk of ``rows`` (named by its first and last row id)."""
        r = _rows(rows)
        return self.root / f"chunk-{r[0]:07d}-{r[-1]:07d}.npz"

    def load(self, rows: Sequence[int] | np.ndarray) -> AffordanceDataset | None:
        """The finished dataset chunk of exactly ``rows`` made under this key, or None. A file
        at the chunk's path of another key or of other rows is removed; a damaged one as
        ``on_damage`` says."""
        r = _rows(rows)
        f = self.path(r)
        if not f.exists():
            return None
        try:
            part = AffordanceDataset.load(f)
        except DatasetIntegrityError as err:
            self._damaged(f, err)
            return None
        except DatasetError:
            f.unlink(missing_ok=True)
            return None
        if part.metadata.get(_KEY) != self.digest or part.metadata.get(_ROWS) != r or len(part) != len(r):
            f.unlink(missing_ok=True)
            return None
        return part

    def save(self, rows: Sequence[int] | np.ndarray, part: AffordanceDataset) -> Path:
        """Write the finished dataset chunk of ``rows`` (atomic); its metadata gains the key."""
        r = _rows(rows)
        if len(part) != len(r):
            raise InvalidInputError(f"a chunk of {len(r)} rows got a dataset of {len(part)} rows")
        self.root.mkdir(parents=True, exist_ok=True)
        tagged = AffordanceDataset(part.X, part.Y, part.measurements, groups=part.groups,
                                   metadata={**part.metadata, _KEY: self.digest, _ROWS: r},
                                   extras=part.extras)
        return tagged.save(self.path(r))

    def finished(self, chunks: Sequence[Sequence[int] | np.ndarray]) -> dict[int, AffordanceDataset]:
        """The dataset chunks (by position in ``chunks``) already finished under this key."""
        done: dict[int, AffordanceDataset] = {}
        for k, rows in enumerate(chunks):
            part = self.load(rows)
            if part is not None:
                done[k] = part
        return done

    @staticmethod
    def merge(parts: Sequence[AffordanceDataset], metadata: Mapping[str, Any] | None = None) -> AffordanceDataset:
        """The dataset chunks stacked in order; metadata ``metadata`` or the first chunk's,
        without the store's bookkeeping entries."""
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


def concat_aligned(parts: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per array name, ``parts``' arrays concatenated along the first axis in order; every part
    must hold the same names with the same dtypes and trailing shapes
    (:class:`ChunkIntegrityError` otherwise)."""
    if not parts:
        raise InvalidInputError("concat_aligned needs at least one part")
    names = list(parts[0])
    out: dict[str, np.ndarray] = {}
    for k, p in enumerate(parts):
        if sorted(p) != sorted(names):
            raise ChunkIntegrityError(f"chunk {k} holds arrays {sorted(p)}, chunk 0 holds {sorted(names)}")
    for name in names:
        arrays = [np.asarray(p[name]) for p in parts]
        first = arrays[0]
        for k, a in enumerate(arrays):
            if a.ndim == 0 or a.dtype != first.dtype or a.shape[1:] != first.shape[1:]:
                raise ChunkIntegrityError(
                    f"array {name!r}: chunk {k} is {a.dtype} {a.shape}, chunk 0 is {first.dtype} {first.shape} "
                    "(chunks must agree on dtype and trailing shape, and have a first axis)")
        out[name] = np.concatenate(arrays, axis=0)
    return out
