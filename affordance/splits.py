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

from affordance._validation import check_int, check_real, is_integer
from affordance.data import AffordanceDataset, _as_groups
from affordance.errors import InvalidInputError

__all__ = ["group_assignment", "group_kfold", "group_split", "hash_uniform", "nested_group_subsets",
           "random_group_split"]

_HASH_PREFIX = "gam-split"  # changing it moves every group of every saved split: never


def _labels(groups: Any, what: str = "groups") -> np.ndarray:
    """``groups`` as a 1-D int64 or str array (:class:`AffordanceDataset`'s rule)."""
    g = np.asarray(groups)
    if g.ndim != 1:
        raise InvalidInputError(f"{what} must be a 1-D array of integers or strings, got shape {g.shape}")
    out = _as_groups(g, g.shape[0])
    assert out is not None
    return out


def _any_labels(groups: Any, n: int) -> np.ndarray | None:
    """``groups`` as a 1-D array of n labels of any sortable dtype (only their equality matters:
    the random splits), or None."""
    if groups is None:
        return None
    g = np.asarray(groups)
    if g.shape != (n,):
        raise InvalidInputError(f"groups must have shape ({n},), got {g.shape}")
    if g.dtype.kind not in "biufUS":
        return _labels(g)  # objects: as strings, or the error naming the dtype
    if g.dtype.kind == "f" and not np.isfinite(g).all():
        raise InvalidInputError("groups hold NaN or infinite values; a group label must be a value it equals")
    return g


def _group_codes(groups: np.ndarray | None, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distinct groups (k,), each row's group index (n,), each group's row count (k,)); without
    groups every row is its own group."""
    if groups is None:
        return np.arange(n), np.arange(n), np.ones(n, dtype=np.int64)
    uniq, codes = np.unique(groups, return_inverse=True)
    codes = codes.reshape(-1)
    return uniq, codes, np.bincount(codes, minlength=uniq.shape[0])


def _rows_of_parts(part_of_row: np.ndarray, n_parts: int) -> tuple[np.ndarray, ...]:
    """Sorted row indices of each part 0 .. n_parts - 1."""
    return tuple(np.flatnonzero(part_of_row == j) for j in range(n_parts))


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


def random_group_split(n: int, fraction: float, groups: Any, seed: int | np.random.Generator
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Sorted row indices (rest, held_out) of a random grouped split of ``n`` rows.

    Groups (``(n,)`` labels, or None: every row its own group) are visited in the order of a
    permutation drawn from ``seed`` and moved to the held-out side until it holds at least
    ``round(fraction * n)`` rows (at least 1); each side keeps at least one group. A generator
    passed as ``seed`` is advanced by one permutation.
    """
    n = check_int(n, "n", minimum=0)
    fraction = check_real(fraction, "fraction", low=0.0, high=1.0, low_open=True, high_open=True)
    _, codes, sizes = _group_codes(_any_labels(groups, n), n)
    n_groups = sizes.shape[0]
    if n_groups < 2:
        raise InvalidInputError(f"a grouped split needs at least 2 groups, the data have {n_groups}")
    order = np.random.default_rng(seed).permutation(n_groups)
    n_held = min(max(_groups_until(sizes[order], max(1, round(fraction * n))), 1), n_groups - 1)
    is_held = np.zeros(n_groups, dtype=np.int64)
    is_held[order[:n_held]] = 1
    rest, held = _rows_of_parts(is_held[codes], 2)
    return rest, held


def _groups_until(sizes_in_order: np.ndarray, rows: int) -> int:
    """How many groups, taken in this order, first hold at least ``rows`` rows (one more than
    there are when all of them hold fewer)."""
    return int(np.searchsorted(np.cumsum(sizes_in_order), rows) + 1)


def nested_group_subsets(n: int, sizes: Sequence[int], groups: Any, seed: int | np.random.Generator
                         ) -> dict[int, np.ndarray]:
    """Sorted row indices of nested training subsets by group, for a learning curve.

    The groups are put in one random order (from ``seed``); the subset of size ``s`` is the
    first groups of that order until they hold at least ``s`` rows, so every subset contains the
    smaller ones and no group is split. A size needing more rows than there are is left out of
    the returned ``{size: rows}``.
    """
    n = check_int(n, "n", minimum=0)
    _, codes, counts = _group_codes(_any_labels(groups, n), n)
    order = np.random.default_rng(seed).permutation(counts.shape[0])
    out: dict[int, np.ndarray] = {}
    for size in sizes:
        k = _groups_until(counts[order], check_int(size, "size", minimum=1))
        if k <= order.shape[0]:
            out[int(size)] = np.flatnonzero(np.isin(codes, order[:k]))
    return out


def group_kfold(n: int, k: int, groups: Any, seed: int | np.random.Generator
                ) -> list[tuple[np.ndarray, np.ndarray]]:
    """k (train, test) pairs of sorted row indices; each group is in exactly one test fold.

    Groups (or rows, without groups) are shuffled by ``seed`` and then assigned, largest first,
    to the fold with the fewest rows so far, which balances fold sizes.
    """
    n = check_int(n, "n", minimum=0)
    k = check_int(k, "k", minimum=2)
    _, codes, sizes = _group_codes(_any_labels(groups, n), n)
    n_groups = sizes.shape[0]
    if n_groups < k:
        raise InvalidInputError(f"group_kfold(k={k}) needs at least {k} groups, the data have {n_groups}")
    order = np.random.default_rng(seed).permutation(n_groups)
    order = order[np.argsort(-sizes[order], kind="stable")]
    fold_of_group = np.empty(n_groups, dtype=np.int64)
    load = np.zeros(k, dtype=np.int64)
    for grp in order:
        f = int(np.argmin(load))
        fold_of_group[grp] = f
        load[f] += sizes[grp]
    fold_of_row = fold_of_group[codes]
    return [(np.flatnonzero(fold_of_row != f), np.flatnonzero(fold_of_row == f)) for f in range(k)]
