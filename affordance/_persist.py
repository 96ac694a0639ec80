"""Pickle-free archives: a zip of ``.npy`` arrays plus a JSON manifest, written atomically.

Used by :mod:`affordance.data` (datasets), the predictors and, through
:mod:`affordance.archive`, other packages. An archive is a plain zip file, readable by
``numpy.load(path, allow_pickle=False)`` for its arrays and by ``unzip -p path manifest.json``
for its manifest. The manifest records, for every array, its dtype, shape and the SHA-256 of
its ``.npy`` bytes, and (archive version 2) its own digest ``manifest_sha256``, the SHA-256 of
the canonical JSON of all its other keys (:func:`manifest_digest`). :func:`read_archive` checks
all of them, so a truncated, bit-flipped or tampered archive, a hand-edited manifest included,
raises :class:`~affordance.errors.DatasetIntegrityError` naming the file and what failed. The
digest is an integrity check, not a signature: whoever rewrites a file on purpose can
recompute it.

Writes go through :func:`affordance.atomic.write_bytes_atomic` (temporary file in the
destination folder, fsync, ``os.replace``), so a reader never sees a half-written archive.

Reading never lets a foreign exception escape: whatever the damage (truncation at any offset,
flipped bytes, appended junk, a hand-edited manifest with wrong types), :func:`read_archive`
and the ``*_from_json`` helpers raise the library's own
:class:`~affordance.errors.DatasetIntegrityError` (or ``InvalidInputError`` for the helpers,
which the loaders turn into ``DatasetIntegrityError``).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import struct
import warnings
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from affordance.atomic import write_bytes_atomic
from affordance.errors import (
    DatasetError,
    DatasetIntegrityError,
    InvalidInputError,
    InvalidTypeError,
    LegacyArchiveWarning,
    PersistenceError,
)
from affordance.measurements import Measurement

__all__ = [
    "ARCHIVE_VERSION",
    "MANIFEST_NAME",
    "as_path",
    "json_dict",
    "json_int",
    "json_list",
    "manifest_digest",
    "measurements_from_json",
    "measurements_to_json",
    "read_archive",
    "sha256_hex",
    "write_archive",
]

MANIFEST_NAME = "manifest.json"


ARCHIVE_VERSION = 2
"""The container's version: 2 puts the manifest under :data:`DIGEST_KEY`; 1 (no digest, the
archives written before 2026-12-20) is still read, with a :class:`LegacyArchiveWarning`."""
ARCHIVE_VERSION_KEY = "archive_version"
DIGEST_KEY = "manifest_sha256"
RESERVED_KEYS = ("arrays", ARCHIVE_VERSION_KEY, DIGEST_KEY)


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def manifest_digest(manifest: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``manifest`` without its :data:`DIGEST_KEY`: keys
    sorted, no whitespace, UTF-8, numbers as Python writes them. The digest is of the values,
    not of the bytes on disk, so re-indenting the file (or re-zipping it) keeps it valid, while
    any change of a key or a value does not. Raises ValueError/TypeError for non-JSON values."""
    body = {k: v for k, v in manifest.items() if k != DIGEST_KEY}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    return sha256_hex(text.encode())


def _encode_float(x: float) -> float | str:
    """JSON has no infinity: write +-inf as the strings ``"inf"`` / ``"-inf"``."""
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return float(x)


def _decode_float(x: Any) -> float:
    if isinstance(x, str):
        if x not in ("inf", "-inf"):
            raise InvalidInputError(f"expected a number, 'inf' or '-inf', got {x!r}")
        return math.inf if x == "inf" else -math.inf
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise InvalidInputError(f"expected a number, 'inf' or '-inf', got {x!r}")
    return float(x)


def json_int(value: Any, what: str, minimum: int | None = None) -> int:
    """``value`` if it is a JSON integer (not a bool, not a float) >= ``minimum``, else InvalidInputError."""
    if isinstance(value, bool) or not isinstance(value, int) or (minimum is not None and value < minimum):
        bound = "" if minimum is None else f" >= {minimum}"
        raise InvalidInputError(f"{what} must be an integer{bound}, got {value!r}")
    return value


def json_dict(value: Any, what: str) -> dict[str, Any]:
    """``value`` if it is a JSON object, else InvalidInputError."""
    if not isinstance(value, dict):
        raise InvalidInputError(f"{what} must be a JSON object, got {type(value).__name__}: {value!r}")
    return value


