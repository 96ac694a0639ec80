"""The TAG collection job: tangled scenes -> top-view cloud -> TAG generator -> stability test
-> TAG dataset shards.

Work is defined by scene ids. Scene ``i`` is made from ``numpy.random.default_rng(
SeedSequence([seed, i]))`` (the tangle, then the generator's sampling, in that order), so its
TAGs depend on ``(config, i)`` only. Shard ``b`` covers the scene block ``[b S, (b + 1) S)``
(``S = scenes_per_shard``) and is computed whole by one worker; the parent process alone writes
the shards and the manifest (atomically, after each shard).

Stopping rule: the dataset is the shortest prefix of blocks ``0 .. B-1`` whose stable TAGs
total at least ``target`` (so it rounds *up* to whole shards). Workers run shards in
ascending order; a shard past ``B`` that finished while ``B`` was being reached is removed at
the end. Hence the recorded dataset is the same for any worker count (bit for bit, given the
same machine and library versions) and the same whether or not the job was interrupted.

Asking a complete dataset for fewer TAGs than it was collected for changes nothing. Asking it
for more grows it: its manifest says ``complete: false`` (with the new target) until the new
target is met, so a dataset killed while growing is not mistaken for a finished one.

Resuming: run the same command again. The TAG dataset folder is the job's chunk store (its
manifest's identity, task, seed and every config field, is the key; shard ``b`` is decided by
that key and ``b``; files written and checked by :mod:`affordance.store`'s checksummed-file
primitives). The identity must match; blocks it lists are checked against their recorded sizes
and SHA-256 (a damaged one is dropped with a :class:`~affordance.store.DamagedChunkWarning` and
collected again, bit for bit the same), the others skipped; temporary files of an interrupted
write are deleted, and work continues with the lowest missing block. A complete dataset asked
for no more TAGs than it holds is returned unread.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
from pydantic import Field

from affordance.execution import ExecutorOptions, WorkerPool, executor_for
from affordance.store import DamagedChunkWarning
from domains.hooks.errors import InvalidConfigError
from domains.hooks.grasping.antipodal import AntipodalConfig
from domains.hooks.grasping.collect_options import CollectOptions
from domains.hooks.grasping.dataset import (
    ShardData,
    TAGDataset,
    TAGDatasetError,
    TAGIntegrityError,
    TAGManifest,
    row_columns,
    scene_columns,
)
from domains.hooks.grasping.protocol import TAGGenerator
from domains.hooks.grasping.split import SplitConfig
from domains.hooks.grasping.stability import StabilityConfig
from domains.hooks.sim.config import PhysicsConfig, SceneConfig
from domains.hooks.sim.geometry import get_task
from domains.hooks.sim.tangles import TangleConfig

__all__ = [
    "DEFAULT_GENERATOR",
    "CollectConfig",
    "CollectSummary",
    "CollectTask",
    "collect",
    "dataset_path",
    "make_generator",
]


DEFAULT_GENERATOR = "domains.hooks.grasping.antipodal:AntipodalGenerator"


def make_generator(config: CollectConfig) -> TAGGenerator:
    """The collection's TAG generator: ``AntipodalGenerator(config.generator)`` for the default
    factory, else ``factory()`` imported from ``config.generator_factory`` ("module:callable",
    importable in worker processes). Raises TAGDatasetError if it is not a TAGGenerator."""
    module_name, attr = config.generator_factory.split(":")
    if config.generator_factory == DEFAULT_GENERATOR:
        from domains.hooks.grasping.antipodal import AntipodalGenerator

        return AntipodalGenerator(config.generator)
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as err:
        raise TAGDatasetError(f"cannot import generator factory {config.generator_factory!r}: {err}") from err
    generator = factory()
    if not isinstance(generator, TAGGenerator):
        raise TAGDatasetError(
            f"{config.generator_factory!r} returned a {type(generator).__name__}, not a TAGGenerator "
            "(name, feature_dim, generate)"
        )
    return generator


def _generator_config(generator: TAGGenerator) -> dict[str, Any]:
    cfg: Any = getattr(generator, "config", None)
    return cfg.model_dump(mode="json") if hasattr(cfg, "model_dump") else {}


class CollectConfig(CollectOptions):
    """Everything that determines a TAG dataset's content (recorded in its manifest): the
    :class:`CollectOptions` and the task, seed, generator, physics and split."""

    task: str = Field(description="2C, 3C, 4C, 3C+ or 3S")
    seed: int = Field(0, ge=0, description="scene i uses SeedSequence([seed, i])")
    generator_factory: str = Field(
        DEFAULT_GENERATOR,
        pattern=r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$",
        description="'module:callable' returning a TAGGenerator; the default is built from `generator`",
    )
    generator: AntipodalConfig = AntipodalConfig()
    stability: StabilityConfig = StabilityConfig()
    tangle: TangleConfig = TangleConfig()
    physics: PhysicsConfig = PhysicsConfig()
    scene: SceneConfig = SceneConfig()
    split: SplitConfig = SplitConfig()

    def model_post_init(self, context: Any) -> None:
        get_task(self.task)  # UnknownTaskError names the valid tasks
        grip, test = self.generator.gripper, self.stability
        if test.pre_grasp_distance > grip.approach_distance:
            raise InvalidConfigError(
                f"stability.pre_grasp_distance {test.pre_grasp_distance} m exceeds the generator's "
                f"collision sweep gripper.approach_distance {grip.approach_distance} m: the "
                "approach path would not be checked"
            )
        if test.open_clearance != grip.open_clearance:
            raise InvalidConfigError(
                f"stability.open_clearance {test.open_clearance} m differs from the generator's "
                f"gripper.open_clearance {grip.open_clearance} m: the fingers would open wider or "
                "narrower than the collision check assumed"
            )


@dataclass(frozen=True)
class CollectSummary:
    """What one :func:`collect` call did. ``rows``: stable TAGs in the dataset at the end;
    ``new_shards``: shards computed by this call; ``candidates`` / ``physics_steps`` /
    ``seconds``: work done by this call (summed over its shards; seconds are wall time)."""

    path: Path
    rows: int
    shards: int
    new_shards: int
    new_rows: int
    candidates: int
    physics_steps: int
    seconds: float
    complete: bool


def dataset_path(out: str | Path) -> Path:
    """The TAG dataset folder of a run folder: ``out / "tags"``."""
    return Path(out) / "tags"


# -- the worker ------------------------------------------------------------------------------
_RESOLVED: dict[str, str] = {}


def _resolved_backend(requested: str) -> Literal["auto", "gl", "raycast"]:
    """The backend ``requested`` resolved to earlier in this process. A second failed attempt
    to create an OpenGL context in one process aborts it (seen with MuJoCo 4.0.1 without EGL),
    so "auto" tries GL once per process only."""
    resolved = _RESOLVED.get(requested, requested)
    if resolved not in ("auto", "gl", "raycast"):
        raise TAGDatasetError(f"camera backend must be 'auto', 'gl' or 'raycast', got {resolved!r}")
    return cast(Literal["auto", "gl", "raycast"], resolved)


class _Worker:
    """The simulator objects of one process, built once and reused for every shard."""

    def __init__(self, config: CollectConfig) -> None:
        from domains.hooks.grasping.stability import StabilityTest
        from domains.hooks.sim.camera import DepthCamera
        from domains.hooks.sim.gripper import Gripper
        from domains.hooks.sim.scene import HookScene

        self.config = config
        self.scene = HookScene.build(config.task, config.physics, config.scene)
        self.gripper = Gripper(self.scene.model, self.scene.data)
        self.camera = DepthCamera(self.scene, "top", backend=_resolved_backend(config.camera_backend))
        _RESOLVED[config.camera_backend] = self.camera.backend
        self.generator = make_generator(config)
        self.test = StabilityTest(self.scene, self.gripper, config.stability)
        self.state_size = int(self.scene.get_state().shape[0])

    def run_scene(self, scene_id: int) -> tuple[list[dict[str, Any]], list[np.ndarray], dict[str, Any]]:
        from domains.hooks.sim.tangles import make_tangle

        cfg = self.config
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, scene_id]))
        tangle = make_tangle(self.scene, rng, cfg.tangle)
        cloud = self.camera.point_cloud(frame="camera")
        pose = self.camera.world_from_camera()
        grasps = self.generator.generate(cloud.points, pose, k=cfg.grasps_per_scene, rng=rng)
        rows, states, steps = [], [], 0
        failed = {"grasp": 0, "lift": 0, "motion": 0}
        for rank in range(len(grasps)):
            res = self.test.run(tangle.state, grasps.position_world[rank], grasps.rotation_world[rank],
                                float(grasps.width[rank]))
            steps += res.physics_steps
            if res.stage in failed:
                failed[res.stage] += 1
            if not res.stable or res.post_grasp_state is None or res.hook is None:
                continue
            rows.append({
                "scene_id": scene_id, "rank": rank, "hook": res.hook,
                "position_camera": grasps.position_camera[rank],
                "rotation_camera": grasps.rotation_camera[rank],
                "position_world": grasps.position_world[rank],
                "rotation_world": grasps.rotation_world[rank],
                "width": grasps.width[rank], "score": grasps.score[rank],
                "features": grasps.features[rank], "physics_steps": res.physics_steps,
            })
            states.append(res.post_grasp_state)
        scene = {"scene_id": scene_id, "n_candidates": len(grasps), "n_stable": len(rows),
                 "n_failed_grasp": failed["grasp"], "n_failed_lift": failed["lift"],
                 "n_failed_motion": failed["motion"], "physics_steps": steps, "state": tangle.state}
        return rows, states, scene

    def run_shard(self, index: int) -> ShardData:
        cfg = self.config
        start, stop = index * cfg.scenes_per_shard, (index + 1) * cfg.scenes_per_shard
        rows: list[dict[str, Any]] = []
        states: list[np.ndarray] = []
        scenes: list[dict[str, Any]] = []
        for scene_id in range(start, stop):
            r, s, sc = self.run_scene(scene_id)
            rows += r
            states += s
            scenes.append(sc)
        rspec = row_columns(self.generator.feature_dim)
        sspec = scene_columns(self.state_size)

        def stack(items: list[dict[str, Any]], spec: dict[str, Any]) -> dict[str, np.ndarray]:
            return {name: np.array([it[name] for it in items], dtype=dtype).reshape(len(items), *shape)
                    for name, (dtype, shape) in spec.items()}

        state_arr = np.array(states, dtype=np.float64).reshape(len(states), self.state_size)
        return ShardData(index, start, stop, stack(rows, rspec), stack(scenes, sspec), state_arr)


@dataclass(frozen=True)
class CollectTask:
    """The collection's :class:`~affordance.execution.WorkerTask`: ``setup`` builds the
    simulator objects of ``config_json`` (a CollectConfig as JSON) once per worker;
    ``run(worker, index)`` computes shard ``index`` and returns it with the seconds it took."""

    config_json: str

    def setup(self) -> _Worker:
        return _Worker(CollectConfig.model_validate_json(self.config_json))

    def run(self, worker: _Worker, index: int) -> tuple[ShardData, float]:
        t0 = time.perf_counter()
        shard = worker.run_shard(index)
        return shard, time.perf_counter() - t0


# -- the job ---------------------------------------------------------------------------------
def _manifest_for(config: CollectConfig, state_size: int, generator: TAGGenerator) -> TAGManifest:
    import mujoco

    return TAGManifest(
        task=config.task, seed=config.seed, generator=generator.name,
        generator_config=_generator_config(generator), feature_dim=generator.feature_dim,
        state_size=state_size, mujoco_version=mujoco.__version__,
        scenes_per_shard=config.scenes_per_shard, grasps_per_scene=config.grasps_per_scene,
        split=config.split, collect_config=config.model_dump(mode="json"),
    )


def _state_size(config: CollectConfig) -> int:
    """Size of this configuration's ``mjSTATE_INTEGRATION`` state, without running physics."""
    from domains.hooks.sim.scene import HookScene

    return int(HookScene.build(config.task, config.physics, config.scene).get_state().shape[0])


