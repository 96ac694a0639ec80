"""``gam study``: experiments beyond the pipeline, each writing into a run folder.

    gam study agents --run runs/NAME [--agents CM,HM] [--seeds 0,1,2] [--steps 20000] [--workers 2]
    gam study signal --run runs/NAME [--policies SLM,CM] [--tags 200] [--perturbations 6] [--workers 2]
    gam study scale --run runs/SCALE --agents-from runs/NAME [--policies SLM,CM] [--sizes 250,500,1000]
    gam study drops --run runs/NAME [--policies RandomCM] [--tags 200] [--workers 2]

``agents``: SLM, RandomCM and the trained CM / HM agents (several training seeds; trained first
when missing, on the run's train scenes) executed on every held-out test TAG of ``runs/NAME/tags``;
writes ``runs/NAME/study-agents/`` (results.json, table.md, policies.png).

``signal``: the ceilings on what a MAP can predict on a finished run (after ``gam run``):
repeatability (held-out TAGs rolled out again with the grasp perturbed by 1e-4 m / 1e-3 rad) and
a privileged MAP on simulator truth, beside the run's MAP variants
(:mod:`domains.hooks.experiments.signal`); writes ``runs/NAME/signal/`` (signal.json, signal.md).

``scale``: the MAP's test-scene AUC against the number of training TAGs, on a (larger) TAG
dataset ``runs/SCALE/tags`` (``gam collect --task 3C --grasps 5000 --out runs/SCALE``) labelled by
the agents and settings of a finished run (:mod:`domains.hooks.experiments.data_scale`); writes
``runs/SCALE/labels/`` and ``runs/SCALE/scale/`` (scale.json, scale.md, scale.png).

``drops``: why hooks are rarely dropped: one CM policy (RandomCM by default, or a trained agent
of the run) rolled out from held-out TAGs with the gripper's motion guard off, a weaker grip,
less pad friction (:mod:`domains.hooks.experiments.drop_fidelity`); writes ``runs/NAME/drops/``
(drops.json, drops.md, drops.png).
"""

from __future__ import annotations

import argparse
import os

from domains.hooks.cli._options import (
    comma_list,
    finite_float,
    hold_run_folder,
    nonnegative_int,
    positive_int,
)


def _agents(args: argparse.Namespace) -> int:
    from domains.hooks.experiments.agents_study import format_agents_table, study_agents
    from domains.hooks.rl.dqn import DQNConfig

    dqn = DQNConfig(total_steps=args.steps, n_envs=args.n_envs, epsilon_decay_steps=args.epsilon_decay_steps,
                    eval_interval=args.eval_interval, checkpoint_interval=2_000)
    workers = _workers(args)
    with hold_run_folder(args.run, "study agents"):
        results = study_agents(args.run, agents=[a.upper() for a in args.agents], seeds=args.seeds, dqn=dqn,
                               workers=workers, progress=not args.no_progress)
    print(format_agents_table(results))
    return 0


def _signal(args: argparse.Namespace) -> int:
    from domains.hooks.experiments.signal import format_signal, study_signal

    workers = _workers(args)
    with hold_run_folder(args.run, "study signal"):
        result = study_signal(args.run, policies=args.policies, n_tags=args.tags, k=args.perturbations,
                              sigma_position=args.sigma_position, sigma_rotation=args.sigma_rotation,
                              seed=args.seed, workers=workers, progress=not args.no_progress)
    print(format_signal(result))
    return 0


def _workers(args: argparse.Namespace) -> int:
    return args.workers if args.workers is not None else len(os.sched_getaffinity(0))


def _check_run_folder(args: argparse.Namespace) -> None:
    """``--run`` must be a run folder with TAGs (it is read before anything is written)."""
    from domains.hooks.errors import InvalidConfigError

    if not os.path.isdir(os.path.join(args.run, "tags")):
        raise InvalidConfigError(f"--run {args.run!r} is not a run folder with TAGs (no {args.run}/tags; "
                                 "make one with gam collect --out or gam run)")


def _scale(args: argparse.Namespace) -> int:
    from domains.hooks.errors import InvalidConfigError
    from domains.hooks.experiments.data_scale import format_scale, study_scale

    if args.agents_from is None or not os.path.isfile(os.path.join(args.agents_from, "config.json")):
        given = "" if args.agents_from is None else f", got {args.agents_from!r} (no config.json there)"
        raise InvalidConfigError(f"scale needs --agents-from runs/NAME (a finished run of the same task){given}")
    workers = _workers(args)
    policies = ["SLM", "CM"] if args.policies is None else args.policies
    with hold_run_folder(args.run, "study scale"):
        result = study_scale(args.run, args.agents_from, policies=policies, sizes=args.sizes, seed=args.seed,
                             conv=args.conv, intents=args.intents, discard_budgets=args.discard_budgets,
                             conv_max_steps=args.conv_max_steps, privileged=args.privileged,
                             repeatability_tags=args.repeatability, perturbations=args.perturbations,
                             workers=workers, progress=not args.no_progress)
    print(format_scale(result))
    return 0