def json_list(value: Any, what: str) -> list[Any]:
    """``value`` if it is a JSON array, else InvalidInputError."""
    if not isinstance(value, list):
        raise InvalidInputError(f"{what} must be a JSON array, got {type(value).__name__}: {value!r}")
    return value


_MEASUREMENT_KEYS = ("name", "kind", "bounds", "unit", "description")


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


def measurements_from_json(items: Any) -> tuple[Measurement, ...]:
    """Inverse of :func:`measurements_to_json`; any malformed entry raises InvalidInputError."""
    out = []
    for i, item in enumerate(json_list(items, "measurements")):
        data = dict(json_dict(item, f"measurements[{i}]"))
        if sorted(data) != sorted(_MEASUREMENT_KEYS):  # a missing key would load a default silently
            raise InvalidInputError(f"measurements[{i}] must have keys {list(_MEASUREMENT_KEYS)}, got {sorted(data)}")
        bounds = data.get("bounds")
        if bounds is not None:
            if not isinstance(bounds, list) or len(bounds) != 2:
                raise InvalidInputError(f"measurements[{i}].bounds must be [low, high] or null, got {bounds!r}")
            data["bounds"] = (_decode_float(bounds[0]), _decode_float(bounds[1]))
        for key in ("name", "kind", "unit", "description"):  # pydantic would coerce some types
            if key in data and not isinstance(data[key], str):
                raise InvalidInputError(f"measurements[{i}].{key} must be a string, got {data[key]!r}")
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


def _member(name: str, method: int) -> zipfile.ZipInfo:
    """A zip member with a fixed timestamp, so equal contents give equal bytes (the default
    stamps the wall clock, and two runs of one job would differ)."""
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = method
    info.external_attr = 0o644 << 16
    return info


def as_path(path: Any, what: str = "path") -> Path:
    """``path`` as a Path if it is a ``str`` or an ``os.PathLike`` of one; InvalidTypeError
    naming the value otherwise (``None``, a number, bytes)."""
    try:
        text = os.fspath(path)
    except TypeError:
        text = None
    if not isinstance(text, str) or not text:
        raise InvalidTypeError(f"{what} must be a file path (a non-empty str or os.PathLike), "
                               f"got {type(path).__name__}: {path!r}")
    return Path(text)


def write_archive(
    path: str | os.PathLike[str],
    manifest: Mapping[str, Any],
    arrays: Mapping[str, np.ndarray],
    *,
    compress: bool = False,
) -> Path:
    """Write ``arrays`` and ``manifest`` (plus per-array checksums and the manifest's digest)
    to ``path`` atomically.

    The manifest gains an ``"arrays"`` entry, ``{name: {"dtype", "shape", "sha256"}}``,
    ``"archive_version"`` (:data:`ARCHIVE_VERSION`) and ``"manifest_sha256"``, the SHA-256 of
    the canonical JSON of everything else in it (:func:`manifest_digest`); these three keys are
    reserved. Returns the path written.
    """
    path = as_path(path)
    if path.is_dir():
        raise DatasetError(f"cannot write archive to {str(path)!r}: it is a directory")
    reserved = sorted(set(manifest) & set(RESERVED_KEYS))
    if reserved:
        raise InvalidInputError(f"manifest keys {reserved} are reserved for the archive itself")
    blobs = {name: _npy_bytes(np.asarray(a)) for name, a in arrays.items()}
    full = dict(manifest)
    full["arrays"] = {
        name: {"dtype": np.asarray(arrays[name]).dtype.str,
               "shape": list(np.asarray(arrays[name]).shape),
               "sha256": sha256_hex(blob)}
        for name, blob in blobs.items()
    }
    full[ARCHIVE_VERSION_KEY] = ARCHIVE_VERSION
    try:
        full[DIGEST_KEY] = manifest_digest(full)
        manifest_bytes = json.dumps(full, indent=2, sort_keys=True, allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"manifest for {str(path)!r} is not JSON-serialisable: {exc}") from None
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=method) as zf:
        zf.writestr(_member(MANIFEST_NAME, method), manifest_bytes)
        for name, blob in blobs.items():
            zf.writestr(_member(f"{name}.npy", method), blob)
    write_bytes_atomic(path, buf.getvalue())
    return path


# Everything zipfile, zlib and the JSON/npy readers raise on damaged bytes (a flipped
# compression-method byte gives NotImplementedError, a flipped flag bit "encrypted" a
# RuntimeError, a flipped deflate byte zlib.error, a cut header struct.error or EOFError).
_DAMAGE_ERRORS: tuple[type[BaseException], ...] = (
    zipfile.BadZipFile, zlib.error, OSError, ValueError, EOFError, RuntimeError, struct.error,
    KeyError, IndexError, OverflowError, MemoryError, RecursionError,
)


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON (the writer never stores NaN or infinity as numbers)")


