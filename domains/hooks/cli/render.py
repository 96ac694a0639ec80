"""``gam render``: pictures of a tangled start (side view, top view, top depth image).

``gam render --task 3C --seed 0 --out DIR`` writes ``DIR/tangle_3C_seed0_{side,top,depth}.png``.
"""

from __future__ import annotations

import argparse


def run(args: argparse.Namespace) -> int:
    from domains.hooks.sim.pictures import render_tangle

    paths = render_tangle(args.task, args.seed, args.out, width=args.width, height=args.height,
                          composite=args.composite)
    for path in paths:
        print(path)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from domains.hooks.rl.registration import TASK_IDS

    p = sub.add_parser("render", help="save pictures of a tangled start",
                       description="Generate a tangled start and save side/top/depth PNGs.")
    p.add_argument("--task", default="3C", choices=TASK_IDS, help="task (default 3C)")
    p.add_argument("--seed", type=int, default=0, help="tangle seed (default 0)")
    p.add_argument("--out", default=".", help="output folder (default: current folder)")
    p.add_argument("--width", type=int, default=320, help="picture width in pixels")
    p.add_argument("--height", type=int, default=240, help="picture height in pixels")
    p.add_argument("--composite", default=None, help="also write the three views side by side here")
    p.set_defaults(func=run)
