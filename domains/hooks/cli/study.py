"""``gam study``: experiments beyond the pipeline, each writing into a run folder.

    gam study agents --run runs/NAME [--agents CM,HM] [--seeds 0,1,2] [--steps N] [--workers 2]
    gam study signal --run runs/NAME [--policies SLM,CM] [--tags 200] [--perturbations 6] [--workers 2]
    gam study scale --run runs/SCALE --agents-from runs/NAME [--policies SLM,CM] [--sizes 250,500,1000]
    gam study drops --run runs/NAME [--policies RandomCM] [--tags 200] [--workers 2]
    gam study tasks --run runs/NAME [--tasks 2C,3C]          (after gam run --task all --name NAME)
    gam study cross-task --run runs/NAME [--sources 2C,3C] [--policies SLM,CM] [--intents I:0.8]
    gam study cost --run runs/NAME [--workers 64] [--per-rollout 0.2]
    gam study features --run runs/OLD --out runs/NEW [--context-cells 16 ...]   (also gam features)
    gam study learner --run runs/NAME [--variants default,n3,soft] [--seeds 0,1,2] [--steps 10000]
    gam study headroom --run runs/NAME [--split test] [--random-sequences 12] [--agent run] [--output DIR]
    gam study compare --run runs/NAME [--policies AffSeq,CM] [--references RandomCM,FixedCM]

Each study is registered in :data:`domains.hooks.experiments.studies.STUDIES` with a typed
configuration; its flags are generated from that configuration (``gam study <name> --help``
lists them, each meaning one thing), beside ``--run``, ``--workers``, ``--backend``,
``--address`` and ``--no-progress``. Every study reads the run's ``config.json``: the episodes'
settings (``max_actions``, the SLM lift, the gripper, e.g. of ``gam run --grip-force``) are the
run's, and so is a missing agent's training (``--steps`` and the other training flags default
to the run's ``train`` section). Beside its outputs a study writes ``study.json`` (its
configuration and fingerprint).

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
less pad friction, each layered on the run's gripper (:mod:`domains.hooks.experiments.drop_fidelity`);
writes ``runs/NAME/drops/`` (drops.json, drops.md, drops.png).

``tasks``: the table across the tasks of a multi-task run, laid out like the paper's Fig. 8, from
each task folder ``runs/NAME-TASK``'s report (:mod:`domains.hooks.experiments.multi_task`; ``gam
run --task all`` writes it at the end); writes ``runs/NAME/`` (summary.md, summary.json, figures;
with the cross-task MAP's section when ``runs/NAME/cross_task.json`` exists).

``cross-task``: one MAP trained on the ``--sources`` tasks together, scored on every task's test
scenes beside the task's own (:mod:`domains.hooks.experiments.cross_task`); writes
``runs/NAME/cross_task.json`` and ``runs/NAME/cross_task/``.

``cost``: what the run's configuration (``config.json``) costs per stage, in core-hours and wall
time on ``--workers``, from the per-unit costs ``gam bench`` measured (docs/results/benchmarks.md;
a flag replaces one); runs nothing; writes ``runs/NAME/cost/`` (cost.json, cost.md). ``gam run
--plan`` prints the same for a configuration before its run folder exists.

``features``: the run's TAG features recomputed under another height-map configuration into a
new run folder ``--out`` (:mod:`domains.hooks.experiments.refeaturize`; the same as ``gam
features``); writes ``runs/NEW/`` (tags, labels, agents, config.json).

``learner``: double-DQN learner variants x training seeds on the run's train TAGs, scored on its
validation TAGs (:mod:`domains.hooks.experiments.learner_study`); writes ``runs/NAME/learner/``.

``headroom``: how much the CM actions can matter: the 12 constant sequences, RandomCM draws and
the CM agent rolled out from the same held-out TAGs, with per-TAG oracles, where the grasp
decides and variance shares (:mod:`domains.hooks.experiments.headroom`); writes ``--output``.

``compare``: which policy beats which on the same held-out test TAGs of a finished run, from its
evaluation outputs alone (nothing rolled out): per training seed and pooled, success and dropped
% with Clopper-Pearson intervals; per pair against each reference (and two compared policies at
the same training-seed index) the paired difference over the TAGs both executed with a
scene-bootstrap interval, whether it clears 0 and whether the two intervals are disjoint
(:mod:`domains.hooks.experiments.compare`); writes ``runs/NAME/compare/`` (compare.json,
compare.md).
"""

from __future__ import annotations

import argparse
import types
import typing
from typing import Any

from domains.hooks.cli._options import comma_list, finite_float, hold_run_folder


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _item_kind(annotation: Any) -> Any:
    """int, float or str: the scalar type of a field (or of a tuple field's items)."""
    if typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    return annotation


