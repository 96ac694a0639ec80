"""``gam study``: experiments beyond the pipeline, each writing into a run folder.

    gam study agents --run runs/NAME [--agents CM,HM] [--seeds 0,1,2] [--steps 20000] [--workers 2]

``agents``: SLM, RandomCM and the trained CM / HM agents (several training seeds; trained first
when missing, on the run's train scenes) executed on every held-out test TAG of ``runs/NAME/tags``;
writes ``runs/NAME/study-agents/`` (results.json, table.md, policies.png).
"""

from __future__ import annotations

import argparse
import os


def _agents(args: argparse.Namespace) -> int:
    from domains.hooks.experiments.agents_study import format_agents_table, study_agents
    from domains.hooks.rl.dqn import DQNConfig

    dqn = DQNConfig(total_steps=args.steps, n_envs=args.n_envs, epsilon_decay_steps=args.epsilon_decay_steps,
                    eval_interval=args.eval_interval, checkpoint_interval=2_000)
    workers = args.workers if args.workers is not None else len(os.sched_getaffinity(0))
    results = study_agents(args.run, agents=[a.strip().upper() for a in args.agents.split(",") if a.strip()],
                           seeds=[int(s) for s in args.seeds.split(",")], dqn=dqn, workers=workers,
                           progress=not args.no_progress)
    print(format_agents_table(results))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("study", help="experiments beyond the pipeline (agents on held-out test TAGs)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", choices=("agents",), help="which study")
    p.add_argument("--run", required=True, help="run folder with tags/ (from gam collect or gam run)")
    p.add_argument("--agents", default="CM,HM", help="trained agents to compare (default CM,HM)")
    p.add_argument("--seeds", default="0,1,2", help="training seeds (default 0,1,2)")
    p.add_argument("--steps", type=int, default=20_000, help="training steps of a missing agent (default 20000)")
    p.add_argument("--n-envs", type=int, default=2, help="environment workers while training (default 2)")
    p.add_argument("--epsilon-decay-steps", type=int, default=10_000, help="default 10000")
    p.add_argument("--eval-interval", type=int, default=5_000, help="default 5000")
    p.add_argument("--workers", type=int, default=None, help="rollout workers (default: the usable CPUs)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_agents)
