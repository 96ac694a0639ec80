"""The end-to-end ``gam run`` pipeline: collect -> train -> label -> map -> evaluate -> report.

Run folder ``runs/<name>/``::

    .lock                the folder's lock while a process works in it (affordance.locking;
                         a second gam run on the folder is refused naming the first)
    config.json          the RunConfig (every seed included; written only when it changes)
    status.json          per finished stage: its fingerprint, outputs, wall seconds
    tags/                the TAG dataset (domains.hooks.grasping.collect, resumable, sharded)
    agents/<A>-s<seed>/  each trained double-DQN agent (domains.hooks.rl.hook_training: config,
                         checkpoint, policy.npz, learning curve csv + png; resumable), trained in
                         agents/.staging/ and moved into place by this process
                         (domains.hooks.experiments.train_stage)
    labels/<policy>.npz  AffordanceDataset of each policy's rollouts from every TAG (an agent's
                         2nd, 3rd ... training seed: labels/<policy>.<k>.npz, RunConfig.instances)
    maps/                fitted MAPs (pose+latent and pose-only), their training rows, metrics.json
    evaluation/          results.json, realised outcomes of the drawn test TAGs
    report/              report.md, results.json, figures

The stages, their order, fingerprints, validators and functions come from one registry,
:data:`domains.hooks.experiments.stages.REGISTRY`; this module holds the functions it names.
A stage is skipped when ``status.json`` lists it with the current fingerprint
(:meth:`RunConfig.fingerprint`) and its outputs still load and validate; otherwise it runs
(collection and labelling resume from what they already wrote). Writing a different
configuration into an existing run folder raises :class:`RunConfigMismatchError` unless
``force=True``; with force the stages whose fingerprint changed are recomputed.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from affordance import AffordanceDataset
from affordance.atomic import write_json_atomic
from affordance.execution import ExecutorOptions, executor_for
from affordance.locking import FolderLock
from domains.hooks.errors import HookDomainError
from domains.hooks.experiments.config import RunConfig, RunConfigMismatchError, RunError
from domains.hooks.experiments.stages import REGISTRY

__all__ = ["RunFolder", "RunSummary", "run_pipeline"]


@dataclass(frozen=True)
class RunFolder:
    """Paths of one run folder."""

    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    @property
    def status(self) -> Path:
        return self.root / "status.json"

    @property
    def tags(self) -> Path:
        return self.root / "tags"

    @property
    def labels(self) -> Path:
        return self.root / "labels"

    def agent(self, actions: str, seed: int) -> Path:
        """Folder of the trained agent with action space ``actions`` and training seed ``seed``."""
        from domains.hooks.rl.hook_training import agent_dir

        return agent_dir(self.root, actions, seed)

    @property
    def maps(self) -> Path:
        return self.root / "maps"

    @property
    def evaluation(self) -> Path:
        return self.root / "evaluation"

    @property
    def report(self) -> Path:
        return self.root / "report"

    def label_file(self, policy: str) -> Path:
        return self.labels / f"{policy}.npz"

    def read_status(self) -> dict[str, Any]:
        """``status.json``: per finished stage a record with its ``fingerprint``; {} when absent.
        A file that is not such a record raises :class:`RunError` saying to delete it."""
        if not self.status.exists():
            return {}
        hint = "delete it to rerun every stage"
        try:
            data = json.loads(self.status.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:  # ValueError: not JSON, not UTF-8
            raise RunError(f"cannot read {str(self.status)!r}: {err}; {hint}") from err
        if not isinstance(data, dict):
            raise RunError(f"{str(self.status)!r} holds a JSON {type(data).__name__}, expected an object of "
                           f"stage records; {hint}")
        for stage, record in data.items():
            if not (isinstance(record, dict) and isinstance(record.get("fingerprint"), str)):
                raise RunError(f"{str(self.status)!r}: stage {stage!r} has the record {record!r}, expected an "
                               f"object with a \"fingerprint\" string; {hint}")
        return data


@dataclass
class RunSummary:
    """What :func:`run_pipeline` did: per stage "ran" or "skipped", seconds, and the report."""

    folder: RunFolder
    config: RunConfig
    stages: dict[str, str] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    table: str = ""


def _check_inputs(folder: RunFolder, config: RunConfig, wanted: Sequence[str]) -> None:
    """Every stage of ``wanted`` that is not finished with this configuration has its inputs:
    each upstream stage runs in this call too or is finished with this configuration (also
    checked as each stage starts; here before anything is deleted or written)."""
    status = folder.read_status()  # a damaged status.json is reported before the folder is touched
    for stage in (s for s in REGISTRY.names if s in wanted):
        if status.get(stage, {}).get("fingerprint") == config.fingerprint(stage):
            continue  # finished: skipped if its outputs still validate
        for up in REGISTRY.upstream(stage):
            if up not in wanted and status.get(up, {}).get("fingerprint") != config.fingerprint(up):
                raise RunError(f"stage {stage!r} needs stage {up!r} of this configuration first; "
                               f"run with --stages {up},{stage} (or all stages)")


def _prepare(folder: RunFolder, config: RunConfig, force: bool) -> None:
    """Check ``config`` against the folder's ``config.json`` (with ``force``: delete the TAGs a
    changed collection invalidates) and write it when it differs: a finished run whose
    configuration is unchanged is not written to, so it reopens from a read-only copy."""
    folder.root.mkdir(parents=True, exist_ok=True)
    new = config.model_dump(mode="json")
    if folder.config.exists():
        try:
            old = RunConfig.load(folder.config)
        except HookDomainError as err:
            raise RunError(f"the run folder's configuration cannot be used: {err}; delete "
                           f"{str(folder.config)!r} to start the folder over") from None
        if old.model_dump(mode="json") == new and json.loads(folder.config.read_text(encoding="utf-8")) == new:
            return  # nothing changed: leave the file (and a read-only folder) alone
        if old.comparable() != config.comparable():
            if not force:
                a, b = old.comparable(), config.comparable()
                diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
                raise RunConfigMismatchError(
                    f"{folder.root} holds a run with a different configuration (fields differ: "
                    f"{', '.join(diff)}); use another --name or pass --force to recompute what changed")
            def tag_identity(c: RunConfig) -> tuple[Any, ...]:  # what the TAG dataset's content depends on
                return c.task, c.resolved_seeds.collect, c.resolved_seeds.split, c.collect

            # the collection job refuses to mix configurations; a new number of grasps only
            # continues it (or keeps its shards)
            if tag_identity(old) != tag_identity(config) and folder.tags.exists():
                shutil.rmtree(folder.tags)
    write_json_atomic(folder.config, config.model_dump(mode="json"))


# -- stage outputs and their validation ------------------------------------------------------
# Each stage's validator (registered in domains.hooks.experiments.stages): True when its outputs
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


def _validate(stage: str, folder: RunFolder, config: RunConfig, log: Callable[[str], None] | None = None) -> bool:
    """True when ``stage``'s outputs exist and load (its registered validator)."""
    return REGISTRY[stage].validate(folder, config, log)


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


