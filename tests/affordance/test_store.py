"""The core's content-keyed chunk store: keys from content, damaged chunks, aligned arrays, resume."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from affordance import AffordanceDataset, Measurement
from affordance.errors import DatasetError, DatasetIntegrityError, InvalidInputError
from affordance.store import (
    ChunkFile,
    ChunkIntegrityError,
    ChunkMissingError,
    ChunkStore,
    DamagedChunkWarning,
    key_digest,
    verify_checksummed,
    write_checksummed,
)

KEY = {"job": "roll out", "seed": 7, "policy": "zero", "inputs": "ab12"}


def _arrays(k: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(k)
    n = 3 + k  # chunks of different lengths
    return {"y": rng.random((n, 2)), "row": np.arange(10 * k, 10 * k + n, dtype=np.int64),
            "scene": np.full(1, k, dtype=np.int32)}  # a column of another length per chunk


def _flip_byte(path, offset: int = -40) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def test_the_key_is_the_content_not_its_spelling():
    assert key_digest({"a": 1, "b": [1, 2]}) == key_digest({"b": [1, 2], "a": 1})  # order of keys
    assert key_digest({"a": np.int64(1), "b": np.array([1, 2])}) == key_digest({"a": 1, "b": [1, 2]})
    assert key_digest({"a": 1}) != key_digest({"a": 2})
    with pytest.raises(InvalidInputError, match="NaN"):
        key_digest({"a": float("nan")})


def test_a_changed_input_or_another_chunk_gives_another_key(tmp_path):
    store = ChunkStore(tmp_path, KEY)
    assert store.chunk_key(0) != store.chunk_key(1)
    assert store.chunk_key([0, 1, 2]) != store.chunk_key([0, 1, 3])
    for field, value in (("seed", 8), ("policy", "one"), ("inputs", "ab13")):
        other = ChunkStore(tmp_path, {**KEY, field: value})
        assert other.chunk_key(0) != store.chunk_key(0) and other.chunk_path(0) != store.chunk_path(0)
    assert ChunkStore(tmp_path / "elsewhere", dict(reversed(list(KEY.items())))).chunk_key(0) == store.chunk_key(0)


def test_a_chunk_round_trips_and_only_its_own_key_reads_it(tmp_path):
    store = ChunkStore(tmp_path, KEY)
    assert store.get(0) is None
    store.put(0, _arrays(0), meta={"seconds": 1.5})
    got = store.get(0)
    assert got is not None and sorted(got) == ["row", "scene", "y"]
    np.testing.assert_array_equal(got["y"], _arrays(0)["y"])
    assert got["row"].dtype == np.int64 and store.get_meta(0) == {"seconds": 1.5}
    assert ChunkStore(tmp_path, {**KEY, "seed": 8}).get(0) is None  # another job's store: its own file
    assert store.get(1) is None and store.get(0) is not None


def test_a_chunk_file_of_another_key_at_the_path_is_stale_and_removed(tmp_path):
    store, other = ChunkStore(tmp_path, KEY), ChunkStore(tmp_path, {**KEY, "seed": 8})
    other.put(0, _arrays(0))
    other.chunk_path(0).rename(store.chunk_path(0))  # as if two keys shared a file name
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # stale, not damaged: no warning
        assert store.get(0) is None
    assert not store.chunk_path(0).exists()


@pytest.mark.parametrize("damage", ["flip", "truncate", "junk"])
def test_a_damaged_chunk_is_removed_with_a_warning_and_recomputed(tmp_path, damage):
    store = ChunkStore(tmp_path, KEY)
    path = store.put(0, _arrays(0))
    if damage == "flip":
        _flip_byte(path, len(path.read_bytes()) // 2)
    elif damage == "truncate":
        path.write_bytes(path.read_bytes()[:100])
    else:
        path.write_bytes(b"not a zip at all")
    with pytest.warns(DamagedChunkWarning, match="damaged chunk"):
        assert store.get(0) is None
    assert not path.exists()
    store.put(0, _arrays(0))  # the recomputed chunk
    np.testing.assert_array_equal(store.get(0)["y"], _arrays(0)["y"])


def test_a_damaged_chunk_raises_a_typed_error_when_asked_to(tmp_path):
    store = ChunkStore(tmp_path, KEY, on_damage="raise")
    path = store.put(0, _arrays(0))
    _flip_byte(path, len(path.read_bytes()) // 2)
    with pytest.raises(ChunkIntegrityError, match="damaged chunk") as info:
        store.get(0)
    assert isinstance(info.value, DatasetIntegrityError) and path.exists()  # kept for inspection
    with pytest.raises(InvalidInputError, match="on_damage"):
        ChunkStore(tmp_path, KEY, on_damage="ignore")  # type: ignore[arg-type]


def test_aligned_concatenates_every_chunk_in_the_order_given(tmp_path):
    store = ChunkStore(tmp_path, KEY)
    for k in (2, 0, 1):  # finished in any order
        store.put(k, _arrays(k))
    out = store.aligned([0, 1, 2])
    np.testing.assert_array_equal(out["row"], np.concatenate([_arrays(k)["row"] for k in range(3)]))
    np.testing.assert_array_equal(out["y"], np.concatenate([_arrays(k)["y"] for k in range(3)]))
    np.testing.assert_array_equal(out["scene"], [0, 1, 2])
    assert out["y"].shape == (3 + 4 + 5, 2)
    rev = store.aligned([2, 1, 0])
    np.testing.assert_array_equal(rev["scene"], [2, 1, 0])


def test_aligned_names_the_missing_chunks_and_refuses_disagreeing_ones(tmp_path):
    store = ChunkStore(tmp_path, KEY)
    store.put(0, _arrays(0))
    with pytest.raises(ChunkMissingError, match=r"1 of 2 chunks.*positions \[1\]") as info:
        store.aligned([0, 1])
    assert isinstance(info.value, DatasetError)
    store.put(1, {**_arrays(1), "y": np.zeros((4, 3))})  # another trailing shape
    with pytest.raises(ChunkIntegrityError, match=r"'y'.*trailing shape"):
        store.aligned([0, 1])
    store.put(1, {"y": np.zeros((4, 2))})  # other names
    with pytest.raises(ChunkIntegrityError, match="holds arrays"):
        store.aligned([0, 1])


def test_a_job_resumes_with_the_missing_chunks_only(tmp_path):
    """A job killed after two of four chunks: a rerun computes the other two, and the result is
    the uninterrupted job's."""
    calls: list[int] = []

    def compute(k: int) -> dict[str, np.ndarray]:
        calls.append(k)
        return _arrays(k)

    def job(root, stop_after: int | None = None) -> dict[str, np.ndarray] | None:
        store = ChunkStore(root, KEY)
        done = store.finished_arrays(list(range(4)))
        for k in range(4):
            if k in done:
                continue
            if stop_after is not None and len(calls) == stop_after:
                return None  # killed
            store.put(k, compute(k))
        return store.aligned(list(range(4)))

    assert job(tmp_path / "a", stop_after=2) is None and calls == [0, 1]
    resumed = job(tmp_path / "a")
    assert calls == [0, 1, 2, 3]
    calls.clear()
    whole = job(tmp_path / "b")
    assert calls == [0, 1, 2, 3]
    assert resumed is not None and whole is not None
    for name in whole:
        np.testing.assert_array_equal(resumed[name], whole[name])