def _field_flag(parser: argparse.ArgumentParser, name: str, info: Any) -> None:
    """``--name`` for a study configuration field: a bool as a switch, a tuple as a
    comma-separated list, a scalar as itself (float: finite); the value is checked by the model."""
    annotation = info.annotation
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):  # X | None
        annotation = next(a for a in args if a is not type(None))
        args = typing.get_args(annotation)
    default = None if info.is_required() else info.get_default(call_default_factory=True)
    shown = "" if info.is_required() else " (default: " + (
        ",".join(map(str, default)) if isinstance(default, tuple) else str(default)) + ")"
    help_text = (info.description or name.replace("_", " ")) + shown
    if annotation is bool:
        parser.add_argument(_flag(name), dest=name, action="store_true", default=None, help=help_text)
        return
    if typing.get_origin(annotation) is tuple:
        kind = _item_kind(args[0])
        what = {int: "integers", float: "numbers"}.get(kind, "names")
        parser.add_argument(_flag(name), dest=name, default=None, type=comma_list(kind, what=what), help=help_text,
                            required=info.is_required())
        return
    kind = _item_kind(annotation)
    parser.add_argument(_flag(name), dest=name, default=None, type=finite_float if kind is float else kind,
                        help=help_text, required=info.is_required())


def study_config(study: Any, args: argparse.Namespace) -> Any:
    """The study's configuration from its generated flags (those given; the rest at their
    defaults); a value its model refuses raises :class:`InvalidConfigError` naming the flag."""
    from pydantic import TypeAdapter, ValidationError

    from domains.hooks.errors import InvalidConfigError

    given = {name: getattr(args, name) for name in study.config.model_fields if getattr(args, name) is not None}
    for name, value in given.items():  # each flag alone first, so that the message names it
        info = study.config.model_fields[name]
        try:
            kind = typing.Annotated[info.annotation, *info.metadata] if info.metadata else info.annotation
            TypeAdapter(kind).validate_python(value)
        except ValidationError as err:
            first = err.errors()[0]
            shown = ",".join(map(str, value)) if isinstance(value, list | tuple) else value
            raise InvalidConfigError(f"{_flag(name)} {shown}: {first['msg']}") from None
    try:
        return study.config(**given)
    except InvalidConfigError as err:
        raise InvalidConfigError(f"gam study {study.name}: {err}") from None


def _study(args: argparse.Namespace) -> int:
    from pathlib import Path

    from affordance.atomic import write_json_atomic
    from domains.hooks.errors import InvalidConfigError
    from domains.hooks.experiments.studies import STUDIES
    from domains.hooks.parallel import executor_options

    study = STUDIES[args.study]
    if args.workers is not None and args.workers < 1:
        raise InvalidConfigError(f"--workers must be >= 1, got {args.workers}")
    config = study_config(study, args)  # every flag is checked before the run folder is read
    run = Path(args.run)
    study.check(run, config)  # the folder the study reads, before anything is written
    workers = executor_options(args)
    target = study.target(run, config)
    with hold_run_folder(str(target), f"study {study.name}"):
        result = study.run(run, config, workers, not args.no_progress)
        write_json_atomic(study.record(run, config),
                          {"study": study.name, "config": config.model_dump(mode="json"),
                           "fingerprint": study.fingerprint(config)})
    print(study.format(result))
    return 0


def add_study_arguments(parser: argparse.ArgumentParser, study: Any) -> None:
    """``study``'s flags on ``parser``: ``--run``, one per field of its configuration, the
    executor's (``--workers``, ``--backend``, ``--address``) and ``--no-progress``; running the
    parsed arguments runs the study."""
    from domains.hooks.parallel import add_executor_arguments

    parser.add_argument("--run", required=True, help="the run folder the study reads (for tasks and cross-task: "
                        "RUNS_DIR/NAME of gam run --task, beside its task folders)")
    for name, info in study.config.model_fields.items():
        _field_flag(parser, name, info)
    add_executor_arguments(parser, workers_default=None)  # --workers, --backend, --address
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=_study, study=study.name)


def register(sub: argparse._SubParsersAction) -> None:
    from domains.hooks.experiments.studies import STUDIES

    p = sub.add_parser("study", help="experiments beyond the pipeline (agents on held-out test TAGs; "
                       "the affordance signal's ceilings; the MAP against data; drops under other grippers; "
                       "tables across tasks; what a run costs; recomputed features; which policy beats which)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    studies = p.add_subparsers(dest="study", metavar="STUDY", required=True,
                               help=f"which study: {', '.join(STUDIES.names)}")
    for study in STUDIES:
        add_study_arguments(studies.add_parser(study.name, help=study.summary, description=study.summary), study)