def _drops(args: argparse.Namespace) -> int:
    from domains.hooks.errors import InvalidConfigError
    from domains.hooks.experiments.drop_fidelity import format_drops, study_drops

    workers = _workers(args)
    policies = ["RandomCM"] if args.policies is None else args.policies
    if len(policies) != 1:
        raise InvalidConfigError(f"drops studies one policy at a time, got --policies {','.join(policies)}")
    with hold_run_folder(args.run, "study drops"):
        result = study_drops(args.run, policy=policies[0], n_tags=args.tags, seed=args.seed, workers=workers,
                             progress=not args.no_progress)
    print(format_drops(result))
    return 0


def _study(args: argparse.Namespace) -> int:
    _check_run_folder(args)
    return {"agents": _agents, "signal": _signal, "scale": _scale, "drops": _drops}[args.study](args)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("study", help="experiments beyond the pipeline (agents on held-out test TAGs; "
                       "the affordance signal's ceilings)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", choices=("agents", "signal", "scale", "drops"), help="which study")
    p.add_argument("--run", required=True, help="run folder with tags/ (from gam collect or gam run)")
    p.add_argument("--agents", default="CM,HM", type=comma_list(), help="trained agents to compare (default CM,HM)")
    p.add_argument("--seeds", default="0,1,2", type=comma_list(int, minimum=0, what="seeds"), help="training seeds (default 0,1,2)")
    p.add_argument("--steps", type=positive_int, default=20_000, help="training steps of a missing agent (default 20000)")
    p.add_argument("--n-envs", type=positive_int, default=2, help="environment workers while training (default 2)")
    p.add_argument("--epsilon-decay-steps", type=positive_int, default=10_000, help="default 10000")
    p.add_argument("--eval-interval", type=positive_int, default=5_000, help="default 5000")
    p.add_argument("--workers", type=positive_int, default=None, help="rollout workers (default: the usable CPUs)")
    p.add_argument("--policies", default=None, type=comma_list(what="policy names"), help="signal: labelled policies to study (default: all of the run's); "
                   "drops: the one CM policy (default RandomCM)")
    p.add_argument("--tags", type=positive_int, default=200, help="signal, drops: held-out TAGs rolled out again (default 200)")
    p.add_argument("--perturbations", type=positive_int, default=6, help="signal, scale --repeatability: perturbed rollouts per TAG (default 6)")
    p.add_argument("--sigma-position", type=finite_float, default=1e-4, help="signal: m per axis (default 1e-4)")
    p.add_argument("--sigma-rotation", type=finite_float, default=1e-3, help="signal: rad per axis (default 1e-3)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="signal, drops: seed of the TAG draw and perturbations (rollouts)")
    p.add_argument("--agents-from", default=None, help="scale: the finished run whose agents and settings label --run")
    p.add_argument("--sizes", default="250,500,1000,2000,3000", type=comma_list(int, minimum=1, what="TAG counts"), help="scale: train TAG counts (default 250,...,3000)")
    p.add_argument("--intents", default="I:0.8,IV:0.8-0.2,IV:0.9-0.1", type=comma_list(what="intent labels"), help="scale: filter cases scored on the "
                   "test TAGs (default I:0.8,IV:0.8-0.2,IV:0.9-0.1)")
    p.add_argument("--discard-budgets", default="0.3", type=comma_list(float, what="fractions"), help="scale: strategy I with its threshold set on the "
                   "validation scenes to discard at most this fraction (default 0.3; comma-separated)")
    p.add_argument("--conv", action="store_true", help="scale: also fit the CNN-encoder MAP at every size")
    p.add_argument("--conv-max-steps", type=positive_int, default=None, help="scale: the CNN's step limit (default: the "
                   "signal study's 1500)")
    p.add_argument("--privileged", action="store_true", help="scale: also fit the privileged ceiling (simulator "
                   "truth) at every size")
    p.add_argument("--repeatability", type=nonnegative_int, default=0, metavar="TAGS", help="scale: also the repeatability "
                   "ceiling, this many held-out TAGs rolled out --perturbations times with the grasp perturbed "
                   "(default 0: none)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_study)
