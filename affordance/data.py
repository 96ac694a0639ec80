"""AffordanceDataset: features X, measured consequences Y, groups and metadata.

Row i is one (state, action) pair: ``X[i]`` its features, ``Y[i, j]`` the estimated value of
measurement ``j`` under the baseline policy (for a probability measurement, the fraction of
rollouts where the event happened). ``groups[i]`` names the unit that must never be split across
train and test (in the hook domain: the scene the grasp came from), so that evaluation is on
unseen states. ``extras`` holds further per-row arrays (rollout counts, standard deviations).

Y has no missing values: every entry is finite and within its measurement's bounds. A row
whose consequence could not be measured is left out of the dataset, not stored as NaN.

On disk a dataset is one pickle-free archive (see :mod:`affordance._persist`): a zip holding
``X.npy``, ``Y.npy``, optionally ``groups.npy`` and ``extras.<name>.npy``, and ``manifest.json``
with the format version, the measurement definitions, the metadata, a SHA-256 per array and
the manifest's own digest (:mod:`affordance.archive` says exactly what is checked).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from affordance._grouping import _as_groups, group_kfold, random_group_split
from affordance._persist import (
    json_dict,
    json_int,
    measurements_from_json,
    measurements_to_json,
    read_archive,
    write_archive,
)
from affordance._validation import check_real
from affordance.errors import (
    DatasetIntegrityError,
    InvalidInputError,
    MeasurementMismatchError,
    NonFiniteError,
    ShapeError,
)
from affordance.measurements import Measurement, check_measurement_names, measurement_index

__all__ = ["DATASET_FORMAT", "DATASET_FORMAT_VERSION", "AffordanceDataset", "validate_targets"]

DATASET_FORMAT = "gam.affordance_dataset"
DATASET_FORMAT_VERSION = 1


def validate_targets(Y: np.ndarray, measurements: Sequence[Measurement], what: str = "Y") -> None:
    """Raise unless ``Y`` (n, m) is finite and each column lies within its measurement's bounds."""
    if Y.ndim != 2 or Y.shape[1] != len(measurements):
        raise ShapeError(
            f"{what} must have shape (n, {len(measurements)}) for measurements "
            f"{[m.name for m in measurements]}, got {Y.shape}"
        )
    bad = ~np.isfinite(Y)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise NonFiniteError(
            f"{what} holds {int(bad.sum())} non-finite values (first: row {r}, measurement "
            f"{measurements[c].name!r} = {Y[r, c]}); missing consequences are not stored, drop the row"
        )
    for j, m in enumerate(measurements):
        lo, hi = m.resolved_bounds
        col = Y[:, j]
        out = (col < lo) | (col > hi)
        if out.any():
            r = int(np.flatnonzero(out)[0])
            raise InvalidInputError(
                f"{what}[:, {j}] (measurement {m.name!r}, kind {m.kind}) must lie in "
                f"[{lo}, {hi}]; row {r} is {col[r]} ({int(out.sum())} rows out of bounds)"
            )


