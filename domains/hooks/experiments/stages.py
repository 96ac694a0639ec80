"""The stages of ``gam run``, in one registry: what each reads, needs, runs, checks and writes.

A :class:`Stage` is a record: its ``name``; the :class:`~domains.hooks.experiments.config.RunConfig`
fields it depends on (``sections``) and the JSON of them its fingerprint hashes
(``section_json``); the stages it ``needs`` (their fingerprints chain into its own, and they must
be finished with the same configuration before it runs); ``run`` and ``validate`` (its work and
the check that its outputs still load, as entry points ``"module:function"`` resolved when
called, as Gymnasium's registry names an environment, so that this module imports nothing of the
pipeline); and its ``outputs`` in the run folder.

:data:`REGISTRY` holds the pipeline's six stages, each after the stages it needs. From it derive
the stage list (:data:`STAGES`, ``config.STAGES``), every fingerprint
(:meth:`StageRegistry.fingerprint`, behind :meth:`RunConfig.fingerprint`), the pipeline's input
checks, skip validation and dispatch (:func:`domains.hooks.experiments.pipeline.run_pipeline`).

A stage's fingerprint is ``sha256(json({"stage": name, "upstream": U, **section_json(config)}))``
with ``U`` the fingerprint of the one stage it needs ("" for none), so a stage is recomputed
exactly when something it depends on, directly or upstream, changed; the values are those of
every earlier release (runs made before are still recognised as done; tests/hooks/test_stages.py
holds the recorded ones).
"""

from __future__ import annotations

import hashlib
import importlib
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from domains.hooks.errors import InvalidConfigError

if TYPE_CHECKING:
    from affordance.execution import ExecutorOptions
    from domains.hooks.experiments.config import RunConfig
    from domains.hooks.experiments.pipeline import RunFolder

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
        blob = json.dumps({"stage": name, "upstream": upstream, **stage.section_json(config)}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()


# -- the fingerprinted part of each stage's configuration ------------------------------------
def _collect_json(config: RunConfig) -> dict[str, Any]:
    s = config.resolved_seeds
    return {"task": config.task, "grasps": config.grasps, "seeds": [s.collect, s.split],
            "collect": config.collect.model_dump(mode="json")}


def _train_json(config: RunConfig) -> dict[str, Any]:
    # a field at its old default is left out, so runs made before it keep their fingerprints
    s = config.resolved_seeds
    train = config.train.model_dump(mode="json")
    more: dict[str, Any] = {"gripper": config.gripper} if config.gripper else {}
    if train["seeds"] == 1:
        del train["seeds"]
    else:
        more["agent_seeds"] = list(s.agents)
    return {"seed": s.train, "train": train, **more}


def _label_json(config: RunConfig) -> dict[str, Any]:
    return {"seed": config.resolved_seeds.labels, "label": config.label.model_dump(mode="json")}


def _map_json(config: RunConfig) -> dict[str, Any]:
    return {"seed": config.resolved_seeds.map, "map": config.map.model_dump(mode="json")}


def _evaluate_json(config: RunConfig) -> dict[str, Any]:
    return {"seeds": list(config.resolved_seeds.evaluate), "evaluate": config.evaluate.model_dump(mode="json")}


def _report_json(config: RunConfig) -> dict[str, Any]:
    return {}


_PIPELINE = "domains.hooks.experiments.pipeline"

REGISTRY = StageRegistry()
"""The pipeline's stages (module docstring)."""

for _record in (
    StageRecord("collect", ("task", "grasps", "seeds.collect", "seeds.split", "collect"), (), _collect_json,
                f"{_PIPELINE}:_stage_collect", f"{_PIPELINE}:_validate_collect", ("tags",),
                "stable TAGs of the task's scenes, split by scene (domains.hooks.grasping.collect)"),
    StageRecord("train", ("seeds.train", "seeds.agents", "train", "gripper"), ("collect",), _train_json,
                f"{_PIPELINE}:_stage_train", f"{_PIPELINE}:_validate_train", ("agents",),
                "the double-DQN agents on the train scenes (domains.hooks.experiments.train_stage)"),
    StageRecord("label", ("seeds.labels", "label"), ("train",), _label_json,
                f"{_PIPELINE}:_stage_label", f"{_PIPELINE}:_validate_label", ("labels",),
                "every policy's rollouts from every TAG (domains.hooks.experiments.labels)"),
    StageRecord("map", ("seeds.map", "map"), ("label",), _map_json,
                f"{_PIPELINE}:_stage_map", f"{_PIPELINE}:_validate_map", ("maps",),
                "each policy's MAP, its length chosen on validation scenes (domains.hooks.experiments.map_training)"),
    StageRecord("evaluate", ("seeds.evaluate", "evaluate"), ("map",), _evaluate_json,
                f"{_PIPELINE}:_stage_evaluate", f"{_PIPELINE}:_validate_evaluate", ("evaluation",),
                "the filter cases on the test scenes (domains.hooks.experiments.evaluation)"),
    StageRecord("report", (), ("evaluate",), _report_json,
                f"{_PIPELINE}:_stage_report", f"{_PIPELINE}:_validate_report", ("report",),
                "report.md, results.json and figures (domains.hooks.experiments.report)"),
):
    REGISTRY.register(_record)

STAGES: tuple[str, ...] = REGISTRY.names
"""The pipeline's stages, in order."""
