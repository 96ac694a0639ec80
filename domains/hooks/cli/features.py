"""``gam features``: recompute a run folder's TAG features under another height-map configuration.

    gam features --run runs/OLD --out runs/NEW [--context-cells 16 --context-extent 0.24 ...]

Writes ``runs/NEW/tags`` (the same TAGs, states and splits with new features), ``runs/NEW/labels``
(the same outcomes, inputs rebuilt: no rollout is repeated), and copies ``agents/`` and
``config.json``. Each flag left out takes the TAG generator's default (a 16 x 16 local map over
0.096 m and a 16 x 16 context over 0.24 m); ``--context-cells 0`` gives the local map alone, as
datasets recorded before the context had. Resumable: rerun the same command after a kill.
"""

from __future__ import annotations

import argparse
import os

_FIELDS = ("cells", "extent", "context_cells", "context_extent", "clip_low", "clip_high")


def run(args: argparse.Namespace) -> int:
    from domains.hooks.cli._options import hold_run_folder
    from domains.hooks.errors import InvalidConfigError
    from domains.hooks.experiments.refeaturize import refeaturize_run
    from domains.hooks.grasping.features import DEFAULT_FEATURES, HeightMapConfig

    given = {k: getattr(args, k) for k in _FIELDS if getattr(args, k) is not None}
    features = HeightMapConfig(**{**DEFAULT_FEATURES.model_dump(), **given})  # every bound checked
    if os.path.realpath(args.run) == os.path.realpath(args.out):
        raise InvalidConfigError(f"--out {args.out!r} is the folder --run reads; give a new run folder")
    with hold_run_folder(args.out, "features"):
        done = refeaturize_run(args.run, args.out, features, progress=not args.no_progress)
    print(f"{done.path}: {done.rows} TAGs with {done.feature_dim} features; labels converted: "
          f"{', '.join(done.labels) or 'none'}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from domains.hooks.cli._options import finite_float
    from domains.hooks.grasping.features import DEFAULT_FEATURES, HeightMapConfig

    p = sub.add_parser("features", help="recompute a run's TAG features (no grasp or rollout repeated)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="the run folder to read (its tags/ and labels/)")
    p.add_argument("--out", required=True, help="the new run folder")
    for name in _FIELDS:  # the defaults shown are the generator's (DEFAULT_FEATURES), not HeightMapConfig's
        info = HeightMapConfig.model_fields[name]
        kind = finite_float if info.annotation is float else info.annotation
        p.add_argument("--" + name.replace("_", "-"), dest=name, type=kind, default=None,
                       help=f"{info.description} (default {getattr(DEFAULT_FEATURES, name)})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