def _check_metadata(metadata: Mapping[str, Any]) -> dict[str, Any]:
    if not isinstance(metadata, Mapping):
        raise InvalidInputError(f"metadata must be a dict, got {type(metadata).__name__}")
    try:
        return dict(json.loads(json.dumps(dict(metadata), allow_nan=False)))
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(
            f"metadata must be JSON-serialisable (str/int/float/bool/None/list/dict, no NaN): {exc}"
        ) from None


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class AffordanceDataset:
    """Rows of (features, measured consequences) with groups and JSON metadata.

    Args:
        X: features, shape ``(n, d)``, finite.
        Y: consequences, shape ``(n, m)``, finite, column j within ``measurements[j]``'s bounds.
        measurements: the m measurements naming Y's columns.
        groups: ``(n,)`` integer or string group labels, or ``None`` (every row its own group).
        metadata: JSON-serialisable dict (policy name, seeds, provenance).
        extras: per-row arrays, each with first dimension n (e.g. ``"Y_std"`` (n, m)).

    The arrays are stored as read-only copies (X, Y as float64).
    """

    def __init__(
        self,
        X: Any,
        Y: Any,
        measurements: Sequence[Measurement],
        groups: Any = None,
        metadata: Mapping[str, Any] | None = None,
        extras: Mapping[str, Any] | None = None,
    ) -> None:
        self.measurements: tuple[Measurement, ...] = check_measurement_names(measurements)
        for name, value in (("X", X), ("Y", Y)):
            if np.iscomplexobj(value):
                raise InvalidInputError(f"{name} must be real, got complex values (dtype {np.asarray(value).dtype})")
        try:
            X_arr = np.array(X, dtype=np.float64)
            Y_arr = np.array(Y, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"X and Y must be numeric arrays: {exc}") from None
        if X_arr.ndim != 2:
            raise ShapeError(f"X must be 2-D (n, d), got shape {X_arr.shape}")
        if Y_arr.ndim == 1 and len(self.measurements) == 1:
            Y_arr = Y_arr[:, None]
        if Y_arr.ndim != 2 or Y_arr.shape[0] != X_arr.shape[0]:
            raise ShapeError(
                f"Y must have shape ({X_arr.shape[0]}, {len(self.measurements)}) to match X "
                f"{X_arr.shape}, got {Y_arr.shape}"
            )
        if not np.isfinite(X_arr).all():
            r = int(np.argwhere(~np.isfinite(X_arr))[0][0])
            raise NonFiniteError(f"X holds non-finite values (first in row {r})")
        validate_targets(Y_arr, self.measurements)
        n = X_arr.shape[0]
        self.X: np.ndarray = _readonly(X_arr)  # (n, d)
        self.Y: np.ndarray = _readonly(Y_arr)  # (n, m)
        g = _as_groups(groups, n)
        self.groups: np.ndarray | None = None if g is None else _readonly(g)  # (n,)
        self.metadata: dict[str, Any] = _check_metadata(metadata or {})
        self.extras: dict[str, np.ndarray] = {}
        for name, value in (extras or {}).items():
            a = np.array(value)
            if a.ndim < 1 or a.shape[0] != n:
                raise ShapeError(f"extras[{name!r}] must have first dimension {n}, got shape {a.shape}")
            if a.dtype.kind not in "biuf":
                raise InvalidInputError(f"extras[{name!r}] must be numeric or bool, got dtype {a.dtype}")
            self.extras[str(name)] = _readonly(a)

    # ------------------------------------------------------------------ basics
    def __len__(self) -> int:
        return int(self.X.shape[0])

    def __repr__(self) -> str:
        ng = "none" if self.groups is None else str(len(np.unique(self.groups)))
        return (f"AffordanceDataset(n={len(self)}, d={self.n_features}, "
                f"measurements={self.measurement_names}, groups={ng})")

    @property
    def n_features(self) -> int:
        return int(self.X.shape[1])

    @property
    def measurement_names(self) -> list[str]:
        return [m.name for m in self.measurements]

    def column(self, name: str) -> np.ndarray:
        """Y's column for measurement ``name``, shape ``(n,)``."""
        return self.Y[:, measurement_index(self.measurements, name)]

    def subset(self, idx: Any) -> AffordanceDataset:
        """Rows ``idx`` (integer indices in [0, n) or a boolean mask of length n) as a new
        dataset. Negative indices are refused: counting from the end is rarely meant for row
        numbers, and a wrong index would select a real row silently."""
        index = np.asarray(idx)
        if index.dtype == bool:
            if index.shape != (len(self),):
                raise ShapeError(f"boolean mask must have shape ({len(self)},), got {index.shape}")
            index = np.flatnonzero(index)
        elif index.dtype.kind not in "iu":
            raise InvalidInputError(f"subset index must be integers or a boolean mask, got dtype {index.dtype}")
        index = index.reshape(-1)
        if index.size and (index.min() < 0 or index.max() >= len(self)):
            bad = index[(index < 0) | (index >= len(self))]
            raise InvalidInputError(f"subset indices out of range: they must be in [0, {len(self)}) for a dataset of "
                                    f"{len(self)} rows; "
                                    f"got {bad[:5].tolist()}{' ...' if bad.size > 5 else ''}")
        return AffordanceDataset(
            self.X[index], self.Y[index], self.measurements,
            groups=None if self.groups is None else self.groups[index],
            metadata=self.metadata,
            extras={k: v[index] for k, v in self.extras.items()},
        )

    @staticmethod
    def concat(
        datasets: Sequence[AffordanceDataset], metadata: Mapping[str, Any] | None = None
    ) -> AffordanceDataset:
        """Stack datasets row-wise. They must share measurements, feature width, whether they
        have groups, and extras names. ``metadata`` defaults to ``{"sources": [each metadata]}``."""
        parts = list(datasets)
        if not parts:
            raise InvalidInputError("concat needs at least one dataset")
        first = parts[0]
        for k, d in enumerate(parts[1:], start=1):
            if d.measurements != first.measurements:
                raise MeasurementMismatchError(
                    f"dataset {k} has measurements {d.measurement_names}, dataset 0 has "
                    f"{first.measurement_names} (names, kinds and bounds must agree)"
                )
            if d.n_features != first.n_features:
                raise ShapeError(f"dataset {k} has {d.n_features} features, dataset 0 has {first.n_features}")
            if (d.groups is None) != (first.groups is None):
                raise InvalidInputError("either all datasets have groups or none do")
            if set(d.extras) != set(first.extras):
                raise InvalidInputError(
                    f"dataset {k} has extras {sorted(d.extras)}, dataset 0 has {sorted(first.extras)}"
                )
        groups = None
        if first.groups is not None:
            gs = [d.groups for d in parts if d.groups is not None]
            kinds = {g.dtype.kind for g in gs}
            if len(kinds) > 1:
                raise InvalidInputError("cannot concatenate integer groups with string groups")
            groups = np.concatenate(gs)
        return AffordanceDataset(
            np.concatenate([d.X for d in parts]), np.concatenate([d.Y for d in parts]),
            first.measurements, groups=groups,
            metadata={"sources": [d.metadata for d in parts]} if metadata is None else metadata,
            extras={k: np.concatenate([d.extras[k] for d in parts]) for k in first.extras},
        )

    # ------------------------------------------------------------------ grouped splits
    # (the routines live in affordance._grouping, below this module; affordance.splits re-exports them)
    def train_test_indices(self, test_size: float, seed: int | np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Row indices (train, test) with no group on both sides.

        Groups are visited in a random order (from ``seed``) and moved to the test side until it
        holds at least ``round(test_size * n)`` rows; each side keeps at least one group
        (:func:`affordance.splits.random_group_split`; the hash-stable split is
        :func:`affordance.splits.group_split`).
        """
        test_size = check_real(test_size, "test_size", low=0.0, high=1.0, low_open=True, high_open=True)
        return random_group_split(len(self), test_size, self.groups, seed)

    def train_test_split(
        self, test_size: float, seed: int | np.random.Generator
    ) -> tuple[AffordanceDataset, AffordanceDataset]:
        """(train, test) datasets; see :meth:`train_test_indices`."""
        tr, te = self.train_test_indices(test_size, seed)
        return self.subset(tr), self.subset(te)

    def group_kfold(self, k: int, seed: int | np.random.Generator) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """Yield k (train_idx, test_idx) pairs; each group is in exactly one test fold.

        Groups are shuffled by ``seed`` and then assigned, largest first, to the fold with the
        fewest rows so far, which balances fold sizes (:func:`affordance.splits.group_kfold`).
        """
        yield from group_kfold(len(self), k, self.groups, seed)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike[str], *, compress: bool = False) -> Path:
        """Write the dataset to one archive at ``path`` (atomic; see module docstring).
        ``path`` must be a str or an os.PathLike (InvalidTypeError otherwise)."""
        arrays: dict[str, np.ndarray] = {"X": self.X, "Y": self.Y}
        if self.groups is not None:
            arrays["groups"] = self.groups
        for name, a in self.extras.items():
            arrays[f"extras.{name}"] = a
        manifest = {
            "format": DATASET_FORMAT,
            "format_version": DATASET_FORMAT_VERSION,
            "n_rows": len(self),
            "n_features": self.n_features,
            "measurements": measurements_to_json(self.measurements),
            "metadata": self.metadata,
        }
        return write_archive(path, manifest, arrays, compress=compress)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> AffordanceDataset:
        """Read a dataset written by :meth:`save`, verifying checksums, shapes and contents.

        Raises:
            DatasetError: missing file, another format, an unsupported version.
            DatasetIntegrityError: truncated/corrupted/tampered archive, or contents that are
                inconsistent with the manifest or invalid for the measurements.
        """
        manifest, arrays = read_archive(
            path, expected_format=DATASET_FORMAT, supported_versions=[DATASET_FORMAT_VERSION]
        )
        where = repr(str(path))
        try:
            return cls._from_archive(manifest, arrays)
        except (KeyError, TypeError, InvalidInputError, MeasurementMismatchError) as exc:
            raise DatasetIntegrityError(f"{where}: contents are inconsistent: {exc}") from None

    @classmethod
    def _from_archive(cls, manifest: dict[str, Any], arrays: dict[str, np.ndarray]) -> AffordanceDataset:
        """The dataset a verified archive describes; InvalidInputError for any inconsistency."""
        for key in ("X", "Y"):
            if key not in arrays:
                raise InvalidInputError(f"array {key!r} is missing")
        unexpected = sorted(k for k in arrays if k not in ("X", "Y", "groups") and not k.startswith("extras."))
        if unexpected:
            raise InvalidInputError(f"unexpected arrays {unexpected}")
        n = json_int(manifest.get("n_rows"), "n_rows", minimum=0)
        d = json_int(manifest.get("n_features"), "n_features", minimum=0)
        if arrays["X"].shape != (n, d):
            raise InvalidInputError(f"X has shape {arrays['X'].shape}, manifest says ({n}, {d})")
        for key in ("X", "Y"):
            if arrays[key].dtype != np.float64:
                raise InvalidInputError(f"{key} has dtype {arrays[key].dtype}, expected float64")
        measurements = measurements_from_json(manifest.get("measurements"))
        metadata = json_dict(manifest.get("metadata"), "metadata")
        extras = {k.removeprefix("extras."): v for k, v in arrays.items() if k.startswith("extras.")}
        return cls(arrays["X"], arrays["Y"], measurements, groups=arrays.get("groups"),
                   metadata=metadata, extras=extras)
