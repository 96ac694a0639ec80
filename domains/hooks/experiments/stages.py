"""The stages of ``gam run``, in one registry: what each reads, needs, runs, checks and writes.

A :class:`Stage` is a record: its ``name``; the :class:`~domains.hooks.experiments.config.RunConfig`
fields it depends on (``sections``) and the JSON of them its fingerprint hashes
(``section_json``); the stages it ``needs`` (their fingerprints chain into its own, and they must
be finished with the same configuration before it runs); ``run`` and ``validate`` (its work and
the check that its outputs still load, as entry points ``"module:function"`` resolved when
called, as Gymnasium's registry names an environment); and its ``outputs`` in the run folder.

:data:`REGISTRY` holds the pipeline's six stages, each after the stages it needs; their names,
sections, needs and fingerprinted JSON are the configuration's
(:data:`domains.hooks.experiments.config.STAGE_INPUTS`, so that the configuration imports no
stage), their functions are this module's ``_stage_<name>`` and ``_validate_<name>``. From it
derive the stage list (:data:`STAGES`, ``config.STAGES``), every fingerprint
(:meth:`StageRegistry.fingerprint`, the same as :meth:`RunConfig.fingerprint`), the pipeline's
input checks, skip validation and dispatch (:func:`domains.hooks.experiments.pipeline.run_pipeline`).
Layers: ``config`` < ``run_folder`` and the stage implementations (``train_stage``, ``labels``,
``map_training``, ``evaluation``, ``report``) < this module < ``pipeline``.

A stage's fingerprint is ``sha256(json({"stage": name, "upstream": U, **section_json(config)}))``
with ``U`` the fingerprint of the one stage it needs ("" for none), so a stage is recomputed
exactly when something it depends on, directly or upstream, changed; the values are those of
every earlier release (runs made before are still recognised as done; tests/hooks/experiments/test_stages.py
holds the recorded ones).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from affordance import AffordanceDataset
from affordance.atomic import write_json_atomic
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import STAGE_INPUTS, RunConfig, stage_fingerprint
from domains.hooks.experiments.run_folder import RunFolder, agent_policy_path

if TYPE_CHECKING:
    from affordance.execution import ExecutorOptions

__all__ = ["REGISTRY", "STAGES", "Stage", "StageRecord", "StageRegistry"]

Log = Callable[[str], None]


@runtime_checkable
class Stage(Protocol):
    """What the pipeline needs of a stage (:class:`StageRecord` is the registry's form)."""

    @property
    def name(self) -> str: ...

    @property
    def sections(self) -> tuple[str, ...]: ...

    @property
    def needs(self) -> tuple[str, ...]: ...

    @property
    def outputs(self) -> tuple[str, ...]: ...

    def section_json(self, config: RunConfig) -> dict[str, Any]:
        """The part of ``config`` this stage's results depend on, as JSON (fingerprinted)."""
        ...

    def run(self, folder: RunFolder, config: RunConfig, workers: ExecutorOptions, progress: bool) -> None:
        """Compute the stage's outputs into ``folder`` (resuming what an earlier call wrote)."""
        ...

    def validate(self, folder: RunFolder, config: RunConfig, log: Log | None = None) -> bool:
        """True when the stage's outputs exist and load; ``log`` may hear why not."""
        ...


def _resolve(entry: str) -> Callable[..., Any]:
    module, _, attr = entry.partition(":")
    func = getattr(importlib.import_module(module), attr, None)
    if not callable(func):
        raise InvalidConfigError(f"stage entry point {entry!r} names no function (expected 'module:function')")
    return func


@dataclass(frozen=True)
class StageRecord:
    """One registered stage (a :class:`Stage`): ``run_entry`` and ``validate_entry`` are
    ``"module:function"``; ``run(folder, config, workers, progress)`` and ``validate(folder,
    config, log) -> bool``. A validator that raises (a damaged or missing file) counts as False."""

    name: str
    sections: tuple[str, ...]
    needs: tuple[str, ...]
    fingerprinted: Callable[[RunConfig], dict[str, Any]]
    run_entry: str
    validate_entry: str
    outputs: tuple[str, ...]
    description: str = ""

    def section_json(self, config: RunConfig) -> dict[str, Any]:
        return self.fingerprinted(config)

    def run(self, folder: RunFolder, config: RunConfig, workers: ExecutorOptions, progress: bool) -> None:
        _resolve(self.run_entry)(folder, config, workers, progress)

    def validate(self, folder: RunFolder, config: RunConfig, log: Log | None = None) -> bool:
        from affordance.errors import AffordanceError
        from domains.hooks.errors import HookDomainError

        try:
            return bool(_resolve(self.validate_entry)(folder, config, log))
        except (OSError, ValueError, KeyError, TypeError, AttributeError, AffordanceError, HookDomainError):
            return False


class StageRegistry:
    """Stages by name, in registration order; a stage is registered after the stages it needs,
    so the order is a topological one and the pipeline runs in it."""

    def __init__(self) -> None:
        self._stages: dict[str, Stage] = {}

    def register(self, stage: Stage) -> Stage:
        """Add ``stage``; a second stage of one name, or one needing a stage not registered yet,
        raises :class:`InvalidConfigError`."""
        if not isinstance(stage, Stage):
            raise InvalidConfigError(f"{stage!r} is not a Stage (name, sections, needs, outputs, section_json, "
                                     f"run, validate)")
        if stage.name in self._stages:
            raise InvalidConfigError(f"stage {stage.name!r} is registered already")
        missing = [n for n in stage.needs if n not in self._stages]
        if missing:
            raise InvalidConfigError(f"stage {stage.name!r} needs {missing}, which are not registered before it "
                                     f"(registered: {', '.join(self._stages) or 'none'})")
        if len(stage.needs) > 1:
            raise InvalidConfigError(f"stage {stage.name!r} needs {list(stage.needs)}: a stage chains one "
                                     f"upstream fingerprint")
        self._stages[stage.name] = stage
        return stage

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._stages)

    def __iter__(self) -> Iterator[Stage]:
        return iter(self._stages.values())

    def __contains__(self, name: object) -> bool:
        return name in self._stages

    def __getitem__(self, name: str) -> Stage:
        try:
            return self._stages[name]
        except KeyError:
            raise InvalidConfigError(f"unknown stage {name!r}; expected one of {', '.join(self._stages)}") from None

    def upstream(self, name: str) -> tuple[str, ...]:
        """Every stage ``name`` depends on, directly or through others, in pipeline order."""
        seen: set[str] = set()
        todo = list(self[name].needs)
        while todo:
            n = todo.pop()
            if n not in seen:
                seen.add(n)
                todo.extend(self[n].needs)
        return tuple(n for n in self._stages if n in seen)

    def downstream(self, name: str) -> tuple[str, ...]:
        """``name`` and every stage that depends on it, in pipeline order (what a rerun of
        ``name`` invalidates)."""
        return tuple(n for n in self._stages if n == name or name in self.upstream(n))

    def fingerprint(self, config: RunConfig, name: str) -> str:
        """SHA-256 of what stage ``name`` depends on (module docstring)."""
        stage = self[name]
        upstream = self.fingerprint(config, stage.needs[0]) if stage.needs else ""
        return stage_fingerprint(name, upstream, stage.section_json(config))


