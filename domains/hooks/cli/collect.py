"""``gam collect``: record stable task-agnostic grasps (TAGs) of a task into a run folder.

    gam collect --task 3C --grasps 2000 --workers 2 --out runs/NAME [--seed S] [--backend ray [--address A]]

Writes ``runs/NAME/tags/`` (see :mod:`domains.hooks.grasping.dataset`). Resumable: rerun the
same command after an interruption and it continues where it stopped.
"""

from __future__ import annotations

import argparse
import sys


def run(args: argparse.Namespace) -> int:
    from affordance.errors import AffordanceError
    from domains.hooks.sim.errors import HookDomainError

    try:
        return _collect(args)
    except (HookDomainError, AffordanceError) as err:
        print(f"gam collect: {err}", file=sys.stderr)
        return 2


def _collect(args: argparse.Namespace) -> int:
    from domains.hooks.grasping.collect import CollectConfig, collect
    from domains.hooks.grasping.split import SplitConfig
    from domains.hooks.parallel import executor_options

    split = SplitConfig(train=args.train, validation=args.validation,
                        test=round(1.0 - args.train - args.validation, 12), seed=args.split_seed)
    config = CollectConfig(task=args.task, seed=args.seed, scenes_per_shard=args.scenes_per_shard,
                           grasps_per_scene=args.grasps_per_scene, camera_backend=args.camera_backend,
                           generator_factory=args.generator, split=split)
    summary = collect(config, args.out, args.grasps, workers=executor_options(args),
                      progress=not args.no_progress, max_shards=args.max_shards)
    rate = summary.candidates / summary.seconds if summary.seconds > 0 else 0.0
    print(f"{summary.path}: {summary.rows} stable TAGs in {summary.shards} shards "
          f"({summary.new_shards} new, {summary.new_rows} new TAGs, {summary.candidates} candidates "
          f"tested, {rate:.1f} candidates/s, "
          f"{summary.physics_steps / max(summary.candidates, 1):.0f} physics steps per candidate)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from domains.hooks.parallel import add_executor_arguments

    p = sub.add_parser("collect", help="record stable TAGs (grasp pose, latent, simulator state)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, help="2C, 3C, 4C, 3C+ or 3S")
    p.add_argument("--grasps", type=int, required=True,
                   help="stop once at least this many stable TAGs are recorded (whole shards)")
    p.add_argument("--out", required=True, help="run folder; the dataset goes to OUT/tags")
    add_executor_arguments(p)  # --workers, --backend, --address
    p.add_argument("--seed", type=int, default=0, help="scene i uses SeedSequence([seed, i])")
    p.add_argument("--scenes-per-shard", type=int, default=8)
    p.add_argument("--grasps-per-scene", type=int, default=10, help="generator's top-k per scene")
    p.add_argument("--train", type=float, default=0.8, help="fraction of scenes for training")
    p.add_argument("--validation", type=float, default=0.1, help="fraction of scenes for validation")
    p.add_argument("--split-seed", type=int, default=0)
    p.add_argument("--camera-backend", default="raycast", choices=("auto", "gl", "raycast"),
                   help="depth rendering (default raycast: no OpenGL needed, identical everywhere)")
    p.add_argument("--generator", default="domains.hooks.grasping.antipodal:AntipodalGenerator",
                   metavar="MODULE:CALLABLE",
                   help="TAG generator factory (importable by the workers); default: antipodal")
    p.add_argument("--max-shards", type=int, default=None, help="give up after this many blocks")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
