"""One MAP for several tasks: trained on some tasks' TAGs, scored on every task's test scenes.

The paper trained the 3C+ and 3S filters on C-hook data (section 6.2). To measure what that
costs, :func:`cross_task_maps` fits, per policy, one MAP on the TRAIN-split labels of the
``sources`` tasks together (each task's own labels: SLM is the same policy everywhere, an
agent is each task's own agent), chooses its length and learner on their VALIDATION splits
exactly as the map stage does (:func:`~domains.hooks.experiments.map_training.fit_map`, lowest
validation loss among ``MapSection.learners``, pose + latent input), and scores it beside each
task's own deployed MAP on that task's held-out test scenes:

* ``auc``: success AUC against the test labels (rate >= 0.5), as ``maps/metrics.json`` does;
* ``cases``: each intent of ``intents`` applied offline to the realised test episodes of the
  evaluation stage (``evaluation/outcomes-<policy>.npz``: the same inputs, the same fresh
  rollouts, pooled over seeds like the evaluation). For the task's own MAP these are the
  evaluation's own case figures, recomputed; for the cross-task MAP they are what the same
  episodes would have given under its filter (no new rollout is needed: an episode's outcome
  does not depend on which filter accepted it).

Writes ``<out>/cross_task.json`` and ``<out>/cross_task/<policy>.npz`` (the fitted MAPs).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from affordance import AffordanceDataset, load_predictor
from affordance.atomic import write_json_atomic
from affordance.filters import IntentFilter
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import MapSection, RunConfig, parse_intent
from domains.hooks.experiments.evaluation import case_counts, summarise_case
from domains.hooks.experiments.map_training import (
    deployed_variant,
    fit_variants,
    heldout_metrics,
    split_labels,
)
from domains.hooks.experiments.results import CaseFigures, load_map_metrics
from domains.hooks.sim.geometry import TASKS

__all__ = ["CrossTaskMap", "CrossTaskResults", "MapScore", "TaskScores", "cross_task_maps", "format_cross_task"]


@dataclass(frozen=True)
class MapScore:
    """One MAP on one task's test scenes: its success AUC against the label rates and, per
    intent, the filter case's figures on the task's realised outcomes (``cross_task.json``:
    ``{"auc": ..., "cases": {intent: figures}}``)."""

    auc: float | None
    cases: Mapping[str, CaseFigures]

    def to_json(self) -> dict[str, Any]:
        return {"auc": self.auc, "cases": {k: c.to_json() for k, c in self.cases.items()}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> MapScore:
        return cls(auc=data["auc"], cases={k: CaseFigures.from_json(c) for k, c in data["cases"].items()})


@dataclass(frozen=True)
class TaskScores:
    """One policy's MAPs on one task's test scenes: the task's own (deployed ``own_variant``)
    and the cross-task one."""

    source: bool
    n_test: int
    episodes: int
    own_variant: str
    own: MapScore
    cross: MapScore

    def to_json(self) -> dict[str, Any]:
        return {"source": self.source, "n_test": self.n_test, "episodes": self.episodes,
                "own": {"variant": self.own_variant, **self.own.to_json()}, "cross": self.cross.to_json()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> TaskScores:
        return cls(source=data["source"], n_test=data["n_test"], episodes=data["episodes"],
                   own_variant=data["own"]["variant"], own=MapScore.from_json(data["own"]),
                   cross=MapScore.from_json(data["cross"]))


@dataclass(frozen=True)
class CrossTaskMap:
    """One policy's cross-task MAP (its learner, length and validation loss, the rows it was
    fitted and chosen on) and its scores on every task."""

    learner: str
    steps: int
    validation_loss: float
    n_train: int
    n_validation: int
    tasks: Mapping[str, TaskScores]

    def to_json(self) -> dict[str, Any]:
        return {"learner": self.learner, "steps": self.steps, "validation_loss": self.validation_loss,
                "n_train": self.n_train, "n_validation": self.n_validation,
                "tasks": {t: s.to_json() for t, s in self.tasks.items()}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CrossTaskMap:
        return cls(learner=data["learner"], steps=data["steps"], validation_loss=data["validation_loss"],
                   n_train=data["n_train"], n_validation=data["n_validation"],
                   tasks={t: TaskScores.from_json(s) for t, s in data["tasks"].items()})


@dataclass(frozen=True)
class CrossTaskResults:
    """The cross-task study (``cross_task.json``): the source tasks, policies, intents, the
    evaluation's confidence, the MAP seed and per policy its :class:`CrossTaskMap`."""

    sources: tuple[str, ...]
    policies: tuple[str, ...]
    intents: tuple[str, ...]
    confidence: float
    map_seed: int
    by_policy: Mapping[str, CrossTaskMap]

    def to_json(self) -> dict[str, Any]:
        return {"sources": list(self.sources), "policies": list(self.policies), "intents": list(self.intents),
                "confidence": self.confidence, "map_seed": self.map_seed,
                "by_policy": {p: m.to_json() for p, m in self.by_policy.items()}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CrossTaskResults:
        return cls(sources=tuple(data["sources"]), policies=tuple(data["policies"]), intents=tuple(data["intents"]),
                   confidence=data["confidence"], map_seed=data["map_seed"],
                   by_policy={p: CrossTaskMap.from_json(m) for p, m in data["by_policy"].items()})

    @classmethod
    def load(cls, path: str | Path) -> CrossTaskResults:
        """The results ``cross_task.json`` holds; a file of another form raises
        :class:`InvalidConfigError` naming it."""
        import json

        try:
            return cls.from_json(json.loads(Path(path).read_text(encoding="utf-8")))
        except (KeyError, TypeError, AttributeError, ValueError) as err:
            if isinstance(err, InvalidConfigError):
                raise
            raise InvalidConfigError(f"{str(path)!r} is not a cross-task result ({type(err).__name__}: {err})") from None


def _score(pred: Any, test: AffordanceDataset, outcomes: AffordanceDataset, intents: Sequence[str],
           confidence: float) -> MapScore:
    seeds = np.asarray(outcomes.extras["seed_index"])
    cases = {}
    for label in intents:
        accept = IntentFilter(pred, parse_intent(label)).accept(np.asarray(outcomes.X))
        per_seed = [case_counts(accept[seeds == k], np.asarray(outcomes.Y)[seeds == k]) for k in np.unique(seeds)]
        cases[label] = summarise_case(per_seed, confidence).without_per_seed()
    return MapScore(auc=heldout_metrics(np.asarray(test.Y), pred.predict(np.asarray(test.X))).success_auc, cases=cases)


def cross_task_maps(folders: dict[str, Path], sources: Sequence[str], out: Path, *,
                    policies: Sequence[str] = ("SLM", "CM"), intents: Sequence[str] = ("I:0.8", "IV:0.8-0.2"),
                    section: MapSection | None = None, seed: int | None = None) -> CrossTaskResults:
    """Fit the cross-task MAP of each policy on ``sources`` and score it on every task of
    ``folders`` (module docstring); ``section`` and ``seed`` default to the first source's map
    stage. Returns the results, also written to ``out/cross_task.json``."""
    missing = [t for t in sources if t not in folders]
    if not sources or missing:
        raise InvalidConfigError(f"cross-task sources {list(sources)} must be tasks of the run ({', '.join(folders)})")
    config = RunConfig.load(Path(folders[sources[0]]) / "config.json")
    section = section or config.map
    seed = config.resolved_seeds.map if seed is None else seed
    confidence = config.evaluate.confidence
    labels = {t: {p: AffordanceDataset.load(Path(f) / "labels" / f"{p}.npz") for p in policies}
              for t, f in folders.items()}
    (out / "cross_task").mkdir(parents=True, exist_ok=True)
    by_policy: dict[str, CrossTaskMap] = {}
    for policy in policies:
        train = AffordanceDataset.concat([split_labels(labels[t][policy], "train") for t in sources])
        val = AffordanceDataset.concat([split_labels(labels[t][policy], "validation") for t in sources])
        fits = fit_variants(train, val, section, seed, with_pose_only=False)
        name, loss = deployed_variant(fits)
        cross, selection = fits[name]
        learner = "mlp" if ":" not in name else name.split(":")[0]
        cross.save(out / "cross_task" / f"{policy}.npz")
        tasks: dict[str, TaskScores] = {}
        for task, folder in folders.items():
            test = split_labels(labels[task][policy], "test")
            outcomes = AffordanceDataset.load(Path(folder) / "evaluation" / f"outcomes-{policy}.npz")
            own = load_predictor(Path(folder) / "maps" / f"{policy}.npz")
            deployed = load_map_metrics(Path(folder) / "maps" / "metrics.json")[policy].deployed
            tasks[task] = TaskScores(source=task in sources, n_test=len(test), episodes=len(outcomes),
                                     own_variant=deployed.variant,
                                     own=_score(own, test, outcomes, intents, confidence),
                                     cross=_score(cross, test, outcomes, intents, confidence))
        by_policy[policy] = CrossTaskMap(learner=learner, steps=int(selection["steps"]), validation_loss=loss,
                                         n_train=len(train), n_validation=len(val), tasks=tasks)
    result = CrossTaskResults(sources=tuple(sources), policies=tuple(policies), intents=tuple(intents),
                              confidence=confidence, map_seed=seed, by_policy=by_policy)
    write_json_atomic(out / "cross_task.json", result.to_json())
    return result


def _cell(c: CaseFigures) -> str:
    lo, hi = c.success_ci.lo, c.success_ci.hi
    if c.success_pct is None or lo is None or hi is None or c.discarded_pct is None:
        return f"- (0 of {c.drawn})"
    return f"{c.success_pct:.1f} [{lo:.1f}, {hi:.1f}] at {c.discarded_pct:.0f} %"


def format_cross_task(result: CrossTaskResults) -> str:
    """Markdown: per policy, each task's own MAP beside the cross-task one (AUC; success among
    accepted [interval] at % discarded, per intent)."""

    def auc(x: float | None) -> str:
        return "-" if x is None else f"{x:.3f}"

    lines = []
    for policy, e in result.by_policy.items():
        lines.append(f"\n**{policy}**: one MAP ({e.learner}, {e.steps} steps) on the train scenes of "
                     f"{' + '.join(result.sources)} ({e.n_train} TAGs), scored on each task's test scenes.\n")
        head = "| task | test TAGs | AUC own | AUC cross | " + " | ".join(
            f"{i} own | {i} cross" for i in result.intents) + " |"
        lines += [head, "|---|---|---|---|" + "---|---|" * len(result.intents)]
        order = [t for t in TASKS if t in e.tasks] + [t for t in e.tasks if t not in TASKS]
        for task in order:  # the paper's order (the JSON file sorts its keys)
            t = e.tasks[task]
            cells = [task + (" (source)" if t.source else ""), str(t.n_test), auc(t.own.auc), auc(t.cross.auc)]
            for i in result.intents:
                cells += [_cell(t.own.cases[i]), _cell(t.cross.cases[i])]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