# -- stage outputs and their validation ------------------------------------------------------
# Each stage's validator (registered below): True when its outputs
# exist and load (checksums, shapes, contents); one that raises counts as not valid.
def _validate_collect(folder: RunFolder, config: RunConfig, log: Callable[[str], None] | None = None) -> bool:
    from domains.hooks.grasping.dataset import TAGDataset

    ds = TAGDataset.open(folder.tags)
    return ds.manifest.complete and len(ds) >= config.grasps


def _validate_train(folder: RunFolder, config: RunConfig, log: Callable[[str], None] | None = None) -> bool:
    """Each agent's recorded configuration and step count are this run's; ``log`` hears why not."""
    from domains.hooks.experiments.train_stage import train_mismatches

    problems = train_mismatches(folder.root, config)
    if problems and log is not None:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        log(f"[train] the agents do not match the configuration: {problems[0]}{more}; training again")
    return not problems


def _validate_label(folder: RunFolder, config: RunConfig, log: Callable[[str], None] | None = None) -> bool:
    for inst in config.instances():
        AffordanceDataset.load(folder.label_file(inst.name))
    return True


def _validate_map(folder: RunFolder, config: RunConfig, log: Callable[[str], None] | None = None) -> bool:
    from affordance import load_predictor
    from domains.hooks.experiments.results import load_map_metrics

    metrics = load_map_metrics(folder.maps / "metrics.json")
    for p in (inst.name for inst in config.instances()):
        load_predictor(folder.maps / f"{p}.npz")
        for file in metrics[p].files:
            load_predictor(folder.maps / file)
    return True


def _validate_evaluate(folder: RunFolder, config: RunConfig, log: Callable[[str], None] | None = None) -> bool:
    from domains.hooks.experiments.results import EvaluationResults

    return len(EvaluationResults.load(folder.evaluation / "results.json").cases) > 0


def _validate_report(folder: RunFolder, config: RunConfig, log: Callable[[str], None] | None = None) -> bool:
    return (folder.report / "report.md").exists() and (folder.report / "results.json").exists()


