"""``gam features``: recompute a run folder's TAG features under another height-map configuration.

    gam features --run runs/OLD --out runs/NEW [--context-cells 16 --context-extent 0.24 ...]

The same as ``gam study features`` (the study registered in
:data:`domains.hooks.experiments.studies.STUDIES`, its flags generated from
:class:`~domains.hooks.experiments.studies.FeaturesStudyConfig`). Writes ``runs/NEW/tags`` (the
same TAGs, states and splits with new features), ``runs/NEW/labels`` (the same outcomes, inputs
rebuilt: no rollout is repeated), and copies ``agents/`` and ``config.json``. Each flag left out
takes the TAG generator's default (a 16 x 16 local map over 0.096 m and a 16 x 16 context over
0.24 m); ``--context-cells 0`` gives the local map alone, as datasets recorded before the context
had. Resumable: rerun the same command after a kill.
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    from domains.hooks.cli.study import add_study_arguments
    from domains.hooks.experiments.studies import STUDIES

    p = sub.add_parser("features", help="recompute a run's TAG features (no grasp or rollout repeated)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_study_arguments(p, STUDIES["features"])
