"""The recorded TAG dataset: sharded, checksummed, appendable, lazily loaded, pickle-free.

On disk (a folder, e.g. ``runs/NAME/tags/``)::

    manifest.json                 format, version, task, seed, generator and its config, split,
                                  and per shard: scene-id block, row count, file sizes, SHA-256
    shard-000000.npz              np.savez_compressed: every column below except the states
    shard-000000.states.npy       float64 (rows, state_size), uncompressed: np.load(mmap_mode="r")
    ...

Shard ``b`` holds the stable TAGs of the scenes ``[b * scenes_per_shard, (b + 1) *
scenes_per_shard)``. Row columns (``row_`` prefix in the ``.npz``; one row per stable TAG):

=================  =============  ========================================================
scene_id           int64          scene index; scene i was made from SeedSequence([seed, i])
rank               int16          rank of the grasp in the generator's output (0 = best)
hook               int16          index of the grasped hook
position_camera    float64 (3,)   grasp position, camera frame (m)
rotation_camera    float64 (3,3)  grasp rotation camera_from_grasp (columns: closing, pad, approach)
position_world     float64 (3,)   grasp position, world frame (m)
rotation_world     float64 (3,3)  world_from_grasp
width              float64        contact distance (m)
score              float64        generator score
features           float32 (d,)   latent scene feature at the grasp
physics_steps      int32          physics steps of this candidate's stability test
=================  =============  ========================================================

Scene columns (``scene_`` prefix; one row per scene of the block, stable TAGs or not):
``scene_id`` int64, ``n_candidates`` int32, ``n_stable`` int32, ``n_failed_grasp`` /
``n_failed_lift`` / ``n_failed_motion`` int32 (candidates that failed at each stage of the
stability test), ``physics_steps`` int64 (all candidates), ``state`` float64 (state_size,) (the settled scene, gripper parked: where the
stability test starts). The ``.states.npy`` file holds, per row, the post-grasp state (after
the approach, the close and the small lift, before the test motions): the state an RL episode
starts from. Every state is ``mujoco.mj_getState(..., mjSTATE_INTEGRATION)``, which restores
the continued trajectory bitwise.

The folder is a chunk store with a manifest of its own: the shard files are written and checked
by the core store's checksummed-file primitives (:func:`affordance.store.write_checksummed`,
:func:`affordance.store.verify_checksummed`), the manifest's identity (every field but the shard
list and the status) is the key its shards were made under, and shard ``b``'s content is decided
by that identity and ``b`` alone. Writes are atomic (:mod:`affordance.atomic`): each file goes to
a temporary name in the folder, is flushed to disk and moved into place with ``os.replace``; the
manifest is rewritten the same way after each shard.
A shard whose files exist but which the manifest does not list does not exist. Reads check the
manifest's format and version, then, the first time a shard is touched, that its files exist,
have the recorded size and SHA-256, and hold the expected arrays; any failure raises
:class:`TAGIntegrityError` (an :class:`affordance.errors.DatasetIntegrityError`).
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from affordance.atomic import write_json_atomic
from affordance.errors import DatasetError, DatasetIntegrityError
from affordance.store import ChunkIntegrityError, verify_checksummed, write_checksummed
from domains.hooks.errors import HookDomainError
from domains.hooks.grasping.protocol import map_inputs, pose_vectors
from domains.hooks.grasping.split import SPLITS, SplitConfig, assign_splits, split_index

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "ShardData",
    "ShardFile",
    "ShardRecord",
    "TAGDataset",
    "TAGDatasetError",
    "TAGIntegrityError",
    "TAGManifest",
    "TAGSplit",
    "row_columns",
    "scene_columns",
]

FORMAT_NAME: Final = "gam-tags"
FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"


class TAGDatasetError(HookDomainError, DatasetError):
    """A TAG dataset cannot be created, appended to or read as asked (wrong version, a config
    that does not match the folder, a duplicate shard)."""


class TAGIntegrityError(TAGDatasetError, DatasetIntegrityError):
    """A TAG dataset on disk is truncated, tampered with, or does not match its manifest."""


def row_columns(feature_dim: int) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """Name -> (dtype, per-row shape) of the row columns."""
    f8, f4, i8, i4, i2 = (np.dtype(t) for t in ("<f8", "<f4", "<i8", "<i4", "<i2"))
    return {
        "scene_id": (i8, ()),
        "rank": (i2, ()),
        "hook": (i2, ()),
        "position_camera": (f8, (3,)),
        "rotation_camera": (f8, (3, 3)),
        "position_world": (f8, (3,)),
        "rotation_world": (f8, (3, 3)),
        "width": (f8, ()),
        "score": (f8, ()),
        "features": (f4, (feature_dim,)),
        "physics_steps": (i4, ()),
    }


def scene_columns(state_size: int) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """Name -> (dtype, per-scene shape) of the scene columns."""
    return {
        "scene_id": (np.dtype("<i8"), ()),
        "n_candidates": (np.dtype("<i4"), ()),
        "n_stable": (np.dtype("<i4"), ()),
        "n_failed_grasp": (np.dtype("<i4"), ()),
        "n_failed_lift": (np.dtype("<i4"), ()),
        "n_failed_motion": (np.dtype("<i4"), ()),
        "physics_steps": (np.dtype("<i8"), ()),
        "state": (np.dtype("<f8"), (state_size,)),
    }


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ShardFile(_Model):
    """One file of a shard: name (relative to the dataset folder), size, SHA-256 (hex)."""

    name: str
    bytes: int = Field(ge=0)
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


class ShardRecord(_Model):
    """A shard as the manifest lists it."""

    index: int = Field(ge=0)
    scene_start: int = Field(ge=0)
    scene_stop: int = Field(ge=0)
    rows: int = Field(ge=0)
    candidates: int = Field(ge=0)
    physics_steps: int = Field(ge=0)
    arrays: ShardFile
    states: ShardFile


class TAGManifest(_Model):
    """The dataset's manifest (``manifest.json``)."""

    format: Literal["gam-tags"] = FORMAT_NAME
    format_version: int = FORMAT_VERSION
    task: str
    seed: int = Field(ge=0)
    generator: str
    generator_config: dict[str, Any] = Field(default_factory=dict)
    feature_dim: int = Field(ge=0)
    state_size: int = Field(ge=1)
    state_spec: Literal["mjSTATE_INTEGRATION"] = "mjSTATE_INTEGRATION"
    mujoco_version: str
    scenes_per_shard: int = Field(ge=1)
    grasps_per_scene: int = Field(ge=1)
    split: SplitConfig = SplitConfig()
    collect_config: dict[str, Any] = Field(default_factory=dict)
    target_grasps: int | None = None
    complete: bool = False
    shards: tuple[ShardRecord, ...] = ()

    def identity(self) -> dict[str, Any]:
        """The fields that define what the dataset is (everything a resume must match)."""
        return self.model_dump(
            mode="json", exclude={"shards", "complete", "target_grasps"}
        )


