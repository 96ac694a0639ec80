"""``gam run``: the end-to-end GAM pipeline on a small embedded default.

    gam run --name default --task 3C --grasps 1500 --workers 2 --seed 0 [--backend ray [--address A]]
            [--stages collect,train,label,map,evaluate,report] [--redo STAGES] [--force]
            [--runs-dir runs] [--scale default|paper] [--plan] [--agent-seeds 3]
            [--hold authors|firm] [--grip-force N] [--pad-friction MU] [--set SECTION.FIELD=VALUE ...]

Stages: collect TAGs -> train the CM and HM agents, and search FixedCM (the best constant sequence
of three CM actions on the train TAGs) -> label every TAG with SLM, RandomCM, the agents and
FixedCM -> fit the MAP on train scenes -> evaluate unfiltered and filtered cases on test scenes
(FixedCM, the reference row beside RandomCM, filtered as it is) -> report. Every stage
reads and writes ``RUNS_DIR/NAME/``; a finished stage is skipped, an interrupted one resumes.
A different configuration into an existing run folder is an error unless ``--force``.
Every episode after the grasp (training, labels, evaluation) uses the authors' hold (``--hold
authors``, the default: drops near the GAM authors' rate); ``--hold firm`` is the gripper the TAGs
are grasped with, the hold of every run folder made before the option (docs/hooks.md, "The gripper's hold").
``--config FILE`` reads a whole RunConfig JSON (e.g. a previous run's config.json) instead of
the defaults; the flags given explicitly override it, and ``--set SECTION.FIELD=VALUE`` (repeatable,
applied last, before validation) sets any field of the configuration: the value is JSON when it
parses, else text (``--set map.mlp.hidden_sizes=[128,128] --set train.dqn.learning_rate=3e-4
--set evaluate.intents.CM='["I:0.9"]'``; docs/hooks.md, "Configuration"). ``--scale paper`` starts from the paper's
counts per task (250k TAGs, agents of 2e6 steps; ``RunConfig.at_scale``), and ``--plan`` prints
what a configuration costs per stage, from measured per-unit costs, without running it:

    gam run --scale paper --plan --workers 64

``--task all`` (or ``--task 2C,3C``) runs the pipeline for each task into ``RUNS_DIR/NAME-TASK/``
(3C+ as ``3Cplus``) and writes the table across tasks, laid out like the paper's Fig. 8, to
``RUNS_DIR/NAME/summary.md`` (and ``summary.json``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path


def run(args: argparse.Namespace) -> int:
    from domains.hooks.experiments.config import RunConfig, apply_settings
    from domains.hooks.experiments.pipeline import run_pipeline
    from domains.hooks.parallel import executor_options

    if args.config and args.scale:
        from domains.hooks.errors import InvalidConfigError

        raise InvalidConfigError("--scale and --config both name a whole configuration; give one of them")
    data = RunConfig.at_scale(args.scale).model_dump(mode="json", exclude={"seeds"}) if args.scale else {}
    if args.config:
        data = RunConfig.load(args.config).model_dump(mode="json")
        if args.seed is not None:
            data.pop("seeds", None)  # derive the stage seeds from the new root seed
    tasks = None
    if args.task is not None and ("," in args.task or args.task.strip().lower() == "all"):
        from domains.hooks.experiments.multi_task import parse_tasks

        tasks = parse_tasks(args.task)
        args.task = tasks[0]  # validated below as one task's config; each task replaces it
    for key in ("name", "task", "grasps", "seed"):
        value = getattr(args, key)
        if value is not None:
            data[key] = value
    if args.n_seeds is not None:
        data.setdefault("evaluate", {})["n_seeds"] = args.n_seeds
        data.pop("seeds", None)
    if args.hold is not None:
        data["hold"] = args.hold
    if args.grip_force is not None or args.pad_friction is not None:
        from domains.hooks.sim.gripper import GripperConfig

        grip = dict(data.get("gripper", {}))
        if args.grip_force is not None:
            grip["grip_force"] = args.grip_force
        if args.pad_friction is not None:
            rest = list(grip.get("pad_friction", GripperConfig().pad_friction))[1:]
            grip["pad_friction"] = [args.pad_friction, *rest]
        data["gripper"] = grip
    if args.agent_seeds is not None:  # the recorded seeds of a --config keep theirs; missing ones are derived
        data["train"] = {**data.get("train", {}), "seeds": args.agent_seeds}
    if args.settings:
        data = apply_settings(data, args.settings)
    config = RunConfig(**data)
    workers = executor_options(args)  # --workers checked before a plan or a run
    if args.plan:
        from domains.hooks.experiments.cost import MEASURED_COSTS, format_cost, run_cost

        if tasks is not None:
            print(f"{len(tasks)} tasks ({', '.join(tasks)}), each costing about what one task costs below "
                  f"(measured on 3C):")
        n = workers.workers
        print(f"run {config.name!r}: task {config.task}, {config.grasps:,} TAGs, agents {list(config.train.agents)} "
              f"x {config.train.steps:,} steps x {config.train.seeds} seed(s), labels {list(config.label.policies)}, MAP "
              f"{'-'.join(map(str, config.map.mlp.hidden_sizes))} x {list(config.map.mlp.steps_grid)} steps, "
              f"evaluation {config.evaluate.n_seeds} seeds x {config.evaluate.draws or 'every test'} TAGs"
              + f", hold {config.hold}" + (f", gripper {config.gripper.overrides()}" if config.gripper else ""))
        print(format_cost(config, run_cost(config), n))
        c = MEASURED_COSTS
        print(f"(per-unit costs of docs/results/benchmarks.md, measured on two idle cores: {c.per_tag} core-s per TAG, "
              f"{c.per_rollout} per rollout, {1e3 * (c.per_env_step + c.per_dqn_update):.1f} ms per RL step; "
              "`gam bench scale` measures yours; nothing was run)")
        return 0
    stages, redo = args.stages, args.redo or []
    t0 = time.perf_counter()
    if tasks is not None:
        from domains.hooks.experiments.multi_task import run_tasks

        cross = [] if args.cross_task.strip().lower() == "none" else parse_tasks(args.cross_task)
        run_tasks(config, tasks, runs_dir=args.runs_dir, stages=stages, workers=workers, force=args.force,
                  progress=not args.no_progress, redo=redo, cross_sources=cross)
        out = Path(args.runs_dir) / config.name / "summary.md"
        print(f"\ntasks {', '.join(tasks)}: wall {time.perf_counter() - t0:.1f} s")
        if out.exists():
            print(f"summary across tasks: {out}")
        return 0
    summary = run_pipeline(config, runs_dir=args.runs_dir, stages=stages, workers=workers,
                           force=args.force, progress=not args.no_progress, redo=redo)
    print()
    if summary.table:
        print(summary.table)
    report = summary.folder.report / "report.md"
    done = ", ".join(f"{s} {v}" for s, v in summary.stages.items())
    print(f"stages: {done}; wall {time.perf_counter() - t0:.1f} s")
    if report.exists():
        print(f"report: {report}")
    return 0


def _stage_names(known: tuple[str, ...], names: Callable[[str], list[str]]) -> Callable[[str], list[str]]:
    """An argparse type: a comma-separated list of stage names among ``known``."""
    def parse(text: str) -> list[str]:
        stages = names(text)
        bad = [s for s in stages if s not in known]
        if bad:
            raise argparse.ArgumentTypeError(f"unknown stage(s) {', '.join(map(repr, bad))} in {text!r}; expected "
                                             f"a comma-separated subset of {','.join(known)}")
        return stages

    parse.__name__ = "stage names"
    return parse


def register(sub: argparse._SubParsersAction) -> None:
    from domains.hooks.cli._options import add_field_flag, add_set_flag, comma_list, finite_float
    from domains.hooks.experiments.config import STAGES, EvaluateSection, RunConfig, TrainSection
    from domains.hooks.parallel import add_executor_arguments

    p = sub.add_parser("run", help="the end-to-end GAM pipeline (collect, label, map, evaluate, report)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for name in ("name", "grasps", "seed"):
        add_field_flag(p, RunConfig, name, keep_default=False)
    p.add_argument("--task", default=None,
                   help="2C, 3C, 4C, 3C+ or 3S (default 3C); a comma-separated list or 'all' runs each task into "
                        "RUNS_DIR/NAME-TASK/ and writes RUNS_DIR/NAME/summary.md across them")
    p.add_argument("--cross-task", default="2C,3C",
                   help="with several tasks: the tasks one extra MAP is trained on together and scored on every "
                        "task beside the task's own (default 2C,3C; 'none' skips it)")
    add_field_flag(p, EvaluateSection, "n_seeds", keep_default=False)
    add_field_flag(p, TrainSection, "seeds", flag="--agent-seeds", dest="agent_seeds", keep_default=False)
    p.add_argument("--hold", default=None, choices=("authors", "firm"),
                   help="the gripper's hold in every episode after the grasp (RunConfig.hold): authors (the "
                        "default: 9 N per finger x pad friction 0.3, drops near the GAM authors' rate) or firm "
                        "(20 N x 1.0, the gripper the TAGs are grasped with; every run before the choice existed)")
    p.add_argument("--grip-force", type=finite_float, default=None,
                   help="N per finger in every episode after the grasp, on top of the hold's (authors 9, firm 20; "
                        "RunConfig.gripper)")
    p.add_argument("--pad-friction", type=finite_float, default=None,
                   help="the pads' sliding friction in every episode after the grasp, on top of the hold's "
                        "(authors 0.3, firm 1.0); the hold is about 2 x grip force x friction (docs/results/drops.md)")
    add_set_flag(p)
    add_executor_arguments(p, workers_default=None)  # --workers, --backend, --address
    stage = _stage_names(STAGES, comma_list(what="stage names"))
    p.add_argument("--stages", default=None, type=stage, help=f"comma-separated subset of {','.join(STAGES)}")
    p.add_argument("--redo", default=None, type=stage, help="comma-separated stages to rerun even if finished")
    p.add_argument("--force", action="store_true", help="allow a changed configuration; recompute what changed")
    p.add_argument("--runs-dir", default="runs", help="parent folder of run folders (default runs)")
    p.add_argument("--config", default=None, help="a RunConfig JSON file to start from")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--scale", choices=("default", "paper"), default=None,
                   help="a named configuration: default (the embedded laptop run) or paper (the paper's "
                        "counts per task); flags given explicitly override it")
    p.add_argument("--plan", action="store_true",
                   help="print the configuration's cost per stage (core-hours, wall time on --workers) and exit")
    p.set_defaults(func=run)
