"""EnsembleAffordancePredictor: k independently seeded predictors, a distributional predictor.

The members are clones of one of the library's predictors: the MLP, the CNN-encoder
(:class:`~affordance.conv.ConvAffordancePredictor`) or gradient boosting.

Each member is a clone of ``base`` with its own ``random_state`` (drawn from
``SeedSequence(random_state)``), optionally fitted on a bootstrap resample of the rows (of
the groups when groups are given). The ensemble's prediction is the member mean,

    y_hat(x) = (1 / k) * sum_i f_i(x),

and ``predict_samples(x)`` returns the k member predictions ``(k, n, m)``, which distance
metrics such as the violation probability P(f(x) not in the desired set) use as samples.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, clone

from affordance._persist import json_dict, json_int, json_list, read_archive, write_archive
from affordance._validation import check_int
from affordance.data import AffordanceDataset
from affordance.errors import (
    DatasetIntegrityError,
    InvalidInputError,
    MeasurementMismatchError,
    NotFittedError,
    ShapeError,
)
from affordance.losses import ScoreByKind
from affordance.measurements import Measurement
from affordance.mlp import MLPAffordancePredictor

__all__ = ["EnsembleAffordancePredictor"]


def _member_classes() -> dict[str, type]:
    """The predictor classes an ensemble's members may have, by the name its manifest records
    (a fixed list: a file never names a class to import)."""
    from affordance.boosting import GradientBoostingAffordancePredictor
    from affordance.conv import ConvAffordancePredictor

    return {c.__name__: c for c in (MLPAffordancePredictor, ConvAffordancePredictor,
                                    GradientBoostingAffordancePredictor)}


def _key(m: Measurement) -> tuple[str, str, tuple[float, float]]:
    return (m.name, m.kind, m.resolved_bounds)

ENSEMBLE_FORMAT = "gam.ensemble_affordance_predictor"
ENSEMBLE_FORMAT_VERSION = 1
_MANIFEST_KEYS = ("n_members", "bootstrap", "random_state", "member_seeds", "base_params", "members")


class EnsembleAffordancePredictor(ScoreByKind, BaseEstimator):
    """Ensemble of members cloned from ``base`` (a deep ensemble when it is a network).

    Args:
        base: an unfitted MLPAffordancePredictor, ConvAffordancePredictor or
            GradientBoostingAffordancePredictor whose parameters every member copies.
        n_members: k >= 2 members.
        bootstrap: fit each member on a bootstrap resample (of groups when given).
        random_state: int seed for the member seeds and resamples; None draws one.

    Fitted attributes: ``members_`` (list of fitted predictors), ``member_seeds_``,
    ``n_features_in_``.
    """

    def __init__(self, base: Any, n_members: int = 5, bootstrap: bool = False,
                 random_state: int | None = None) -> None:
        self.base = base
        self.n_members = n_members
        self.bootstrap = bootstrap
        self.random_state = random_state

    @property
    def measurements(self) -> Sequence[Measurement]:
        return self.base.measurements

    def fit(self, X: Any, Y: Any = None, groups: Any = None) -> EnsembleAffordancePredictor:
        """Fit every member on ``(X, Y)`` (or an AffordanceDataset); returns ``self``."""
        if not isinstance(self.base, tuple(_member_classes().values())):
            raise InvalidInputError(f"base must be one of {sorted(_member_classes())} (or a subclass), "
                                    f"got {type(self.base).__name__}")
        n_members = check_int(self.n_members, "n_members", minimum=2)
        if not isinstance(self.bootstrap, bool | np.bool_):
            raise InvalidInputError(f"bootstrap must be True or False, got {self.bootstrap!r}")
        if self.random_state is not None:
            check_int(self.random_state, "random_state", minimum=0)
        if isinstance(X, AffordanceDataset):
            if Y is not None:
                raise InvalidInputError("fit(dataset) takes Y from the dataset; do not pass Y as well")
            groups = X.groups if groups is None else groups
            X, Y = X.X, X.Y
        X = np.asarray(X)
        Y = np.asarray(Y) if Y is not None else None
        if X.ndim != 2:
            raise ShapeError(f"X must be 2-D (n, d), got shape {X.shape}")
        seq = np.random.SeedSequence(None if self.random_state is None else int(self.random_state))
        seeds = [int(s) for s in seq.generate_state(n_members)]
        rng = np.random.default_rng(seq.spawn(1)[0])
        n = X.shape[0]
        members = []
        for seed in seeds:
            idx = np.arange(n)
            if self.bootstrap:
                if groups is None:
                    idx = rng.integers(0, n, size=n)
                else:
                    g = np.asarray(groups)
                    uniq = np.unique(g)
                    chosen = rng.choice(uniq, size=uniq.shape[0], replace=True)
                    idx = np.concatenate([np.flatnonzero(g == c) for c in chosen])
            member = clone(self.base).set_params(random_state=seed)
            member.fit(X[idx], None if Y is None else Y[idx],
                       groups=None if groups is None else np.asarray(groups)[idx])
            members.append(member)
        self.members_ = members
        self.member_seeds_ = seeds
        self.n_features_in_ = members[0].n_features_in_
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "members_"):
            raise NotFittedError(f"this {type(self).__name__} is not fitted yet; call fit(X, Y) first")

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "members_")

    def _check_members_measurements(self) -> None:
        """NotFittedError when ``base``'s measurements (which name the columns) are no longer
        those the members were fitted for (a ``set_params`` after fit)."""
        self._check_fitted()
        ms = tuple(self.base.measurements)
        fitted = tuple(self.members_[0].measurements_)
        if ms != fitted and [_key(m) for m in ms] != [_key(m) for m in fitted]:
            raise NotFittedError(
                f"this {type(self).__name__} was fitted for measurements {[_key(m) for m in fitted]} "
                f"but base's are now {[_key(m) for m in ms]} (changed by set_params?); call fit again"
            )

    def predict_samples(self, X: Any) -> np.ndarray:
        """Member predictions, shape ``(k, n, m)``."""
        self._check_members_measurements()
        return np.stack([m.predict(X) for m in self.members_])

    def predict(self, X: Any) -> np.ndarray:
        """Mean of the members' predictions, shape ``(n, m)``."""
        return self.predict_samples(X).mean(axis=0)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write all members to one pickle-free archive at ``path`` (atomic)."""
        self._check_members_measurements()
        if _member_classes().get(type(self.base).__name__) is not type(self.base):
            raise InvalidInputError(f"cannot save an ensemble of {type(self.base).__name__}: load could not "
                                    f"restore it (saved member classes: {sorted(_member_classes())})")
        base: Any = self.base
        arrays: dict[str, np.ndarray] = {}
        members = []
        for i, m in enumerate(self.members_):
            arrays.update(m._state_arrays(prefix=f"member{i}."))
            members.append({"params": m._params_json(), "fitted": m._fitted_json()})
        manifest = {"format": ENSEMBLE_FORMAT, "format_version": ENSEMBLE_FORMAT_VERSION,
                    "class": type(self).__name__, "base_class": type(base).__name__,
                    **(base._layout_json() if hasattr(base, "_layout_json") else {}),
                    "n_members": int(self.n_members), "bootstrap": bool(self.bootstrap),
                    "random_state": None if self.random_state is None else int(self.random_state), "member_seeds": self.member_seeds_,
                    "base_params": base._params_json(), "members": members}
        return write_archive(path, manifest, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> EnsembleAffordancePredictor:
        """Read an ensemble written by :meth:`save`, verifying checksums and shapes."""
        manifest, arrays = read_archive(path, expected_format=ENSEMBLE_FORMAT,
                                        supported_versions=[ENSEMBLE_FORMAT_VERSION])
        where = repr(str(path))
        if manifest.get("class", cls.__name__) != cls.__name__:  # absent in files before 2026-12-20
            raise DatasetIntegrityError(f"{where}: the manifest's class is {manifest.get('class')!r}, "
                                        f"expected {cls.__name__!r}")
        member_cls = _member_classes().get(manifest.get("base_class", "MLPAffordancePredictor"))
        if member_cls is None:
            raise DatasetIntegrityError(f"{where}: base_class {manifest.get('base_class')!r} is not one of "
                                        f"{sorted(_member_classes())}")
        if hasattr(member_cls, "_check_layout"):
            member_cls._check_layout(manifest, where)
        try:
            return cls._from_archive(manifest, arrays, where, member_cls)
        except (KeyError, TypeError, InvalidInputError, MeasurementMismatchError) as exc:
            raise DatasetIntegrityError(f"{where}: contents are inconsistent: {exc}") from None

    @classmethod
    def _from_archive(cls, manifest: dict[str, Any], arrays: dict[str, np.ndarray],
                      where: str, member_cls: Any) -> EnsembleAffordancePredictor:
        missing = sorted(set(_MANIFEST_KEYS) - set(manifest))
        if missing:
            raise InvalidInputError(f"manifest lacks {missing}")
        entries = json_list(manifest.get("members"), "members")
        n_members = json_int(manifest.get("n_members"), "n_members", minimum=2)
        if len(entries) != n_members:
            raise InvalidInputError(f"n_members is {n_members} but the archive holds {len(entries)} members")
        members = [member_cls._from_parts(json_dict(e, f"members[{i}]").get("params"),
                                                      e.get("fitted"), arrays, f"member{i}.", where)
                   for i, e in enumerate(entries)]
        stray = sorted(k for k in arrays if not any(k.startswith(f"member{i}.") for i in range(n_members)))
        if stray:
            raise InvalidInputError(f"arrays {stray} belong to no member")
        base = member_cls._from_params_json(manifest.get("base_params"))
        for i, m in enumerate(members):
            if [_key(x) for x in m.measurements_] != [_key(x) for x in base.measurements]:
                raise InvalidInputError(f"member {i}'s measurements differ from base_params'")
        bootstrap = manifest.get("bootstrap")
        if not isinstance(bootstrap, bool):
            raise InvalidInputError(f"bootstrap must be true or false, got {bootstrap!r}")
        random_state = manifest.get("random_state")
        if random_state is not None:
            json_int(random_state, "random_state", minimum=0)
        seeds = [json_int(s, "member_seeds[]", minimum=0) for s in json_list(manifest.get("member_seeds"), "member_seeds")]
        if len(seeds) != n_members:
            raise InvalidInputError(f"member_seeds lists {len(seeds)} seeds for {n_members} members")
        if any(m.n_features_in_ != members[0].n_features_in_ for m in members):
            raise InvalidInputError("members were fitted on different numbers of features")
        ens = cls(base, n_members=n_members, bootstrap=bootstrap, random_state=random_state)
        ens.members_ = members
        ens.member_seeds_ = seeds
        ens.n_features_in_ = members[0].n_features_in_
        return ens