@dataclass(frozen=True)
class ShardData:
    """One shard in memory: its index and scene block, row and scene columns, states."""

    index: int
    scene_start: int
    scene_stop: int
    rows: dict[str, np.ndarray]
    scenes: dict[str, np.ndarray]
    states: np.ndarray  # (rows, state_size) float64 (a read-only memory map when loaded)

    @property
    def n_rows(self) -> int:
        return int(self.states.shape[0])


def _write_file(path: Path, write: Any) -> ShardFile:
    """Serialise with ``write(file_object)`` and write the bytes to ``path`` atomically
    (:func:`affordance.store.write_checksummed`); return their size and checksum."""
    buf = io.BytesIO()
    write(buf)
    rec = write_checksummed(path, buf.getvalue())
    return ShardFile(name=rec.name, bytes=rec.bytes, sha256=rec.sha256)


def _check_columns(what: str, arrays: dict[str, np.ndarray],
                   spec: dict[str, tuple[np.dtype, tuple[int, ...]]], n: int) -> None:
    missing = sorted(set(spec) - set(arrays))
    extra = sorted(set(arrays) - set(spec))
    if missing or extra:
        raise TAGDatasetError(f"{what}: missing columns {missing}, unexpected columns {extra}")
    for name, (dtype, shape) in spec.items():
        arr = arrays[name]
        if arr.dtype != dtype or arr.shape != (n, *shape):
            raise TAGDatasetError(
                f"{what}: column {name!r} must be {dtype} {(n, *shape)}, got {arr.dtype} {arr.shape}"
            )