def _open_or_create(path: Path, config: CollectConfig) -> TAGDataset:
    manifest = _manifest_for(config, _state_size(config), make_generator(config))
    if not (path / "manifest.json").exists():
        return TAGDataset.create(path, manifest)
    ds = TAGDataset.open(path)
    want, have = manifest.identity(), ds.manifest.identity()
    if want != have:
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        hint = ""
        if "feature_dim" in diff and _same_but_features(want, have):
            hint = ("; only the TAG features differ (datasets recorded before the context map have 256): "
                    "`gam features --run RUN --out NEW` recomputes them into a new folder without new grasps")
        raise TAGDatasetError(
            f"{path} was collected with a different configuration (fields differ: {diff}); "
            f"use another --out folder or the same options as before{hint}"
        )
    for tmp in path.glob(".shard-*.tmp"):  # an interrupted write: never listed, safe to delete
        tmp.unlink()
    for tmp in path.glob(".manifest.json.*.tmp"):
        tmp.unlink()
    return ds


def _drop_damaged_shards(ds: TAGDataset) -> list[int]:
    """Check every listed shard's files (sizes, SHA-256) and drop the damaged ones from the
    dataset with a :class:`~affordance.store.DamagedChunkWarning`, so that they are collected
    again (shard ``b`` depends on the configuration and ``b`` only). Returns their indices."""
    bad: list[int] = []
    for index in ds.shard_indices:
        try:
            ds.check_shard_files(index)
        except TAGIntegrityError as err:
            warnings.warn(f"{ds.path}: {err}; the shard is collected again", DamagedChunkWarning, stacklevel=3)
            bad.append(index)
    if bad:
        if ds.manifest.complete:
            ds.set_status(complete=False, target_grasps=ds.manifest.target_grasps)
        ds.remove_shards(bad)
    return bad


