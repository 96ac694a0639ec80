"""AffordanceDataset: validation, subsets, grouped splits, checksummed save/load."""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest

from affordance.archive import manifest_digest
from affordance.data import AffordanceDataset
from affordance.errors import (
    DatasetError,
    DatasetIntegrityError,
    InvalidInputError,
    MeasurementMismatchError,
    NonFiniteError,
    ShapeError,
    UnknownMeasurementError,
)
from affordance.measurements import Measurement

MS = [Measurement("success", kind="probability"), Measurement("ngom", kind="value", unit="m", bounds=(0.0, 10.0))]


def make(n: int = 40, n_groups: int = 8, seed: int = 0, string_groups: bool = False) -> AffordanceDataset:
    rng = np.random.default_rng(seed)
    groups = rng.integers(0, n_groups, size=n)
    if string_groups:
        groups = np.array([f"scene-{g}" for g in groups])
    Y = np.stack([rng.random(n), rng.random(n) * 2], axis=1)
    return AffordanceDataset(rng.normal(size=(n, 3)), Y, MS, groups=groups, metadata={"policy": "random", "seed": seed},
                             extras={"Y_std": rng.random((n, 2))})


def test_basic_accessors() -> None:
    ds = make()
    assert len(ds) == 40 and ds.n_features == 3
    assert ds.measurement_names == ["success", "ngom"]
    np.testing.assert_array_equal(ds.column("ngom"), ds.Y[:, 1])
    with pytest.raises(UnknownMeasurementError, match="'drop'"):
        ds.column("drop")
    with pytest.raises(ValueError, match="read-only"):
        ds.X[0, 0] = 1.0


@pytest.mark.parametrize(
    ("X", "Y", "err", "msg"),
    [
        (np.zeros((3,)), np.zeros((3, 2)), ShapeError, "X must be 2-D"),
        (np.zeros((3, 2)), np.zeros((4, 2)), ShapeError, "Y must have shape"),
        (np.zeros((3, 2)), np.zeros((3, 3)), ShapeError, r"\(n, 2\)"),
        (np.array([[0.0, np.nan]] * 3), np.zeros((3, 2)), NonFiniteError, "X holds non-finite"),
        (np.zeros((3, 2)), np.array([[0.5, np.inf]] * 3), NonFiniteError, "ngom"),
        (np.zeros((3, 2)), np.array([[1.5, 0.0]] * 3), InvalidInputError, "'success'"),
        (np.zeros((3, 2)), np.array([[0.5, -1.0]] * 3), InvalidInputError, r"\[0.0, 10.0\]"),
    ],
)
def test_validation(X: np.ndarray, Y: np.ndarray, err: type[Exception], msg: str) -> None:
    with pytest.raises(err, match=msg):
        AffordanceDataset(X, Y, MS)


def test_groups_and_metadata_validation() -> None:
    with pytest.raises(ShapeError, match="groups"):
        AffordanceDataset(np.zeros((3, 1)), np.zeros((3, 2)), MS, groups=[1, 2])
    with pytest.raises(InvalidInputError, match="JSON"):
        AffordanceDataset(np.zeros((3, 1)), np.zeros((3, 2)), MS, metadata={"x": object()})
    with pytest.raises(InvalidInputError, match="JSON"):
        AffordanceDataset(np.zeros((3, 1)), np.zeros((3, 2)), MS, metadata={"x": float("nan")})
    with pytest.raises(ShapeError, match="extras"):
        AffordanceDataset(np.zeros((3, 1)), np.zeros((3, 2)), MS, extras={"c": np.zeros(2)})


def test_subset_and_concat() -> None:
    ds = make()
    sub = ds.subset(np.arange(5))
    assert len(sub) == 5 and sub.extras["Y_std"].shape == (5, 2)
    mask = ds.Y[:, 0] > 0.5
    assert len(ds.subset(mask)) == int(mask.sum())
    with pytest.raises(InvalidInputError, match="out of range"):
        ds.subset([100])
    both = AffordanceDataset.concat([sub, ds])
    assert len(both) == 45
    np.testing.assert_array_equal(both.X[5:], ds.X)
    assert both.metadata["sources"][0]["policy"] == "random"
    other = AffordanceDataset(np.zeros((2, 3)), np.zeros((2, 1)), [Measurement("success", kind="probability")])
    with pytest.raises(MeasurementMismatchError, match="measurements"):
        AffordanceDataset.concat([ds, other])


@pytest.mark.parametrize("string_groups", [False, True])
@pytest.mark.parametrize("seed", range(5))
def test_train_test_split_never_leaks_a_group(seed: int, string_groups: bool) -> None:
    ds = make(n=60, n_groups=10, seed=seed, string_groups=string_groups)
    train, test = ds.train_test_split(0.25, seed=seed)
    assert train.groups is not None and test.groups is not None
    assert set(train.groups.tolist()).isdisjoint(test.groups.tolist())
    assert len(train) + len(test) == len(ds)
    assert len(test) >= 15


def test_split_is_seeded_and_ungrouped_works() -> None:
    ds = make()
    a = ds.train_test_indices(0.3, seed=1)
    b = ds.train_test_indices(0.3, seed=1)
    np.testing.assert_array_equal(a[1], b[1])
    plain = AffordanceDataset(ds.X, ds.Y, MS)
    tr, te = plain.train_test_indices(0.25, seed=0)
    assert len(te) == 10 and set(tr.tolist()).isdisjoint(te.tolist())
    with pytest.raises(InvalidInputError, match="test_size"):
        ds.train_test_indices(1.5, seed=0)


