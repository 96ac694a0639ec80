"""The end-to-end ``gam run`` pipeline: collect -> train -> label -> map -> evaluate -> report.

Run folder ``runs/<name>/``::

    .lock                the folder's lock while a process works in it (affordance.locking;
                         a second gam run on the folder is refused naming the first)
    config.json          the RunConfig (every seed included; written only when it changes)
    status.json          per finished stage: its fingerprint (and the layout it hashed), wall seconds
    tags/                the TAG dataset (domains.hooks.grasping.collect, resumable, sharded)
    agents/<A>-s<seed>/  each trained double-DQN agent (domains.hooks.rl.hook_training: config,
                         checkpoint, policy.npz, learning curve csv + png; resumable), trained in
                         agents/.staging/ and moved into place by this process
                         (domains.hooks.experiments.train_stage)
    labels/<policy>.npz  AffordanceDataset of each policy's rollouts from every TAG (an agent's
                         2nd, 3rd ... training seed: labels/<policy>.<k>.npz, RunConfig.instances)
    maps/                fitted MAPs (pose+latent and pose-only), their training rows, metrics.json
    evaluation/          results.json, realised outcomes of the drawn test TAGs (while the stage
                         runs, evaluation/outcomes.parts/: its finished chunks, affordance.store)
    report/              report.md, results.json, figures

The stages, their order, fingerprints, validators and functions come from one registry,
:data:`domains.hooks.experiments.stages.REGISTRY`, which also holds the functions it names;
this module runs them. :class:`RunFolder` and :func:`agent_policy_path` live in
:mod:`domains.hooks.experiments.run_folder` (below the stages) and are re-exported here.
A stage is skipped when ``status.json`` lists it with the current fingerprint
(:meth:`RunConfig.fingerprint`) and its outputs still load and validate; otherwise it runs
(collection, labelling and evaluation resume from the chunks they already wrote, through the
core's content-keyed chunk store, :mod:`affordance.store`). Writing a different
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

from affordance.atomic import write_json_atomic
from affordance.execution import ExecutorOptions, executor_for
from affordance.locking import FolderLock
from domains.hooks.errors import HookDomainError
from domains.hooks.experiments.config import RunConfig, RunConfigMismatchError, RunError
from domains.hooks.experiments.run_folder import RunFolder, agent_policy_path
from domains.hooks.experiments.stages import REGISTRY

__all__ = ["RunFolder", "RunSummary", "agent_policy_path", "run_pipeline"]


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


def _validate(stage: str, folder: RunFolder, config: RunConfig, log: Callable[[str], None] | None = None) -> bool:
    """True when ``stage``'s outputs exist and load (its registered validator)."""
    return REGISTRY[stage].validate(folder, config, log)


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
        status[stage] = {"fingerprint": fp, "fingerprint_version": config.fingerprint_version(stage),
                         "seconds": round(seconds, 3), "finished": time.time()}
        write_json_atomic(folder.status, status)
        summary.stages[stage] = "ran"
        summary.seconds[stage] = seconds
        log(f"[{stage}] finished in {seconds:.1f} s")
    table = folder.report / "table.md"
    summary.table = table.read_text() if table.exists() else ""
    return summary