def _same_but_features(want: dict[str, Any], have: dict[str, Any]) -> bool:
    """Whether two manifest identities differ in the generator's ``features`` alone."""
    def strip(identity: dict[str, Any]) -> dict[str, Any]:
        out = {k: v for k, v in identity.items() if k != "feature_dim"}
        out["generator_config"] = {k: v for k, v in identity.get("generator_config", {}).items() if k != "features"}
        collect_cfg = dict(identity.get("collect_config", {}))
        collect_cfg["generator"] = {k: v for k, v in collect_cfg.get("generator", {}).items() if k != "features"}
        out["collect_config"] = collect_cfg
        return out

    return strip(want) == strip(have)


def _prefix_end(ds: TAGDataset, target: int) -> int | None:
    """The smallest B with blocks 0..B-1 all present and holding >= target rows, or None."""
    rows = {s.index: s.rows for s in ds.manifest.shards}
    total, b = 0, 0
    while b in rows:
        total += rows[b]
        b += 1
        if total >= target:
            return b
    return 0 if target <= 0 else None


def collect(
    config: CollectConfig,
    out: str | Path,
    target: int,
    *,
    workers: int | ExecutorOptions = 1,
    progress: bool = True,
    max_shards: int | None = None,
) -> CollectSummary:
    """Collect at least ``target`` stable TAGs into ``dataset_path(out)`` (resumable).

    ``workers`` (a count of local processes, or :class:`~affordance.execution.ExecutorOptions`
    for Ray) compute whole shards through :mod:`affordance.execution`; 1 runs in this process.
    ``max_shards`` (default: ``max(16, 4 ceil(target / scenes_per_shard))``, i.e. at least one
    stable TAG per four scenes) bounds the block ids tried; reaching it raises TAGDatasetError.
    """
    if target < 0:
        raise TAGDatasetError(f"target must be >= 0 stable TAGs, got {target}")
    options = executor_for(workers)
    path = dataset_path(out)
    ds = _open_or_create(path, config)
    limit = max_shards if max_shards is not None else max(16, 4 * math.ceil(target / config.scenes_per_shard))
    config_json = config.model_dump_json()
    t0 = time.perf_counter()
    new_shards = new_rows = candidates = steps = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=target, unit="TAG", desc=f"collect {config.task}", dynamic_ncols=True,
                   initial=min(target, len(ds)))

    def record(shard: ShardData) -> None:
        nonlocal new_shards, new_rows, candidates, steps
        rec = ds.write_shard(shard)
        new_shards += 1
        new_rows += rec.rows
        candidates += rec.candidates
        steps += rec.physics_steps
        if bar is not None:
            bar.update(max(0, min(rec.rows, target - bar.n)))
            rate = candidates / max(time.perf_counter() - t0, 1e-9)
            bar.set_postfix(shards=len(ds.manifest.shards), cand_s=f"{rate:.1f}",
                            steps_cand=f"{steps / max(candidates, 1):.0f}")

    m = ds.manifest
    already = m.complete and m.target_grasps is not None and m.target_grasps >= target
    if not already:
        _drop_damaged_shards(ds)
    with contextlib.ExitStack() as stack:
        if bar is not None:
            stack.callback(bar.close)
        if not already and _prefix_end(ds, target) is None:
            if m.complete:  # growing a finished dataset: until the new target is met it is not complete
                ds.set_status(complete=False, target_grasps=target)
            _run_blocks(ds, config_json, target, options, limit, record)
        end = _prefix_end(ds, target)
        if end is None:
            raise TAGDatasetError(
                f"only {len(ds)} stable TAGs in {limit} shards of {config.scenes_per_shard} scenes "
                f"(target {target}); raise max_shards or check the configuration"
            )
        if not already:  # a complete dataset for a larger target is kept whole
            extra = [i for i in ds.shard_indices if i >= end]
            if extra:
                ds.remove_shards(extra)
            ds.set_status(complete=True, target_grasps=target)
    return CollectSummary(
        path=path, rows=len(ds), shards=len(ds.manifest.shards), new_shards=new_shards,
        new_rows=new_rows, candidates=candidates, physics_steps=steps,
        seconds=time.perf_counter() - t0, complete=True,
    )


def _run_blocks(
    ds: TAGDataset,
    config_json: str,
    target: int,
    options: ExecutorOptions,
    limit: int,
    record: Callable[[ShardData], None],
) -> None:
    """Compute missing blocks (ascending, one per idle worker) until blocks ``0 .. B-1`` hold
    ``target`` rows; each shard is written as it arrives, so a kill loses no finished shard.
    Shards past the prefix still running then are dropped (their workers are stopped)."""
    done = set(ds.shard_indices)
    if _prefix_end(ds, target) is not None:
        return
    with WorkerPool(CollectTask(config_json), options) as pool:
        results = pool.imap(b for b in range(limit) if b not in done)
        for _, (shard, _seconds) in results:
            record(shard)
            if _prefix_end(ds, target) is not None:
                break
        results.close()
