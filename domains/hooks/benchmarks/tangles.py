"""``gam bench tangles``: quality and cost of tangled starts, and the physics rate.

For each task, ``--seeds`` tangles (seed s -> ``make_tangle(scene, default_rng(s))``) and
their entanglement (:func:`entanglement`: each hook lifted alone 0.1 m in 0.5 s):

* ``ent``: mean fraction of hooks whose lift raises another hook's centre > 2 cm (+- standard
  error over seeds); ``strict``: only hooks left hanging from the lifted one;
* ``attempts`` per accepted tangle; settled hook-hook penetration (max, 95th percentile);
  drop penetration (mean of per-tangle maxima, overall max); settle time (simulated);
  wall time per tangle and per entanglement measurement.

Then physics steps/s for 3C with MuJoCo sleeping on and off, (a) during a drop and settle
from a separated start and (b) on five settled tangles, 1 s after restoring each. Single process; timing depends on
the machine's load, so compare numbers within one run. Asserts nothing.
"""

from __future__ import annotations

import argparse
import collections
import json
import time
from typing import TypedDict

import numpy as np

from domains.hooks.sim.config import PhysicsConfig
from domains.hooks.sim.geometry import TASKS
from domains.hooks.sim.scene import HookScene
from domains.hooks.sim.tangles import TangleConfig, entanglement, make_tangle


class TangleFigures(TypedDict):
    """One task's row of ``gam bench tangles`` (the keys of its JSON ``tangles`` entries)."""

    task: str
    seeds: int
    ent: float
    ent_se: float
    strict: float
    strict_se: float
    attempts: float
    rejections: dict[str, int]
    pen_max_mm: float
    pen_p95_mm: float
    drop_mean_mm: float
    drop_max_mm: float
    settle_s: float
    tangle_ms: float
    entangle_ms: float