def test_dataset_chunks_warn_on_damage_and_merge_without_bookkeeping(tmp_path):
    ms = [Measurement(name="success", kind="probability")]
    ds = AffordanceDataset(np.arange(12.0).reshape(6, 2), np.linspace(0, 1, 6).reshape(6, 1), ms,
                           metadata={"policy": "zero"})
    store = ChunkStore(tmp_path, KEY)
    store.save([0, 1, 2], ds.subset([0, 1, 2]))
    path = store.save([3, 4, 5], ds.subset([3, 4, 5]))
    merged = ChunkStore.merge(list(store.finished([[0, 1, 2], [3, 4, 5]]).values()))
    np.testing.assert_array_equal(merged.X, ds.X)
    assert merged.metadata == {"policy": "zero"}
    _flip_byte(path, len(path.read_bytes()) // 2)
    with pytest.warns(DamagedChunkWarning):
        assert store.load([3, 4, 5]) is None
    assert sorted(store.finished([[0, 1, 2], [3, 4, 5]])) == [0]


def test_checksummed_files_detect_missing_truncated_and_flipped_files(tmp_path):
    rec = write_checksummed(tmp_path / "a.bin", b"0123456789" * 10)
    assert rec == ChunkFile(name="a.bin", bytes=100, sha256=rec.sha256)
    assert verify_checksummed(tmp_path, rec) == tmp_path / "a.bin"
    _flip_byte(tmp_path / "a.bin", 5)
    with pytest.raises(ChunkIntegrityError, match=r"SHA-256 .* does not match"):
        verify_checksummed(tmp_path, rec)
    assert verify_checksummed(tmp_path, rec, checksum=False).name == "a.bin"  # size still right
    (tmp_path / "a.bin").write_bytes(b"short")
    with pytest.raises(ChunkIntegrityError, match="5 bytes, the manifest says 100"):
        verify_checksummed(tmp_path, rec)
    (tmp_path / "a.bin").unlink()
    with pytest.raises(ChunkIntegrityError, match=r"a\.bin listed in the manifest is missing"):
        verify_checksummed(tmp_path, rec)


def test_retain_removes_the_stale_chunks_of_earlier_keys_only(tmp_path):
    old, new = ChunkStore(tmp_path, KEY), ChunkStore(tmp_path, {**KEY, "seed": 8})
    old.put(0, _arrays(0))
    new.put(0, _arrays(0))
    new.put(1, _arrays(1))
    gone = new.retain([0, 1])
    assert gone == [old.chunk_path(0)] and not old.chunk_path(0).exists()
    assert new.get(0) is not None and new.get(1) is not None
    assert new.retain([1]) == [new.chunk_path(0)]
    assert ChunkStore(tmp_path / "absent", KEY).retain([0]) == []
