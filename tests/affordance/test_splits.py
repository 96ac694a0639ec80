"""Grouped splits (affordance.splits): the hash-stable split and the random grouped split.

The recorded digests were computed with the code before the splits moved to the core
(``domains/hooks/grasping/split.py``'s own hash, ``AffordanceDataset.train_test_indices`` and
``_fit_inputs.split_validation``, commit d1398e0): every assignment must stay what it was, or
saved runs would change their train / test scenes.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from affordance import AffordanceDataset, Measurement
from affordance.errors import InvalidInputError, ShapeError
from affordance.splits import (
    group_assignment,
    group_kfold,
    group_split,
    hash_uniform,
    nested_group_subsets,
    random_group_split,
)

MS = [Measurement("p", kind="probability")]

HASH_IDS = np.concatenate([np.arange(5000), np.array([2**40, 2**62, 123456789])]).astype(np.int64)
HASH_FRACTIONS = ((0.6, 0.2, 0.2), (0.5, 0.25, 0.25), (0.7, 0.2, 0.1), (0.0, 1.0, 0.0))
RECORDED_HASH = {  # seed -> digest of the int8 assignments under each of HASH_FRACTIONS
    0: "7abdb9ac81a3fa0e1abbc835ea61139447f62f5bf6152d05536390ae3bd94a54",
    1: "5d74fa168820452e1bcab83f9571a5ef53bff2f975c72c1f712cfd65bc8a9ca9",
    5: "0e51beb0db90a02db82ceccd7f69e2edd831d7c77ba0851639cd8ddd8f8474a9",
    2**31: "9a1fa1a5b1028a7ad6d6119250a9e53d7641892b76d4576518d75a8d3c2ee8aa",
}
RECORDED_U = {0: "ca64fb7cab42dafc8ec88399629623a3b286455bf76965f63da3b9ed65e0f8af",
              5: "b86e3e7019db798d4b652796076978fdb8cf3437c18d418e47c6914facadbd9e"}
RECORDED_RANDOM = "605fa91bfbb3a7a47aa486fff098c73920ab2a0dff5b4edfc9fdfeed7850ea1c"
RECORDED_KFOLD = "57b351fe976bdc539881e53ef72b1bff228734509121d71a1864af49de9107a0"


def digest(arrays: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def random_split_cases():
    """(n, groups, fraction, seed): ungrouped, integer and string groups."""
    rng = np.random.default_rng(2026)
    for n in (10, 57, 400):
        for kind in ("rows", "int", "str"):
            groups = None if kind == "rows" else rng.integers(0, max(3, n // 4), size=n)
            if kind == "str":
                groups = np.array([f"scene-{g}" for g in groups])
            for fraction in (0.1, 0.25, 0.5):
                for seed in (0, 1, 7):
                    yield n, groups, fraction, seed


# ------------------------------------------------------------------ hash-stable split
@pytest.mark.parametrize("seed", sorted(RECORDED_HASH))
def test_hash_assignments_equal_those_recorded_before_the_move(seed: int) -> None:
    parts = [group_assignment(HASH_IDS, f, seed).astype(np.int8) for f in HASH_FRACTIONS]
    assert digest(parts) == RECORDED_HASH[seed]


@pytest.mark.parametrize("seed", sorted(RECORDED_U))
def test_hash_values_equal_those_recorded_before_the_move(seed: int) -> None:
    assert digest([hash_uniform(HASH_IDS, seed)]) == RECORDED_U[seed]


def test_first_assignments_spelled_out() -> None:
    assert group_assignment(np.arange(16), (0.6, 0.2, 0.2), 0).tolist() == \
        [0, 0, 2, 1, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 1, 0]
    assert group_assignment(np.arange(16), (0.5, 0.25, 0.25), 5).tolist() == \
        [2, 0, 0, 1, 0, 2, 1, 1, 0, 0, 2, 0, 0, 0, 0, 2]


def test_a_groups_part_does_not_depend_on_the_other_groups() -> None:
    ids = np.arange(3000)
    full = group_assignment(ids, (0.6, 0.2, 0.2), 9)
    rng = np.random.default_rng(0)
    some = rng.choice(ids, size=400, replace=False)  # another collection, in another order
    np.testing.assert_array_equal(group_assignment(some, (0.6, 0.2, 0.2), 9), full[some])
    # repeated rows of a group share its part; the fractions are of groups, about right
    rows = np.repeat(ids, 3)
    np.testing.assert_array_equal(group_assignment(rows, (0.6, 0.2, 0.2), 9), np.repeat(full, 3))
    np.testing.assert_allclose(np.bincount(full) / ids.size, [0.6, 0.2, 0.2], atol=0.03)
    assert not np.array_equal(group_assignment(ids, (0.6, 0.2, 0.2), 10), full)  # the seed matters


def test_string_groups_hash_as_their_text() -> None:
    ids = np.arange(50)
    np.testing.assert_array_equal(group_assignment(ids.astype(str), (0.5, 0.5), 2),
                                  group_assignment(ids, (0.5, 0.5), 2))
    u = hash_uniform(np.array(["ep-a", "ep-b", "ep-a"]), 0)
    assert u[0] == u[2] != u[1] and ((0 <= u) & (u < 1)).all()


def test_more_parts_nest_the_cumulative_edges() -> None:
    ids = np.arange(2000)
    four = group_assignment(ids, (0.25, 0.25, 0.25, 0.25), 3)
    two = group_assignment(ids, (0.5, 0.5), 3)
    np.testing.assert_array_equal(two, four // 2)  # the same u, coarser edges


def test_group_split_of_a_dataset_keeps_every_group_on_one_side() -> None:
    rng = np.random.default_rng(1)
    n = 300
    episodes = rng.integers(0, 40, size=n)
    ds = AffordanceDataset(rng.normal(size=(n, 2)), rng.random(n), MS, groups=episodes,
                           extras={"episode": episodes, "step": np.arange(n)})
    parts = group_split(ds, fractions=(0.6, 0.2, 0.2), seed=4)
    assert len(parts) == 3 and sum(len(p) for p in parts) == n
    seen = [set(np.asarray(p.groups).tolist()) for p in parts]
    assert not (seen[0] & seen[1] or seen[0] & seen[2] or seen[1] & seen[2])
    rows = group_split(episodes, fractions=(0.6, 0.2, 0.2), seed=4)  # the array form: indices
    for p, r in zip(parts, rows, strict=True):
        np.testing.assert_array_equal(p.X, ds.X[r])
        np.testing.assert_array_equal(p.extras["step"], r)
    by_extra = group_split(ds, by="episode", fractions=(0.6, 0.2, 0.2), seed=4)
    for a, b in zip(parts, by_extra, strict=True):
        np.testing.assert_array_equal(a.X, b.X)


def test_group_split_errors_name_the_problem() -> None:
    ds = AffordanceDataset(np.zeros((4, 1)), np.zeros(4), MS, extras={"scene": np.arange(4), "w": np.ones((4, 2))})
    with pytest.raises(InvalidInputError, match=r"the dataset has none.*by=.*\['scene'\]"):
        group_split(ds)
    with pytest.raises(InvalidInputError, match=r"by='w' is not a group column of the dataset; expected one of \['groups', 'scene'\]"):
        group_split(ds, by="w")
    assert [len(p) for p in group_split(ds, by="scene", fractions=(0.0, 1.0))] == [0, 4]
    with pytest.raises(InvalidInputError, match=r"fractions must sum to 1, got \[0.5, 0.4\]"):
        group_split(np.arange(4), fractions=(0.5, 0.4))
    with pytest.raises(InvalidInputError, match=r"fractions\[1\] must be a finite number in \[0.0, 1.0\], got -0.1"):
        group_split(np.arange(4), fractions=(0.9, -0.1, 0.2))
    with pytest.raises(InvalidInputError, match="at least 2 parts"):
        group_split(np.arange(4), fractions=(1.0,))
    with pytest.raises(InvalidInputError, match="seed must be a non-negative integer, got -1"):
        group_split(np.arange(4), seed=-1)
    with pytest.raises(InvalidInputError, match="by='scene' names a column of a dataset"):
        group_split(np.arange(4), by="scene")
    with pytest.raises(InvalidInputError, match="groups must be integers or strings, got dtype float64"):
        group_split(np.linspace(0, 1, 4))


# ------------------------------------------------------------------ random grouped split
def test_random_split_equals_both_copies_it_replaced() -> None:
    arrays = []
    for n, groups, fraction, seed in random_split_cases():
        rest, held = random_group_split(n, fraction, groups, seed)
        ds = AffordanceDataset(np.zeros((n, 1)), np.zeros(n), MS, groups=groups)
        via_dataset = ds.train_test_indices(fraction, seed)
        np.testing.assert_array_equal(via_dataset[0], rest)
        np.testing.assert_array_equal(via_dataset[1], held)
        arrays += [rest.astype(np.int64), held.astype(np.int64)]
    assert digest(arrays) == RECORDED_RANDOM


def test_random_split_spelled_out_and_its_guarantees() -> None:
    g = np.array([3, 3, 1, 1, 1, 7, 7, 2, 2, 2, 2, 9])
    rest, held = random_group_split(12, 0.3, g, 4)
    assert [rest.tolist(), held.tolist()] == [[5, 6, 7, 8, 9, 10], [0, 1, 2, 3, 4, 11]]
    for n, groups, fraction, seed in random_split_cases():
        rest, held = random_group_split(n, fraction, groups, np.random.default_rng(seed))
        assert rest.size + held.size == n and rest.size > 0
        labels = np.arange(n) if groups is None else groups
        assert set(labels[rest].tolist()).isdisjoint(labels[held].tolist())
        # enough rows held out, unless that would leave no group to train on
        assert held.size >= round(fraction * n) or np.unique(labels[rest]).size == 1


def test_random_split_leaves_a_group_on_each_side_and_rejects_bad_input() -> None:
    rest, held = random_group_split(2, 0.9, None, 0)  # nothing would be left to train on: one row stays
    assert rest.size == 1 and held.size == 1
    with pytest.raises(InvalidInputError, match="at least 2 groups, the data have 1"):
        random_group_split(5, 0.2, np.zeros(5, dtype=int), 0)
    with pytest.raises(InvalidInputError, match=r"fraction must be a finite number in \(0.0, 1.0\), got 1.0"):
        random_group_split(5, 1.0, None, 0)
    with pytest.raises(InvalidInputError, match=r"groups must have shape \(5,\), got \(4,\)"):
        random_group_split(5, 0.2, np.arange(4), 0)
    with pytest.raises(ShapeError):
        AffordanceDataset(np.zeros((5, 1)), np.zeros(5), MS, groups=np.arange(4))
    # the random split only compares labels: float ids split as the integers they equal
    ids = np.repeat(np.arange(6), 3)
    for a, b in zip(random_group_split(18, 0.3, ids.astype(float), 2), random_group_split(18, 0.3, ids, 2),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(InvalidInputError, match="groups hold NaN"):
        random_group_split(3, 0.3, np.array([0.0, np.nan, 1.0]), 0)


def test_group_kfold_equals_the_dataset_method_recorded_before_the_move() -> None:
    arrays = []
    for n, groups, fraction, seed in random_split_cases():
        if fraction != 0.25:
            continue
        folds = group_kfold(n, 3, groups, seed)
        ds = AffordanceDataset(np.zeros((n, 1)), np.zeros(n), MS, groups=groups)
        for (tr, te), (tr2, te2) in zip(folds, ds.group_kfold(3, seed), strict=True):
            np.testing.assert_array_equal(tr, tr2)
            np.testing.assert_array_equal(te, te2)
            arrays += [tr.astype(np.int64), te.astype(np.int64)]
        seen = np.sort(np.concatenate([te for _, te in folds]))
        np.testing.assert_array_equal(seen, np.arange(n))
    assert digest(arrays) == RECORDED_KFOLD
    with pytest.raises(InvalidInputError, match=r"group_kfold\(k=3\) needs at least 3 groups, the data have 2"):
        group_kfold(4, 3, np.array([0, 0, 1, 1]), 0)


# ------------------------------------------------------------------ nested subsets (learning curves)
RECORDED_NESTED = "dbff821b4bae42be015a895fb88b1958fdb582bdd4f4536a135efe9513363951"


def test_nested_subsets_equal_the_scale_studys_recorded_before_the_move() -> None:
    rng = np.random.default_rng(11)
    arrays = []
    for n in (5, 40, 300):
        for seed in (0, 3, 12):
            groups = rng.integers(0, max(2, n // 3), size=n) * 7 + 100
            sizes = (1, 5, 10, 50, 10_000, n)
            subsets = nested_group_subsets(n, sizes, groups, np.random.default_rng(np.random.SeedSequence([seed, 0])))
            assert 10_000 not in subsets and n in subsets and len(subsets[n]) == n
            previous: set[int] = set()
            for size, rows in subsets.items():  # nested, whole groups, at least `size` rows
                assert len(rows) >= size and previous <= set(rows.tolist())
                assert set(np.flatnonzero(np.isin(groups, groups[rows])).tolist()) == set(rows.tolist())
                previous = set(rows.tolist())
                arrays.append(rows.astype(np.int64))
    assert digest(arrays) == RECORDED_NESTED
