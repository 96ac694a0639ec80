"""``gam bench collect``: throughput of TAG collection.

Prints, for one task: time per stage of one scene (tangle, depth + cloud, generator, stability
test per candidate); then a collection of ``--grasps`` stable TAGs with 1 worker and again with
2 workers (fresh folders): candidates/s, stable TAGs/s, stable TAGs per core-second (process
CPU time, children included), physics steps per candidate, bytes per stored TAG, and the
2-worker / 1-worker speed-up. Wall-clock rates include the workers' start-up (spawn + imports).
Measures and prints; asserts nothing.

    gam bench collect [--task 3C] [--grasps 40] [--scenes-per-shard 2] [--scenes 3]

``--pass-rates N`` instead measures, for each of the five tasks, the first N scenes of seed 0:
the share of candidates passing the stability test and where the others failed.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

_SPIN = "import time\nt = time.perf_counter()\nx = 0\nfor i in range(5_000_000):\n    x += i\nprint(time.perf_counter() - t)"


def _spin_ratio() -> float:
    """Throughput of two concurrent CPU-bound processes relative to one."""
    import subprocess
    import sys

    def run(n: int) -> float:
        procs = [subprocess.Popen([sys.executable, "-c", _SPIN], stdout=subprocess.PIPE, text=True)
                 for _ in range(n)]
        return max(float(p.communicate()[0]) for p in procs)

    return 2.0 * run(1) / run(2)


def _cpu_seconds() -> float:
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _stages(task: str, n_scenes: int, backend: str) -> dict[str, float]:
    from domains.hooks.grasping.antipodal import AntipodalGenerator
    from domains.hooks.grasping.stability import StabilityTest
    from domains.hooks.sim.camera import DepthCamera
    from domains.hooks.sim.gripper import Gripper
    from domains.hooks.sim.scene import HookScene
    from domains.hooks.sim.tangles import make_tangle

    scene = HookScene.build(task)
    gripper = Gripper(scene.model, scene.data)
    cam = DepthCamera(scene, "top", backend=backend)  # type: ignore[arg-type]  # argparse choices
    gen = AntipodalGenerator()
    test = StabilityTest(scene, gripper)
    t = {"tangle": 0.0, "cloud": 0.0, "generate": 0.0, "test": 0.0}
    candidates = stable = steps = 0
    for i in range(n_scenes):
        rng = np.random.default_rng(np.random.SeedSequence([0, i]))
        t0 = time.perf_counter()
        tangle = make_tangle(scene, rng)
        t1 = time.perf_counter()
        cloud = cam.point_cloud(frame="camera")
        pose = cam.world_from_camera()
        t2 = time.perf_counter()
        grasps = gen.generate(cloud.points, pose, k=10, rng=rng)
        t3 = time.perf_counter()
        for k in range(len(grasps)):
            r = test.run(tangle.state, grasps.position_world[k], grasps.rotation_world[k], grasps.width[k])
            candidates += 1
            stable += r.stable
            steps += r.physics_steps
        t4 = time.perf_counter()
        for key, dt in zip(t, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            t[key] += dt
    print(f"stages ({task}, {n_scenes} scenes, camera backend {cam.backend}):")
    print(f"  tangle   {1e3 * t['tangle'] / n_scenes:8.1f} ms/scene")
    print(f"  cloud    {1e3 * t['cloud'] / n_scenes:8.1f} ms/scene")
    print(f"  generate {1e3 * t['generate'] / n_scenes:8.1f} ms/scene")
    print(f"  test     {1e3 * t['test'] / max(candidates, 1):8.1f} ms/candidate "
          f"({steps / max(candidates, 1):.0f} physics steps/candidate, "
          f"{steps / max(t['test'], 1e-9):.0f} steps/s, {stable}/{candidates} stable)")
    seconds = sum(t.values())
    return {"candidates_per_s": candidates / seconds, "stable_per_s": stable / seconds,
            "steps_per_candidate": steps / max(candidates, 1), "stable_fraction": stable / max(candidates, 1),
            "test_share": t["test"] / seconds}


def _run(task: str, grasps: int, workers: int, sps: int, backend: str, root: Path) -> dict[str, float]:
    from domains.hooks.grasping.collect import CollectConfig, collect

    cfg = CollectConfig(task=task, scenes_per_shard=sps, camera_backend=backend)
    cpu0, t0 = _cpu_seconds(), time.perf_counter()
    s = collect(cfg, root / f"w{workers}", grasps, workers=workers, progress=False)
    wall, cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
    from domains.hooks.grasping.dataset import TAGDataset

    ds = TAGDataset.open(s.path)
    return {
        "wall": wall, "cpu": cpu, "rows": s.rows, "candidates": s.candidates,
        "steps": s.physics_steps, "bytes": ds.bytes_on_disk(),
    }


def steady(task: str, sps: int, backend: str, options: Any, n_blocks: int) -> float:
    """Candidates/s of ``n_blocks`` shards on warmed-up workers (:mod:`affordance.execution`
    with ``options``: start-up and each worker's first shard excluded)."""
    from affordance.execution import WorkerPool
    from domains.hooks.grasping.collect import CollectConfig, CollectTask

    cfg = CollectConfig(task=task, scenes_per_shard=sps, camera_backend=backend).model_dump_json()
    with WorkerPool(CollectTask(cfg), options) as pool:
        workers = options.workers
        list(pool.imap(range(10_000, 10_000 + workers)))  # one shard each (round-robin hand-out)
        t0 = time.perf_counter()
        shards = [r for _, r in pool.imap(range(n_blocks))]
        wall = time.perf_counter() - t0
    return sum(int(s.scenes["n_candidates"].sum()) for s, _ in shards) / wall


def pass_rates(n_scenes: int, workers: int, backend: str) -> None:
    """Stability-test outcomes of the first ``n_scenes`` scenes of every task."""
    from affordance.execution import ExecutorOptions, imap
    from domains.hooks.grasping.collect import CollectConfig, CollectTask
    from domains.hooks.sim.geometry import TASKS

    tasks = list(TASKS)
    shards = []
    for t in tasks:  # one task per map: a worker is built for one configuration
        cfg = CollectConfig(task=t, scenes_per_shard=1, camera_backend=backend).model_dump_json()
        got = dict(imap(CollectTask(cfg), range(n_scenes), ExecutorOptions(workers=workers)))
        shards.append([got[i] for i in range(n_scenes)])
    results = []
    for per_scene in shards:
        r = {k: float(sum(s.scenes[k].sum() for s, _ in per_scene))
             for k in ("n_candidates", "n_stable", "n_failed_grasp", "n_failed_lift", "n_failed_motion",
                       "physics_steps")}
        r["scenes_with_stable"] = float(sum(int(s.scenes["n_stable"][0] > 0) for s, _ in per_scene))
        r["seconds"] = sum(sec for _, sec in per_scene)
        results.append(r)
    print(f"stability test, first {n_scenes} scenes of seed 0 per task (top-10 grasps per scene):")
    print(f"{'task':>5} {'cand':>5} {'cand/scene':>10} {'stable':>7} {'fail grasp':>10} {'fail lift':>9} "
          f"{'fail motion':>11} {'scenes w/ TAG':>13} {'steps/cand':>10} {'s/scene':>8}")
    for task, r in zip(tasks, results, strict=True):
        c = max(r["n_candidates"], 1.0)
        print(f"{task:>5} {r['n_candidates']:5.0f} {r['n_candidates'] / n_scenes:10.1f} "
              f"{r['n_stable'] / c:7.1%} {r['n_failed_grasp'] / c:10.1%} {r['n_failed_lift'] / c:9.1%} "
              f"{r['n_failed_motion'] / c:11.1%} {r['scenes_with_stable'] / n_scenes:13.0%} "
              f"{r['physics_steps'] / c:10.0f} {r['seconds'] / n_scenes:8.2f}")


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="gam bench collect", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="3C")
    p.add_argument("--grasps", type=int, default=40)
    p.add_argument("--scenes-per-shard", type=int, default=2)
    p.add_argument("--scenes", type=int, default=3, help="scenes for the stage timings")
    p.add_argument("--camera-backend", default="raycast", choices=("auto", "gl", "raycast"))
    p.add_argument("--pass-rates", type=int, default=0, metavar="N",
                   help="measure the stability-test outcomes of N scenes per task instead")
    p.add_argument("--workers", type=int, default=2, help="processes for --pass-rates")
    p.add_argument("--smoke", action="store_true", help="a tiny run (task 2C, 2 TAGs, 1 scene per stage)")
    args = p.parse_args(argv)
    if args.smoke:
        args.task, args.grasps, args.scenes_per_shard, args.scenes = "2C", 2, 1, 1
    if args.pass_rates:
        pass_rates(args.pass_rates, args.workers, args.camera_backend)
        return 0
    _stages(args.task, args.scenes, args.camera_backend)
    with tempfile.TemporaryDirectory() as tmp:
        res = {w: _run(args.task, args.grasps, w, args.scenes_per_shard, args.camera_backend, Path(tmp))
               for w in ((1,) if args.smoke else (1, 2))}
    print(f"\ncollection of >= {args.grasps} stable TAGs ({args.task}):")
    print(f"{'workers':>8} {'wall s':>8} {'cand/s':>8} {'TAG/s':>8} {'TAG/core-s':>11} "
          f"{'steps/cand':>11} {'bytes/TAG':>10}")
    for w, r in res.items():
        print(f"{w:>8} {r['wall']:8.1f} {r['candidates'] / r['wall']:8.2f} {r['rows'] / r['wall']:8.2f} "
              f"{r['rows'] / max(r['cpu'], 1e-9):11.2f} {r['steps'] / max(r['candidates'], 1):11.0f} "
              f"{r['bytes'] / max(r['rows'], 1):10.0f}")
    if 2 in res:
        speedup = (res[2]["candidates"] / res[2]["wall"]) / (res[1]["candidates"] / res[1]["wall"])
        print(f"2-worker / 1-worker candidates/s, whole job: {speedup:.2f}x (wall time includes spawning "
              "the workers and the shard past the target that was running when it was reached)")
    from affordance.execution import ExecutorOptions

    n_blocks = 1 if args.smoke else 4
    steady_rate = {w: steady(args.task, args.scenes_per_shard, args.camera_backend, ExecutorOptions(workers=w),
                             n_blocks) for w in (1, 2)}
    print(f"steady state (warmed-up workers, {n_blocks} shards): 1 worker {steady_rate[1]:.2f} cand/s, "
          f"2 workers {steady_rate[2]:.2f} cand/s: {steady_rate[2] / steady_rate[1]:.2f}x (target >= 1.8x)")
    if not args.smoke:
        print(f"free parallelism now: two CPU-bound processes run {_spin_ratio():.2f}x as fast as one "
              "(other jobs share this machine's cores)")
    return 0


def summary(smoke: bool) -> list[Any]:
    """The suite's figures: one process's collection rate by stage (2 workers vs 1 and Ray vs
    the local pool are ``gam bench scale``'s)."""
    from domains.hooks.benchmarks import info

    r = _stages("2C" if smoke else "3C", 1 if smoke else 3, "raycast")
    return [
        info("collect", "candidates tested per second, one process", r["candidates_per_s"], "1/s",
             note=f"{r['steps_per_candidate']:.0f} physics steps/candidate, "
                  f"{r['stable_fraction']:.0%} stable, stability test {r['test_share']:.0%} of the time"),
        info("collect", "stable TAGs per core-second", r["stable_per_s"], "1/s"),
    ]