def _check_array_specs(specs: Any, where: str) -> dict[str, dict[str, Any]]:
    """The manifest's ``"arrays"`` entry: ``{name: {"dtype": str, "shape": [int >= 0], "sha256": str}}``."""
    if not isinstance(specs, dict):
        raise DatasetIntegrityError(
            f"{where}: manifest entry 'arrays' must be an object {{name: spec}}, got {type(specs).__name__}"
        )
    for name, spec in specs.items():
        if not (
            isinstance(spec, dict)
            and isinstance(spec.get("dtype"), str)
            and isinstance(spec.get("sha256"), str)
            and isinstance(spec.get("shape"), list)
            and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in spec["shape"])
        ):
            raise DatasetIntegrityError(
                f"{where}: manifest entry arrays[{name!r}] must be {{'dtype': str, 'shape': "
                f"[int >= 0, ...], 'sha256': str}}, got {spec!r}"
            )
    return specs


def _open_zip(path: Path, where: str) -> zipfile.ZipFile:
    if not path.is_file():
        raise DatasetError(f"no such file: {where}")
    try:
        return zipfile.ZipFile(path, "r")
    except _DAMAGE_ERRORS as exc:
        raise DatasetIntegrityError(
            f"{where} is not a complete archive (truncated or corrupted): {type(exc).__name__}: {exc}"
        ) from None


def _manifest(zf: zipfile.ZipFile, names: set[str], where: str, *, warn: bool = True) -> dict[str, Any]:
    if MANIFEST_NAME not in names:
        raise DatasetIntegrityError(f"{where} has no {MANIFEST_NAME}; entries: {sorted(names)}")
    try:
        manifest = json.loads(zf.read(MANIFEST_NAME).decode(), parse_constant=_reject_constant)
    except _DAMAGE_ERRORS as exc:
        raise DatasetIntegrityError(f"{where}: {MANIFEST_NAME} is corrupted: {type(exc).__name__}: {exc}") from None
    if not isinstance(manifest, dict):
        raise DatasetIntegrityError(f"{where}: {MANIFEST_NAME} is not a JSON object")
    return _verify_digest(manifest, where, warn=warn)


def _verify_digest(manifest: dict[str, Any], where: str, *, warn: bool = True) -> dict[str, Any]:
    """``manifest`` without its archive keys once its digest matches; DatasetIntegrityError if
    it does not; a :class:`LegacyArchiveWarning` for an archive of version 1 (no digest)."""
    version = manifest.get(ARCHIVE_VERSION_KEY)
    digest = manifest.get(DIGEST_KEY)
    if version is None and digest is None:  # written before archive version 2
        if not warn:
            return manifest
        warnings.warn(
            f"{where} was written by an earlier version of this library (archive version 1, no "
            "manifest digest): its arrays are verified against their SHA-256, its manifest only "
            "for consistency with them; load and save it again to add the digest",
            LegacyArchiveWarning, stacklevel=5,
        )
        return manifest
    if not isinstance(digest, str):
        raise DatasetIntegrityError(
            f"{where}: the manifest's {DIGEST_KEY!r} is missing or not a string (got {digest!r}); "
            "the manifest was edited or damaged"
        )
    try:
        actual = manifest_digest(manifest)
    except (TypeError, ValueError) as exc:  # e.g. 1e999 parsed as infinity
        raise DatasetIntegrityError(f"{where}: {MANIFEST_NAME} holds a value JSON cannot restate: {exc}") from None
    if actual != digest:
        raise DatasetIntegrityError(
            f"{where}: {MANIFEST_NAME} does not match its {DIGEST_KEY} (the manifest was edited or "
            "damaged after it was written; write the file again from its source)"
        )
    if isinstance(version, bool) or not isinstance(version, int) or version != ARCHIVE_VERSION:
        if isinstance(version, int) and not isinstance(version, bool) and version > ARCHIVE_VERSION:
            raise DatasetError(f"{where} has archive_version {version}; this library reads "
                               f"archive versions 1 and {ARCHIVE_VERSION} (upgrade it)")
        raise DatasetIntegrityError(f"{where}: archive_version must be {ARCHIVE_VERSION}, got {version!r}")
    return {k: v for k, v in manifest.items() if k not in (ARCHIVE_VERSION_KEY, DIGEST_KEY)}


