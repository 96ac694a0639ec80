"""``gam collect``: record stable task-agnostic grasps (TAGs) of a task into a run folder.

    gam collect --task 3C --grasps 2000 --workers 2 --out runs/NAME [--seed S] [--backend ray [--address A]]

Writes ``runs/NAME/tags/`` (see :mod:`domains.hooks.grasping.dataset`). Resumable: rerun the
same command after an interruption and it continues where it stopped.
"""

from __future__ import annotations

import argparse


def run(args: argparse.Namespace) -> int:
    from domains.hooks.cli._options import hold_run_folder
    from domains.hooks.grasping.collect import CollectConfig, collect
    from domains.hooks.grasping.collect_options import CollectOptions
    from domains.hooks.grasping.split import SplitConfig
    from domains.hooks.parallel import executor_options

    split = SplitConfig.leaving_test(args.train, args.validation, seed=args.split_seed)
    given = {k: getattr(args, k) for k in ("seed", "generator_factory") if getattr(args, k) is not None}
    config = CollectConfig(task=args.task, split=split, **given,
                           **{k: getattr(args, k) for k in CollectOptions.model_fields})
    workers = executor_options(args)
    with hold_run_folder(args.out, "collect"):  # every value checked above: now the folder is written
        summary = collect(config, args.out, args.grasps, workers=workers,
                          progress=not args.no_progress, max_shards=args.max_shards)
    rate = summary.candidates / summary.seconds if summary.seconds > 0 else 0.0
    print(f"{summary.path}: {summary.rows} stable TAGs in {summary.shards} shards "
          f"({summary.new_shards} new, {summary.new_rows} new TAGs, {summary.candidates} candidates "
          f"tested, {rate:.1f} candidates/s, "
          f"{summary.physics_steps / max(summary.candidates, 1):.0f} physics steps per candidate)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from domains.hooks.cli._options import add_field_flag, positive_int
    from domains.hooks.grasping.collect_options import CollectOptions
    from domains.hooks.grasping.split import SplitConfig
    from domains.hooks.parallel import add_executor_arguments

    p = sub.add_parser("collect", help="record stable TAGs (grasp pose, latent, simulator state)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, help="2C, 3C, 4C, 3C+ or 3S")
    p.add_argument("--grasps", type=positive_int, required=True,
                   help="stop once at least this many stable TAGs are recorded (whole shards)")
    p.add_argument("--out", required=True, help="run folder; the dataset goes to OUT/tags")
    add_executor_arguments(p)  # --workers, --backend, --address
    p.add_argument("--seed", type=int, default=None,
                   help="scene i uses SeedSequence([seed, i]) (default: CollectConfig's)")
    for name in CollectOptions.model_fields:
        add_field_flag(p, CollectOptions, name)
    add_field_flag(p, SplitConfig, "train")
    add_field_flag(p, SplitConfig, "validation", help_prefix="(test: the rest) ")
    add_field_flag(p, SplitConfig, "seed", flag="--split-seed", dest="split_seed")
    p.add_argument("--generator", dest="generator_factory", default=None, metavar="MODULE:CALLABLE",
                   help="TAG generator factory (importable by the workers); default: antipodal")
    p.add_argument("--max-shards", type=positive_int, default=None, help="give up after this many blocks")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