def bench_task(task: str, seeds: int, config: TangleConfig) -> TangleFigures:
    scene = HookScene.build(task, with_gripper=False)
    ent: list[float] = []
    strict: list[float] = []
    attempts: list[float] = []
    pen: list[float] = []
    drop: list[float] = []
    settle: list[float] = []
    wall: list[float] = []
    ent_wall: list[float] = []
    rejections: collections.Counter[int] = collections.Counter()
    for seed in range(seeds):
        result = make_tangle(scene, np.random.default_rng(seed), config)
        start = time.perf_counter()
        e = entanglement(scene, result.state)
        ent_wall.append(time.perf_counter() - start)
        ent.append(e.fraction)
        strict.append(e.strict_fraction)
        attempts.append(result.attempts)
        pen.append(result.max_penetration)
        drop.append(result.max_drop_penetration)
        settle.append(result.settle_time)
        wall.append(result.wall_time)
        rejections.update(result.rejections)

    def se(x: list[float]) -> float:
        return float(np.std(x, ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")

    return {
        "task": task, "seeds": seeds,
        "ent": float(np.mean(ent)), "ent_se": se(ent),
        "strict": float(np.mean(strict)), "strict_se": se(strict),
        "attempts": float(np.mean(attempts)),
        "rejections": {str(k): v for k, v in sorted(rejections.items())},
        "pen_max_mm": 1e3 * float(np.max(pen)), "pen_p95_mm": 1e3 * float(np.quantile(pen, 0.95)),
        "drop_mean_mm": 1e3 * float(np.mean(drop)), "drop_max_mm": 1e3 * float(np.max(drop)),
        "settle_s": float(np.mean(settle)),
        "tangle_ms": 1e3 * float(np.mean(wall)), "entangle_ms": 1e3 * float(np.mean(ent_wall)),
    }


def physics_rate(steps: int, piles: int = 5) -> list[tuple[str, float, float]]:
    """steps/s for 3C: (phase, sleep on, sleep off)."""
    maker = HookScene.build("3C", with_gripper=False)
    states = [make_tangle(maker, np.random.default_rng(seed)).state for seed in range(piles)]
    results: dict[tuple[str, bool], float] = {}
    for sleep in (True, False):
        scene = HookScene.build("3C", PhysicsConfig(sleep=sleep), with_gripper=False)
        rng = np.random.default_rng(0)
        # (a) drop from a separated stack: hooks fall, collide and come to rest
        pos = np.array([[0.0, 0.0, 0.03], [0.01, 0.0, 0.08], [0.0, 0.01, 0.13]])
        scene.set_hook_poses(pos, rng.normal(size=(3, 4)))
        start = time.perf_counter()
        scene.step(steps)
        results[("drop + settle", sleep)] = steps / (time.perf_counter() - start)
        # (b) settled tangles at rest (restoring wakes every hook; 1 s to fall asleep again)
        elapsed = 0.0
        for state in states:
            scene.set_state(state)
            scene.step(500)
            start = time.perf_counter()
            scene.step(steps // piles)
            elapsed += time.perf_counter() - start
        results[("settled piles at rest", sleep)] = piles * (steps // piles) / elapsed
    return [(phase, results[(phase, True)], results[(phase, False)])
            for phase in ("drop + settle", "settled piles at rest")]


def summary(smoke: bool) -> list[object]:
    """The suite's figures: 3C tangles (entanglement, cost) and MuJoCo sleeping's speed-up."""
    from domains.hooks.benchmarks import info

    r = bench_task("2C" if smoke else "3C", 1 if smoke else 3, TangleConfig())
    rates = physics_rate(200 if smoke else 1000)
    return [
        info("tangles", f"{r['task']} tangle, entangled fraction", r["ent"],
             note=f"{r['seeds']} seeds, {r['tangle_ms']:.0f} ms per tangle"),
        *(info("tangles", f"sleep on / off, {phase}", on / off, "x") for phase, on, off in rates),
    ]


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gam bench tangles", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=20,
                        help="tangles per task (default 20; 0 measures the physics rate only)")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--physics-steps", type=int, default=2000,
                        help="steps per physics-rate measurement (0 skips it)")
    parser.add_argument("--json", default=None, help="also write the figures to this JSON file")
    parser.add_argument("--smoke", action="store_true", help="a tiny run (task 2C, 1 seed, 200 steps)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.seeds, args.tasks, args.physics_steps = 1, ["2C"], 200
    config = TangleConfig()
    print(f"tangled starts: {args.seeds} seeds per task, config {config.model_dump_json()}")
    header = (f"{'task':5} {'ent':>13} {'strict':>13} {'attempts':>8} {'pen max/p95 mm':>15} "
              f"{'drop mean/max mm':>17} {'settle s':>8} {'tangle ms':>9} {'entangle ms':>11}  rejected")
    print(header)
    rows: list[TangleFigures] = []
    for task in args.tasks if args.seeds > 0 else []:
        r = bench_task(task, args.seeds, config)
        rows.append(r)
        print(f"{task:5} {r['ent']:.3f} ± {r['ent_se']:.3f} {r['strict']:.3f} ± {r['strict_se']:.3f} "
              f"{r['attempts']:8.2f} {r['pen_max_mm']:7.3f}/{r['pen_p95_mm']:.3f} "
              f"{r['drop_mean_mm']:8.3f}/{r['drop_max_mm']:.3f} {r['settle_s']:8.2f} "
              f"{r['tangle_ms']:9.1f} {r['entangle_ms']:11.1f}  {r['rejections']}", flush=True)
    physics = []
    if args.physics_steps > 0:
        print(f"\nphysics rate, 3C, {args.physics_steps} steps each, one core (steps/s)")
        print(f"{'phase':22} {'sleep on':>10} {'sleep off':>10} {'ratio':>6}")
        for phase, on, off in physics_rate(args.physics_steps):
            physics.append({"phase": phase, "sleep_on": on, "sleep_off": off})
            print(f"{phase:22} {on:10.0f} {off:10.0f} {on / off:6.2f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"tangles": rows, "physics": physics, "config": config.model_dump()}, f, indent=1)
    return 0