class TAGSplit:
    """The rows of one split (all its scenes) of a :class:`TAGDataset`, loaded on demand."""

    def __init__(self, dataset: TAGDataset, name: str) -> None:
        self.dataset = dataset
        self.name = name
        self._code = split_index(name)

    def _masks(self) -> Iterator[tuple[ShardData, np.ndarray]]:
        for shard in self.dataset.iter_shards():
            yield shard, self.dataset.row_splits(shard.index) == self._code

    def column(self, name: str) -> np.ndarray:
        """Row column ``name`` over this split's rows: (n, ...)."""
        spec = row_columns(self.dataset.manifest.feature_dim)
        if name not in spec:
            raise TAGDatasetError(f"unknown column {name!r}; expected one of {', '.join(spec)}")
        parts = [shard.rows[name][mask] for shard, mask in self._masks()]
        dtype, shape = spec[name]
        return np.concatenate(parts) if parts else np.zeros((0, *shape), dtype=dtype)

    def states(self) -> np.ndarray:
        """Post-grasp states of this split's rows: (n, state_size) float64 (a copy)."""
        parts = [np.asarray(shard.states[mask]) for shard, mask in self._masks()]
        size = self.dataset.manifest.state_size
        return np.concatenate(parts) if parts else np.zeros((0, size))

    @property
    def features(self) -> np.ndarray:
        return self.column("features")

    @property
    def scene_ids(self) -> np.ndarray:
        return self.column("scene_id")

    def pose_vectors(self, frame: str = "camera") -> np.ndarray:
        """Position + row-major rotation (n, 12) in ``frame`` ("camera" or "world")."""
        if frame not in ("camera", "world"):
            raise TAGDatasetError(f"frame must be 'camera' or 'world', got {frame!r}")
        return pose_vectors(self.column(f"position_{frame}"), self.column(f"rotation_{frame}"))

    def inputs(self) -> np.ndarray:
        """The MAP input of every row (:func:`~domains.hooks.grasping.protocol.map_inputs`):
        camera-frame pose (12) then latent feature, (n, 12 + d) float64."""
        return map_inputs(self.column("position_camera"), self.column("rotation_camera"), self.features)

    def __len__(self) -> int:
        return int(sum(mask.sum() for _, mask in self._masks()))