def test_group_kfold_partitions_groups() -> None:
    ds = make(n=80, n_groups=12)
    assert ds.groups is not None
    seen: list[int] = []
    for tr, te in ds.group_kfold(4, seed=3):
        assert set(ds.groups[tr].tolist()).isdisjoint(ds.groups[te].tolist())
        assert len(tr) + len(te) == len(ds)
        seen += te.tolist()
    assert sorted(seen) == list(range(len(ds)))
    with pytest.raises(InvalidInputError, match="at least 20 groups"):
        list(ds.group_kfold(20, seed=0))


def test_save_load_round_trip(tmp_path: Path) -> None:
    ds = make(string_groups=True)
    path = ds.save(tmp_path / "ds.gamds")
    back = AffordanceDataset.load(path)
    np.testing.assert_array_equal(back.X, ds.X)
    np.testing.assert_array_equal(back.Y, ds.Y)
    assert back.groups is not None and ds.groups is not None
    np.testing.assert_array_equal(back.groups, ds.groups)
    np.testing.assert_array_equal(back.extras["Y_std"], ds.extras["Y_std"])
    assert back.measurements == ds.measurements and back.metadata == ds.metadata
    # The archive is plain numpy + JSON, loadable without pickle.
    with np.load(path, allow_pickle=False) as npz:
        np.testing.assert_array_equal(npz["X"], ds.X)
    with zipfile.ZipFile(path) as zf:
        manifest = json.loads(zf.read("manifest.json"))
    assert manifest["format_version"] == 1 and len(manifest["arrays"]["X"]["sha256"]) == 64


def test_infinite_bounds_round_trip(tmp_path: Path) -> None:
    ms = [Measurement("cost", kind="value", bounds=(0.0, float("inf")))]
    ds = AffordanceDataset(np.zeros((2, 1)), np.ones((2, 1)), ms)
    assert AffordanceDataset.load(ds.save(tmp_path / "d")).measurements == tuple(ms)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such file"):
        AffordanceDataset.load(tmp_path / "nope")


def test_truncated_file_detected(tmp_path: Path) -> None:
    path = make().save(tmp_path / "ds")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetIntegrityError, match="truncated or corrupted"):
        AffordanceDataset.load(path)


def test_flipped_byte_detected(tmp_path: Path) -> None:
    ds = make()
    path = ds.save(tmp_path / "ds")
    data = bytearray(path.read_bytes())
    # Flip a byte inside X's array data (after the manifest and the .npy header).
    marker = data.find(ds.X.tobytes()[:16])
    assert marker > 0
    data[marker + 3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetIntegrityError, match="ds"):
        AffordanceDataset.load(path)


def _rewrite(path: Path, edit: dict[str, bytes]) -> None:
    with zipfile.ZipFile(path) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    entries.update(edit)
    with zipfile.ZipFile(path, "w") as zf:
        for n, b in entries.items():
            zf.writestr(n, b)


def test_tampered_array_checksum_mismatch(tmp_path: Path) -> None:
    ds = make()
    path = ds.save(tmp_path / "ds")
    buf = io.BytesIO()
    np.save(buf, ds.X + 1.0)  # a valid array, consistent zip, but not what the manifest hashed
    _rewrite(path, {"X.npy": buf.getvalue()})
    with pytest.raises(DatasetIntegrityError, match=r"checksum mismatch for 'X\.npy'"):
        AffordanceDataset.load(path)


def test_wrong_version_and_format(tmp_path: Path) -> None:
    path = make().save(tmp_path / "ds")
    with zipfile.ZipFile(path) as zf:
        manifest = json.loads(zf.read("manifest.json"))
    manifest["format_version"] = 99
    manifest["manifest_sha256"] = manifest_digest(manifest)  # a file a newer version wrote
    _rewrite(path, {"manifest.json": json.dumps(manifest).encode()})
    with pytest.raises(DatasetError, match="format_version 99"):
        AffordanceDataset.load(path)
    manifest["format_version"], manifest["format"] = 1, "something.else"
    manifest["manifest_sha256"] = manifest_digest(manifest)
    _rewrite(path, {"manifest.json": json.dumps(manifest).encode()})
    with pytest.raises(DatasetError, match=r"something\.else"):
        AffordanceDataset.load(path)


def test_inconsistent_shapes_detected(tmp_path: Path) -> None:
    path = make().save(tmp_path / "ds")
    with zipfile.ZipFile(path) as zf:
        manifest = json.loads(zf.read("manifest.json"))
    manifest["n_rows"] = 41
    manifest["manifest_sha256"] = manifest_digest(manifest)  # the semantic check, past the digest
    _rewrite(path, {"manifest.json": json.dumps(manifest).encode()})
    with pytest.raises(DatasetIntegrityError, match="manifest says"):
        AffordanceDataset.load(path)


def test_save_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ds = make()
    path = ds.save(tmp_path / "ds")
    before = path.read_bytes()

    def boom(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        make(seed=1).save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before  # the old file is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no temp file left behind
