"""Grouped splits: no group on two sides, so held-out rows are unseen states.

A group names the unit that must not be split across train and test (an episode, a scene, a
start state): every row of a group lands on the same side. Two splits are offered.

**Hash-stable** (:func:`group_split`, :func:`group_assignment`): a group's part is a pure
function of its id, the seed and the fractions,

    u(g) = int(sha256(f"gam-split:{seed}:{g}")[:8], big-endian) / 2**64      in [0, 1)
    part(g) = the first j with u(g) < f_0 + ... + f_j   (the last part takes the rest)

where ``g`` is the group id as text (an integer group ``7`` and a string group ``"7"`` hash
alike). It needs no table, does not depend on which other groups exist or in what order, and a
dataset grown later keeps every earlier group on its side. The fractions are fractions of
*groups* in expectation, not of rows.

**Random** (:func:`random_group_split`): groups are visited in a random order drawn from the
seed and moved to the held-out side until it holds at least ``round(fraction * n)`` rows; each
side keeps at least one group (:func:`nested_group_subsets` takes the same kind of random
order for a learning curve's nested training sets). This is the early-stopping split of
:class:`~affordance.MLPAffordancePredictor` and
:class:`~affordance.GradientBoostingAffordancePredictor` and the one behind
:meth:`AffordanceDataset.train_test_split <affordance.AffordanceDataset.train_test_split>`.
Without groups every row is its own group. :func:`group_kfold` gives k folds the same way.

All of them return sorted row indices (the dataset forms, datasets:
:meth:`AffordanceDataset.subset`). The hash-stable split needs integer or string group ids (it
hashes their text); the random ones only compare labels, so any finite numbers do.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from typing import Any, overload

import numpy as np

from affordance._grouping import (
    _group_codes,
    _labels,
    _rows_of_parts,
    group_kfold,
    nested_group_subsets,
    random_group_split,
)
from affordance._validation import check_real, is_integer
from affordance.data import AffordanceDataset
from affordance.errors import InvalidInputError

__all__ = ["group_assignment", "group_kfold", "group_split", "hash_uniform", "nested_group_subsets",
           "random_group_split"]

_HASH_PREFIX = "gam-split"  # changing it moves every group of every saved split: never


def _check_seed(seed: Any) -> int:
    if not is_integer(seed) or int(seed) < 0:
        raise InvalidInputError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def _check_fractions(fractions: Any) -> tuple[float, ...]:
    try:
        fs = tuple(fractions)
    except TypeError:
        raise InvalidInputError(f"fractions must be a sequence of numbers, got {fractions!r}") from None
    if len(fs) < 2:
        raise InvalidInputError(f"fractions must name at least 2 parts, got {list(fs)}")
    out = tuple(check_real(f, f"fractions[{j}]", low=0.0, high=1.0) for j, f in enumerate(fs))
    if abs(math.fsum(out) - 1.0) > 1e-9:
        raise InvalidInputError(f"fractions must sum to 1, got {list(out)} (sum {math.fsum(out)})")
    return out


def hash_uniform(groups: Any, seed: int) -> np.ndarray:
    """The hash value ``u(g)`` in [0, 1) of each row's group (module docstring): (n,) float64."""
    seed = _check_seed(seed)
    g = _labels(groups)
    uniq, codes, _ = _group_codes(g, g.shape[0])
    u = np.empty(uniq.shape[0], dtype=np.float64)  # one digest per distinct group
    for k, g in enumerate(uniq.tolist()):
        digest = hashlib.sha256(f"{_HASH_PREFIX}:{seed}:{g}".encode()).digest()
        u[k] = int.from_bytes(digest[:8], "big") / 2.0**64
    return u[codes]


def group_assignment(groups: Any, fractions: Sequence[float] = (0.6, 0.2, 0.2), seed: int = 0) -> np.ndarray:
    """Each row's part index (into ``fractions``) under the hash-stable split: (n,) int64.

    Row i's part depends only on its group, ``seed`` and ``fractions`` (module docstring).
    """
    fs = _check_fractions(fractions)
    u = hash_uniform(groups, seed)
    edges = np.cumsum(fs)  # f0, f0 + f1, ...: the same sums as adding the fractions in order
    out = np.full(u.shape[0], len(fs) - 1, dtype=np.int64)
    for j in range(len(fs) - 2, -1, -1):
        out[u < edges[j]] = j
    return out


@overload
def group_split(data: AffordanceDataset, by: str | None = ..., fractions: Sequence[float] = ...,
                seed: int = ...) -> tuple[AffordanceDataset, ...]: ...
@overload
def group_split(data: Any, by: str | None = ..., fractions: Sequence[float] = ...,
                seed: int = ...) -> tuple[np.ndarray, ...]: ...
def group_split(data: Any, by: str | None = None, fractions: Sequence[float] = (0.6, 0.2, 0.2),
                seed: int = 0) -> tuple[AffordanceDataset, ...] | tuple[np.ndarray, ...]:
    """The hash-stable split of a dataset's rows by group into ``len(fractions)`` parts.

    Args:
        data: an :class:`AffordanceDataset`, or the group label of each row ((n,) integers or
            strings).
        by: for a dataset, what names its groups: ``None`` or ``"groups"`` for
            ``data.groups``, or the name of a 1-D integer entry of ``data.extras``
            (``"episode"``); must be None for an array.
        fractions: the expected fraction of groups in each part, summing to 1
            (train, validation, test by default).
        seed: the hash seed (a non-negative integer); one seed, one split, forever.

    Returns:
        For a dataset, one dataset per part; for an array, the sorted row indices of each part.

    Example:
        >>> import numpy as np
        >>> episodes = np.repeat(np.arange(20), 5)           # 100 rows, 5 per episode
        >>> train, val, test = group_split(episodes, fractions=(0.6, 0.2, 0.2), seed=0)
        >>> len(train) + len(val) + len(test)
        100
        >>> set(episodes[train]) & set(episodes[test])      # no episode on both sides
        set()
    """
    if isinstance(data, AffordanceDataset):
        part = group_assignment(_dataset_groups(data, by), fractions, seed)
        return tuple(data.subset(rows) for rows in _rows_of_parts(part, len(tuple(fractions))))
    if by is not None:
        raise InvalidInputError(f"by={by!r} names a column of a dataset; with an array of groups, leave it None")
    return _rows_of_parts(group_assignment(data, fractions, seed), len(tuple(fractions)))


def _dataset_groups(data: AffordanceDataset, by: str | None) -> np.ndarray:
    columns = ["groups", *sorted(k for k, v in data.extras.items() if v.ndim == 1 and v.dtype.kind in "iu")]
    if by is None or by == "groups":
        if data.groups is None:
            raise InvalidInputError(
                "group_split needs groups: the dataset has none; give it groups (for a split by row, "
                f"groups=np.arange(n)) or name a 1-D integer extras column with by= (have {columns[1:]})")
        return data.groups
    if by not in columns:
        raise InvalidInputError(f"by={by!r} is not a group column of the dataset; expected one of {columns}")
    return data.extras[by]
