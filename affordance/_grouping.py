"""Rows by group, below the dataset: the group labels' rule and the random grouped splits.

:class:`~affordance.AffordanceDataset` checks its groups with :func:`_as_groups` and splits its
rows with :func:`random_group_split` and :func:`group_kfold`; :mod:`affordance.splits` (the
public home of these routines, which re-exports them, and of the hash-stable split) builds on
the dataset. Both import this module, so the dataset never imports :mod:`affordance.splits`.
The routines are described in :mod:`affordance.splits`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from affordance._validation import check_int, check_real
from affordance.errors import InvalidInputError, ShapeError

__all__ = ["group_kfold", "nested_group_subsets", "random_group_split"]


def _as_groups(groups: Any, n: int) -> np.ndarray | None:
    if groups is None:
        return None
    g = np.asarray(groups)
    if g.ndim != 1 or g.shape[0] != n:
        raise ShapeError(f"groups must have shape ({n},), got {g.shape}")
    if g.dtype.kind in "iu":
        return g.astype(np.int64)
    if g.dtype.kind in "UO" or g.dtype.kind == "S":
        try:
            return np.asarray([str(v) for v in g.tolist()], dtype=np.str_)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"groups must be integers or strings: {exc}") from None
    raise InvalidInputError(f"groups must be integers or strings, got dtype {g.dtype}")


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