class TAGDataset:
    """A TAG dataset folder. ``TAGDataset.open(path)`` to read (and append);
    ``TAGDataset.create(path, manifest)`` to start one."""

    def __init__(self, path: Path, manifest: TAGManifest, *, verify: bool = True) -> None:
        self.path = path
        self._manifest = manifest
        self.verify_checksums = verify
        self._cache: dict[int, ShardData] = {}
        self._splits: dict[int, np.ndarray] = {}

    # -- opening --------------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | os.PathLike[str], manifest: TAGManifest) -> TAGDataset:
        """Create the folder and write ``manifest`` (which must list no shards). Raises
        :class:`TAGDatasetError` if the folder already holds a manifest."""
        root = Path(path)
        if (root / MANIFEST_NAME).exists():
            raise TAGDatasetError(f"{root} already holds a TAG dataset; open it to append")
        if manifest.shards:
            raise TAGDatasetError("a new dataset's manifest must list no shards")
        root.mkdir(parents=True, exist_ok=True)
        ds = cls(root, manifest)
        ds._write_manifest(manifest)
        return ds

    @classmethod
    def open(cls, path: str | os.PathLike[str], *, verify: bool = True) -> TAGDataset:
        """Open a dataset folder; checks the manifest now and each shard when first read
        (``verify=False`` skips the SHA-256 of shard files, not the size and shape checks)."""
        root = Path(path)
        mpath = root / MANIFEST_NAME
        if not mpath.is_file():
            raise TAGDatasetError(f"no TAG dataset at {root}: {MANIFEST_NAME} not found")
        try:
            raw = json.loads(mpath.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise TAGIntegrityError(f"{mpath} is not valid JSON: {err}") from err
        if not isinstance(raw, dict) or raw.get("format") != FORMAT_NAME:
            raise TAGIntegrityError(
                f"{mpath} is not a {FORMAT_NAME!r} manifest (format = "
                f"{raw.get('format') if isinstance(raw, dict) else None!r})"
            )
        if raw.get("format_version") != FORMAT_VERSION:
            raise TAGDatasetError(
                f"{mpath} has format_version {raw.get('format_version')!r}; this gam reads "
                f"version {FORMAT_VERSION} only"
            )
        try:
            manifest = TAGManifest.model_validate(raw)
        except ValidationError as err:
            raise TAGIntegrityError(f"{mpath} does not match the manifest schema: {err}") from err
        indices = [s.index for s in manifest.shards]
        if len(set(indices)) != len(indices):
            raise TAGIntegrityError(f"{mpath} lists a shard index twice: {sorted(indices)}")
        return cls(root, manifest, verify=verify)

    @property
    def manifest(self) -> TAGManifest:
        return self._manifest

    # -- writing --------------------------------------------------------------------------
    def _write_manifest(self, manifest: TAGManifest) -> None:
        write_json_atomic(self.path / MANIFEST_NAME, manifest.model_dump(mode="json"))
        self._manifest = manifest

    def shard_paths(self, index: int) -> tuple[Path, Path]:
        """Paths of shard ``index``'s arrays (.npz) and states (.states.npy) files."""
        return (self.path / f"shard-{index:06d}.npz", self.path / f"shard-{index:06d}.states.npy")

    def write_shard(self, shard: ShardData) -> ShardRecord:
        """Write a shard's files atomically, then the manifest listing it. Raises
        :class:`TAGDatasetError` for a shard already listed or with the wrong columns."""
        m = self._manifest
        if any(s.index == shard.index for s in m.shards):
            raise TAGDatasetError(f"shard {shard.index} is already in {self.path / MANIFEST_NAME}")
        n = shard.n_rows
        _check_columns(f"shard {shard.index} rows", shard.rows, row_columns(m.feature_dim), n)
        n_scenes = shard.scenes["scene_id"].shape[0] if "scene_id" in shard.scenes else -1
        _check_columns(f"shard {shard.index} scenes", shard.scenes, scene_columns(m.state_size), n_scenes)
        if shard.states.dtype != np.float64 or shard.states.shape != (n, m.state_size):
            raise TAGDatasetError(
                f"shard {shard.index} states must be float64 ({n}, {m.state_size}), got "
                f"{shard.states.dtype} {shard.states.shape}"
            )
        arrays_path, states_path = self.shard_paths(shard.index)
        payload = {f"row_{k}": v for k, v in shard.rows.items()}
        payload.update({f"scene_{k}": v for k, v in shard.scenes.items()})
        # numpy's stub checks **kwds against its allow_pickle: bool (not passed: numpy < 2.1 lacks it)
        arrays = _write_file(arrays_path, lambda f: np.savez_compressed(f, **payload))  # type: ignore[arg-type]
        states = _write_file(
            states_path, lambda f: np.save(f, np.ascontiguousarray(shard.states), allow_pickle=False)
        )
        record = ShardRecord(
            index=shard.index, scene_start=shard.scene_start, scene_stop=shard.scene_stop,
            rows=n, candidates=int(shard.scenes["n_candidates"].sum()),
            physics_steps=int(shard.scenes["physics_steps"].sum()), arrays=arrays, states=states,
        )
        shards = tuple(sorted((*m.shards, record), key=lambda s: s.index))
        self._write_manifest(m.model_copy(update={"shards": shards}))
        return record

    def remove_shards(self, indices: Sequence[int]) -> None:
        """Drop shards from the manifest (first) and delete their files (then)."""
        drop = set(int(i) for i in indices)
        m = self._manifest
        self._write_manifest(m.model_copy(update={"shards": tuple(s for s in m.shards if s.index not in drop)}))
        for i in drop:
            self._cache.pop(i, None)
            self._splits.pop(i, None)
            for p in self.shard_paths(i):
                p.unlink(missing_ok=True)

    def set_status(self, *, complete: bool, target_grasps: int | None) -> None:
        """Record whether the collection reached its target (atomic manifest rewrite)."""
        self._write_manifest(self._manifest.model_copy(update={"complete": complete, "target_grasps": target_grasps}))

    # -- reading --------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(sum(s.rows for s in self._manifest.shards))

    @property
    def shard_indices(self) -> list[int]:
        return [s.index for s in self._manifest.shards]

    def _check_file(self, f: ShardFile, shard: int) -> Path:
        """The path of one listed file of ``shard`` after the core store's checks (it exists,
        with the recorded size and, with ``verify_checksums``, SHA-256)."""
        try:
            return verify_checksummed(self.path, f, checksum=self.verify_checksums)
        except ChunkIntegrityError as err:
            raise TAGIntegrityError(f"shard {shard}: {err}") from err

    def check_shard_files(self, index: int) -> None:
        """Check shard ``index``'s files against the manifest (sizes and SHA-256) without
        reading their arrays; raises :class:`TAGIntegrityError`."""
        rec = next((s for s in self._manifest.shards if s.index == index), None)
        if rec is None:
            raise TAGDatasetError(f"no shard {index} in {self.path}; shards: {self.shard_indices}")
        for f in (rec.arrays, rec.states):
            try:
                verify_checksummed(self.path, f)
            except ChunkIntegrityError as err:
                raise TAGIntegrityError(f"shard {index}: {err}") from err

    def load_shard(self, index: int) -> ShardData:
        """Shard ``index``, checked on first access and cached (states memory-mapped)."""
        if index in self._cache:
            return self._cache[index]
        rec = next((s for s in self._manifest.shards if s.index == index), None)
        if rec is None:
            raise TAGDatasetError(f"no shard {index} in {self.path}; shards: {self.shard_indices}")
        m = self._manifest
        arrays_path = self._check_file(rec.arrays, index)
        states_path = self._check_file(rec.states, index)
        try:
            with np.load(arrays_path, allow_pickle=False) as z:
                loaded = {k: z[k] for k in z.files}
            states = np.load(states_path, mmap_mode="r", allow_pickle=False)
        except Exception as err:  # zip, zlib, npy header errors: all mean a damaged file
            raise TAGIntegrityError(f"shard {index}: cannot read its files: {err!r}") from err
        rows = {k[4:]: v for k, v in loaded.items() if k.startswith("row_")}
        scenes = {k[6:]: v for k, v in loaded.items() if k.startswith("scene_")}
        try:
            _check_columns(f"shard {index} rows", rows, row_columns(m.feature_dim), rec.rows)
            _check_columns(f"shard {index} scenes", scenes, scene_columns(m.state_size),
                           rec.scene_stop - rec.scene_start)
        except TAGDatasetError as err:
            raise TAGIntegrityError(str(err)) from err
        if states.dtype != np.float64 or states.shape != (rec.rows, m.state_size):
            raise TAGIntegrityError(
                f"shard {index}: states are {states.dtype} {states.shape}, expected float64 "
                f"({rec.rows}, {m.state_size})"
            )
        ids = rows["scene_id"]
        if ids.size and (ids.min() < rec.scene_start or ids.max() >= rec.scene_stop):
            raise TAGIntegrityError(
                f"shard {index}: scene ids outside its block [{rec.scene_start}, {rec.scene_stop})"
            )
        shard = ShardData(index, rec.scene_start, rec.scene_stop, rows, scenes, states)
        self._cache[index] = shard
        return shard

    def iter_shards(self) -> Iterator[ShardData]:
        """Every shard in index order (each checked on first access)."""
        for i in self.shard_indices:
            yield self.load_shard(i)

    def verify(self) -> None:
        """Check every shard now (sizes, checksums, arrays); raises TAGIntegrityError."""
        self._cache.clear()
        for _ in self.iter_shards():
            pass

    def column(self, name: str) -> np.ndarray:
        """Row column ``name`` over every row, in shard order: (n, ...)."""
        spec = row_columns(self._manifest.feature_dim)
        if name not in spec:
            raise TAGDatasetError(f"unknown column {name!r}; expected one of {', '.join(spec)}")
        parts = [s.rows[name] for s in self.iter_shards()]
        dtype, shape = spec[name]
        return np.concatenate(parts) if parts else np.zeros((0, *shape), dtype=dtype)

    def states(self) -> np.ndarray:
        """Every post-grasp state: (n, state_size) float64 (a copy)."""
        parts = [np.asarray(s.states) for s in self.iter_shards()]
        return np.concatenate(parts) if parts else np.zeros((0, self._manifest.state_size))

    def scene_table(self) -> dict[str, np.ndarray]:
        """Scene columns over every shard (scene_id, n_candidates, n_stable, physics_steps, state)."""
        spec = scene_columns(self._manifest.state_size)
        out = {}
        shards = list(self.iter_shards())
        for name, (dtype, shape) in spec.items():
            parts = [s.scenes[name] for s in shards]
            out[name] = np.concatenate(parts) if parts else np.zeros((0, *shape), dtype=dtype)
        return out

    def row_splits(self, index: int) -> np.ndarray:
        """Split index (0 train, 1 validation, 2 test) of every row of shard ``index``, cached."""
        if index not in self._splits:
            ids = self.load_shard(index).rows["scene_id"]
            self._splits[index] = assign_splits(ids, self._manifest.split)
        return self._splits[index]

    def split(self, name: str) -> TAGSplit:
        """The rows of split ``name`` (one of :data:`~domains.hooks.grasping.split.SPLITS`)."""
        return TAGSplit(self, name)

    def split_of_scenes(self, scene_ids: np.ndarray) -> np.ndarray:
        """Split names of ``scene_ids`` under this dataset's split: (n,) str."""
        codes = assign_splits(np.asarray(scene_ids), self._manifest.split)
        return np.asarray(SPLITS, dtype=object)[codes].astype(str)

    def bytes_on_disk(self) -> int:
        """Bytes of every listed shard file (the manifest excluded)."""
        return int(sum(s.arrays.bytes + s.states.bytes for s in self._manifest.shards))