def _stage_collect(folder: RunFolder, config: RunConfig, workers: ExecutorOptions, progress: bool) -> None:
    from domains.hooks.grasping.collect import DEFAULT_GENERATOR, CollectConfig, collect
    from domains.hooks.grasping.collect_options import CollectOptions

    c = config.collect
    seeds = config.resolved_seeds
    cc = CollectConfig(task=config.task, seed=seeds.collect, generator_factory=DEFAULT_GENERATOR,
                       split=c.split_config(seeds.split),
                       **c.model_dump(include=set(CollectOptions.model_fields)))
    collect(cc, folder.root, config.grasps, workers=workers, progress=progress)


def _stage_train(folder: RunFolder, config: RunConfig, workers: ExecutorOptions, progress: bool) -> None:
    """Train (or resume) each agent of ``config.train`` in a staging folder of this invocation
    and commit it to ``agents/`` when it returns (:mod:`domains.hooks.experiments.train_stage`)."""
    from domains.hooks.experiments.train_stage import train_agents

    train_agents(folder.root, config, workers, progress)


def _tags(folder: RunFolder) -> Any:
    from domains.hooks.experiments.labels import load_tags

    return load_tags(folder.tags)


def _stage_label(folder: RunFolder, config: RunConfig, workers: ExecutorOptions, progress: bool) -> None:
    from domains.hooks.experiments.labels import RolloutJob, label_policy

    table = _tags(folder)
    for inst in config.instances():
        job = RolloutJob(tags_path=str(folder.tags), task=config.task, policy=inst.policy,
                         slm_lift_height=config.label.slm_lift_height, max_actions=config.label.max_actions,
                         n_rollouts=config.label.rollouts[inst.policy], seed=config.resolved_seeds.labels,
                         agent_path=agent_policy_path(folder, config, inst.policy, inst.seed_index),
                         gripper=config.gripper_items())
        label_policy(table, job, folder.label_file(inst.name), config.label.chunk_rows, workers=workers,
                     progress=progress)


def _labels(folder: RunFolder, config: RunConfig) -> dict[str, AffordanceDataset]:
    """Every policy instance's labels, by instance name (:meth:`RunConfig.instances`)."""
    return {inst.name: AffordanceDataset.load(folder.label_file(inst.name)) for inst in config.instances()}


def _stage_map(folder: RunFolder, config: RunConfig, workers: ExecutorOptions, progress: bool) -> None:
    from domains.hooks.experiments.map_training import train_maps

    metrics = train_maps(_labels(folder, config), folder.maps, config.map, config.resolved_seeds.map)
    write_json_atomic(folder.maps / "metrics.json", metrics)


def _stage_evaluate(folder: RunFolder, config: RunConfig, workers: ExecutorOptions, progress: bool) -> None:
    from affordance import load_predictor
    from domains.hooks.experiments.evaluation import evaluate_policies

    instances = config.instances()
    maps = {i.name: load_predictor(folder.maps / f"{i.name}.npz") for i in instances}
    agents = {i.name: agent_policy_path(folder, config, i.policy, i.seed_index) for i in instances}
    results = evaluate_policies(_tags(folder), _labels(folder, config), maps, config, folder.evaluation,
                                workers=workers, progress=progress, agent_paths=agents)
    write_json_atomic(folder.evaluation / "results.json", results.to_json())


def _stage_report(folder: RunFolder, config: RunConfig, workers: ExecutorOptions, progress: bool) -> None:
    from domains.hooks.experiments.report import write_report

    write_report(folder, config)


# -- the registry -----------------------------------------------------------------------------
_HERE = __name__

REGISTRY = StageRegistry()
"""The pipeline's stages (module docstring)."""

_FUNCTIONS = {  # per stage: its outputs in the run folder and what it is
    "collect": (("tags",), "stable TAGs of the task's scenes, split by scene (domains.hooks.grasping.collect)"),
    "train": (("agents",), "the double-DQN agents on the train scenes (domains.hooks.experiments.train_stage)"),
    "label": (("labels",), "every policy's rollouts from every TAG (domains.hooks.experiments.labels)"),
    "map": (("maps",), "each policy's MAP, its length chosen on validation scenes "
                       "(domains.hooks.experiments.map_training)"),
    "evaluate": (("evaluation",), "the filter cases on the test scenes (domains.hooks.experiments.evaluation)"),
    "report": (("report",), "report.md, results.json and figures (domains.hooks.experiments.report)"),
}

for _inputs in STAGE_INPUTS.values():
    _outputs, _description = _FUNCTIONS[_inputs.name]
    REGISTRY.register(StageRecord(_inputs.name, _inputs.sections, _inputs.needs, _inputs.fingerprinted,
                                  f"{_HERE}:_stage_{_inputs.name}", f"{_HERE}:_validate_{_inputs.name}", _outputs,
                                  _description))

STAGES: tuple[str, ...] = REGISTRY.names
"""The pipeline's stages, in order."""
