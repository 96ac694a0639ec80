"""Pickle-free archives: a zip of ``.npy`` arrays plus a JSON manifest, written atomically.

Used by :mod:`affordance.data` (datasets) and :mod:`affordance.mlp` (fitted predictors). An
archive is a plain zip file, readable by ``numpy.load(path, allow_pickle=False)`` for its
arrays and by ``unzip -p path manifest.json`` for its manifest. The manifest records, for
every array, its dtype, shape and the SHA-256 of its ``.npy`` bytes; :func:`read_archive`
checks all three, so a truncated, bit-flipped or tampered archive raises
:class:`~affordance.errors.DatasetIntegrityError` naming the file and the entry.

Writes go to a temporary file in the destination folder and are moved into place with
``os.replace``, so a reader never sees a half-written archive.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from affordance.errors import DatasetError, DatasetIntegrityError, InvalidInputError
from affordance.measurements import Measurement

__all__ = [
    "MANIFEST_NAME",
    "measurements_from_json",
    "measurements_to_json",
    "read_archive",
    "sha256_hex",
    "write_archive",
]

MANIFEST_NAME = "manifest.json"


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _encode_float(x: float) -> float | str:
    """JSON has no infinity: write +-inf as the strings ``"inf"`` / ``"-inf"``."""
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return float(x)


def _decode_float(x: float | str) -> float:
    if isinstance(x, str):
        if x not in ("inf", "-inf"):
            raise InvalidInputError(f"expected a number, 'inf' or '-inf', got {x!r}")
        return math.inf if x == "inf" else -math.inf
    return float(x)


def measurements_to_json(measurements: Sequence[Measurement]) -> list[dict[str, Any]]:
    """Measurements as JSON-able dicts (bounds ``None`` stays ``None``; infinities as strings)."""
    out = []
    for m in measurements:
        bounds = None if m.bounds is None else [_encode_float(b) for b in m.bounds]
        out.append(
            {"name": m.name, "kind": m.kind, "bounds": bounds, "unit": m.unit,
             "description": m.description}
        )
    return out


def measurements_from_json(items: Sequence[Mapping[str, Any]]) -> tuple[Measurement, ...]:
    out = []
    for item in items:
        data = dict(item)
        if data.get("bounds") is not None:
            lo, hi = data["bounds"]
            data["bounds"] = (_decode_float(lo), _decode_float(hi))
        out.append(Measurement(**data))
    return tuple(out)


def _npy_bytes(array: np.ndarray) -> bytes:
    if array.dtype.hasobject:
        raise InvalidInputError(
            f"cannot store an object array (dtype {array.dtype}) without pickle; "
            "use numeric or fixed-width string dtypes"
        )
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asarray(array), allow_pickle=False)
    return buf.getvalue()


def write_archive(
    path: str | os.PathLike[str],
    manifest: Mapping[str, Any],
    arrays: Mapping[str, np.ndarray],
    *,
    compress: bool = False,
) -> Path:
    """Write ``arrays`` and ``manifest`` (plus per-array checksums) to ``path`` atomically.

    The manifest gains an ``"arrays"`` entry: ``{name: {"dtype", "shape", "sha256"}}``.
    Returns the path written.
    """
    path = Path(path)
    if path.is_dir():
        raise DatasetError(f"cannot write archive to {str(path)!r}: it is a directory")
    path.parent.mkdir(parents=True, exist_ok=True)
    blobs = {name: _npy_bytes(np.asarray(a)) for name, a in arrays.items()}
    full = dict(manifest)
    full["arrays"] = {
        name: {"dtype": np.asarray(arrays[name]).dtype.str,
               "shape": list(np.asarray(arrays[name]).shape),
               "sha256": sha256_hex(blob)}
        for name, blob in blobs.items()
    }
    try:
        manifest_bytes = json.dumps(full, indent=2, sort_keys=True, allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"manifest for {str(path)!r} is not JSON-serialisable: {exc}") from None
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            with zipfile.ZipFile(fh, "w", compression=method) as zf:
                zf.writestr(MANIFEST_NAME, manifest_bytes)
                for name, blob in blobs.items():
                    zf.writestr(f"{name}.npy", blob)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_archive(
    path: str | os.PathLike[str], *, expected_format: str, supported_versions: Sequence[int]
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read and verify an archive written by :func:`write_archive`.

    Checks, in order: the file exists; it is a complete zip; the manifest parses and names
    ``expected_format`` at a supported ``format_version``; every array the manifest lists is
    present, its SHA-256 matches, and its dtype and shape match the manifest.

    Raises:
        DatasetError: the file is missing or not of the expected format/version.
        DatasetIntegrityError: truncated, corrupted or tampered content.
    """
    path = Path(path)
    where = repr(str(path))
    if not path.is_file():
        raise DatasetError(f"no such file: {where}")
    try:
        zf = zipfile.ZipFile(path, "r")
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise DatasetIntegrityError(
            f"{where} is not a complete archive (truncated or corrupted): {exc}"
        ) from None
    with zf:
        names = set(zf.namelist())
        if MANIFEST_NAME not in names:
            raise DatasetIntegrityError(f"{where} has no {MANIFEST_NAME}; entries: {sorted(names)}")
        try:
            manifest = json.loads(zf.read(MANIFEST_NAME).decode())
        except (zipfile.BadZipFile, OSError, ValueError, UnicodeDecodeError) as exc:
            raise DatasetIntegrityError(f"{where}: {MANIFEST_NAME} is corrupted: {exc}") from None
        if not isinstance(manifest, dict):
            raise DatasetIntegrityError(f"{where}: {MANIFEST_NAME} is not a JSON object")
        fmt = manifest.get("format")
        if fmt != expected_format:
            raise DatasetError(f"{where} holds format {fmt!r}, expected {expected_format!r}")
        version = manifest.get("format_version")
        if version not in supported_versions:
            raise DatasetError(
                f"{where} has format_version {version!r}; this library reads versions "
                f"{list(supported_versions)}"
            )
        specs = manifest.get("arrays")
        if not isinstance(specs, dict):
            raise DatasetIntegrityError(f"{where}: manifest lists no arrays")
        arrays: dict[str, np.ndarray] = {}
        for name, spec in specs.items():
            entry = f"{name}.npy"
            if entry not in names:
                raise DatasetIntegrityError(f"{where}: array entry {entry!r} is missing")
            try:
                blob = zf.read(entry)
            except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
                raise DatasetIntegrityError(f"{where}: entry {entry!r} is corrupted: {exc}") from None
            if sha256_hex(blob) != spec.get("sha256"):
                raise DatasetIntegrityError(
                    f"{where}: checksum mismatch for {entry!r} (content differs from the manifest)"
                )
            try:
                array = np.lib.format.read_array(io.BytesIO(blob), allow_pickle=False)
            except (ValueError, OSError, EOFError) as exc:
                raise DatasetIntegrityError(f"{where}: entry {entry!r} is not a valid array: {exc}") from None
            if array.dtype.str != spec.get("dtype") or list(array.shape) != spec.get("shape"):
                raise DatasetIntegrityError(
                    f"{where}: {entry!r} has dtype {array.dtype.str} shape {list(array.shape)}, "
                    f"manifest says {spec.get('dtype')} {spec.get('shape')}"
                )
            arrays[name] = array
    return manifest, arrays