def agent_policy_path(folder: RunFolder, config: RunConfig, policy: str, seed_index: int = 0) -> str | None:
    """``policy.npz`` of a trained agent's folder (its ``seed_index``-th training seed,
    :attr:`RunConfig.agent_seeds`), or None for a baseline (SLM, RandomCM)."""
    if policy not in config.train.agents:
        return None
    seeds = config.agent_seeds
    if not 0 <= seed_index < len(seeds):
        raise RunError(f"agent {policy} has training seeds 0..{len(seeds) - 1}, not {seed_index}")
    return str(folder.agent(policy, seeds[seed_index]) / "policy.npz")


def run_pipeline(
    config: RunConfig,
    runs_dir: str | Path = "runs",
    stages: Sequence[str] | None = None,
    workers: int | ExecutorOptions = 1,
    force: bool = False,
    progress: bool = True,
    log: Callable[[str], None] = print,
    redo: Sequence[str] = (),
) -> RunSummary:
    """Run ``stages`` (default: all, in order) of the pipeline into ``runs_dir/<config.name>``;
    the stages in ``redo`` run even when finished (e.g. a report after a code change)."""
    wanted = list(REGISTRY.names) if stages is None else list(stages)
    bad = [s for s in [*wanted, *redo] if s not in REGISTRY]
    if bad:
        raise RunError(f"unknown stages {bad}; expected among {', '.join(REGISTRY.names)}")
    workers = executor_for(workers)  # a count of local processes, or the executor (Ray)
    folder = RunFolder(Path(runs_dir) / config.name)
    # one process per run folder: a second is refused before it deletes or writes anything
    with FolderLock(folder.root, notice=log):
        return _run_stages(folder, config, wanted, redo, workers, force, progress, log)


def _run_stages(folder: RunFolder, config: RunConfig, wanted: Sequence[str], redo: Sequence[str],
                workers: ExecutorOptions, force: bool, progress: bool, log: Callable[[str], None]) -> RunSummary:
    """:func:`run_pipeline`'s work, with the run folder's lock held."""
    _check_inputs(folder, config, wanted)  # before _prepare deletes or writes anything
    _prepare(folder, config, force)
    summary = RunSummary(folder, config)
    for stage in (s for s in REGISTRY.names if s in wanted):
        status = folder.read_status()
        fp = config.fingerprint(stage)
        if stage not in redo and status.get(stage, {}).get("fingerprint") == fp and _validate(stage, folder, config, log):
            summary.stages[stage] = "skipped"
            log(f"[{stage}] done earlier and valid: skipped")
            continue
        for up in REGISTRY.upstream(stage):  # a stage needs its inputs from this configuration
            if status.get(up, {}).get("fingerprint") != config.fingerprint(up):
                raise RunError(f"stage {stage!r} needs stage {up!r} of this configuration first; "
                               f"run with --stages {up},{stage} (or all stages)")
        log(f"[{stage}] running")
        t0 = time.perf_counter()
        REGISTRY[stage].run(folder, config, workers, progress)
        seconds = time.perf_counter() - t0
        status = folder.read_status()
        for later in REGISTRY.downstream(stage):
            status.pop(later, None)  # later stages depended on the old outputs
        status[stage] = {"fingerprint": fp, "seconds": round(seconds, 3), "finished": time.time()}
        write_json_atomic(folder.status, status)
        summary.stages[stage] = "ran"
        summary.seconds[stage] = seconds
        log(f"[{stage}] finished in {seconds:.1f} s")
    table = folder.report / "table.md"
    summary.table = table.read_text() if table.exists() else ""
    return summary
