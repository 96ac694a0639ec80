"""``gam render``: pictures of a tangled start (side view, top view, top depth image).

``gam render --task 3C --seed 0 --out DIR`` writes ``DIR/tangle_3C_seed0_{side,top,depth}.png``.
"""

from __future__ import annotations

import argparse


def run(args: argparse.Namespace) -> int:
    if args.episode:
        from domains.hooks.rl.episode_pictures import render_episode

        actions = args.actions.split(",") if args.actions else None
        strip = render_episode(args.task, args.seed, args.episode, actions=actions,
                               action_space=args.action_space, width=args.width, height=args.height)
        print(f"{strip.path}: actions {','.join(strip.actions)}, success {strip.success}, "
              f"dropped {strip.dropped}, out of workspace {strip.out_of_workspace}, "
              f"reward {strip.total_reward:+.3f}, NGOM {strip.ngom_translation:.4f} m")
        return 0
    from domains.hooks.sim.pictures import render_tangle

    paths = render_tangle(args.task, args.seed, args.out, width=args.width, height=args.height,
                          composite=args.composite)
    for path in paths:
        print(path)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from domains.hooks.cli._options import nonnegative_int, positive_int
    from domains.hooks.rl.registration import TASK_IDS

    p = sub.add_parser("render", help="save pictures of a tangled start",
                       description="Generate a tangled start and save side/top/depth PNGs.")
    p.add_argument("--task", default="3C", choices=TASK_IDS, help="task (default 3C)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="tangle seed (default 0)")
    p.add_argument("--out", default=".", help="output folder (default: current folder)")
    p.add_argument("--width", type=positive_int, default=320, help="picture width in pixels")
    p.add_argument("--height", type=positive_int, default=240, help="picture height in pixels")
    p.add_argument("--composite", default=None, help="also write the three views side by side here")
    p.add_argument("--episode", default=None, metavar="PNG",
                   help="instead: run one episode (scripted grasp, then actions) and save a strip here")
    p.add_argument("--actions", default=None, help="with --episode: action names, e.g. +z,+rx,-y")
    p.add_argument("--action-space", default="CM", choices=("CM", "HM"), help="with --episode")
    p.set_defaults(func=run)