def archive_format(path: str | os.PathLike[str]) -> str:
    """The ``format`` an archive's manifest names (its arrays are not read or verified here:
    :func:`read_archive` does that). Raises DatasetError / DatasetIntegrityError as it does."""
    path = as_path(path)
    where = repr(str(path))
    with _open_zip(path, where) as zf:
        fmt = _manifest(zf, set(zf.namelist()), where, warn=False).get("format")  # read_archive warns
    if not isinstance(fmt, str):
        raise DatasetIntegrityError(f"{where}: the manifest names no format (got {fmt!r})")
    return fmt


def is_archive_of(path: str | os.PathLike[str], fmt: str) -> bool:
    """Whether ``path`` is an archive whose manifest names the format ``fmt``: False for a
    missing, unreadable or damaged file and for any other format (a cheap look at the manifest;
    :func:`read_archive` verifies the rest)."""
    try:
        return archive_format(path) == fmt
    except (PersistenceError, OSError):
        return False


def read_archive(
    path: str | os.PathLike[str], *, expected_format: str, supported_versions: Sequence[int]
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read and verify an archive written by :func:`write_archive`.

    Checks, in order: the file exists; it is a complete zip; the manifest parses, and its
    ``manifest_sha256`` matches the canonical JSON of the rest of it (:func:`manifest_digest`);
    it names ``expected_format`` at a supported ``format_version``; its ``"arrays"`` entry is
    well formed; every array it lists is present, its SHA-256 matches, and its dtype and shape
    match the manifest. Zip entries carry a CRC-32, so a flipped byte anywhere in an entry
    fails here too. An archive of version 1 (written before the manifest digest, with neither
    ``archive_version`` nor ``manifest_sha256``) is read with a
    :class:`~affordance.errors.LegacyArchiveWarning`: its arrays are verified as above, its
    manifest only by the caller's consistency checks.

    Returns the manifest as written (with ``"arrays"``, without the two archive keys) and the
    arrays.

    Raises:
        DatasetError: the file is missing or not of the expected format/version.
        DatasetIntegrityError: truncated, corrupted or tampered content, a manifest edited by
            hand included (never a foreign ``zlib.error``, ``KeyError``, ...).
    """
    path = as_path(path)
    where = repr(str(path))
    zf = _open_zip(path, where)
    with zf:
        names = set(zf.namelist())
        manifest = _manifest(zf, names, where)
        fmt = manifest.get("format")
        if fmt != expected_format:
            raise DatasetError(f"{where} holds format {fmt!r}, expected {expected_format!r}")
        version = manifest.get("format_version")
        if isinstance(version, bool) or version not in supported_versions:
            raise DatasetError(
                f"{where} has format_version {version!r}; this library reads versions "
                f"{list(supported_versions)}"
            )
        specs = _check_array_specs(manifest.get("arrays"), where)
        unlisted = sorted(names - {MANIFEST_NAME} - {f"{name}.npy" for name in specs})
        if unlisted:  # an entry the manifest forgot would be silently dropped
            raise DatasetIntegrityError(f"{where}: entries {unlisted} are not listed in the manifest")
        arrays: dict[str, np.ndarray] = {}
        for name, spec in specs.items():
            entry = f"{name}.npy"
            if entry not in names:
                raise DatasetIntegrityError(f"{where}: array entry {entry!r} is missing")
            try:
                blob = zf.read(entry)
            except _DAMAGE_ERRORS as exc:
                raise DatasetIntegrityError(
                    f"{where}: entry {entry!r} is corrupted: {type(exc).__name__}: {exc}"
                ) from None
            if sha256_hex(blob) != spec["sha256"]:
                raise DatasetIntegrityError(
                    f"{where}: checksum mismatch for {entry!r} (content differs from the manifest)"
                )
            try:
                array = np.lib.format.read_array(io.BytesIO(blob), allow_pickle=False)
            except _DAMAGE_ERRORS as exc:
                raise DatasetIntegrityError(f"{where}: entry {entry!r} is not a valid array: {exc}") from None
            if array.dtype.str != spec["dtype"] or list(array.shape) != spec["shape"]:
                raise DatasetIntegrityError(
                    f"{where}: {entry!r} has dtype {array.dtype.str} shape {list(array.shape)}, "
                    f"manifest says {spec['dtype']} {spec['shape']}"
                )
            arrays[name] = array
    return manifest, arrays
