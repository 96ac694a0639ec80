"""Typed result records of the hook pipeline: what the evaluation hands the report, the
multi-task summary and the cross-task study, instead of string-keyed dicts.

Every record is a frozen dataclass with ``to_json()`` (the JSON the run folder's files hold)
and ``from_json()`` (reading such a file back, with the field names checked). The JSON form is
**version 1**, the form of ``evaluation/results.json`` and ``report/results.json`` since the
first release with guarantee cases (commit d1398e0): the records write exactly those keys, so
files written before read back and files written now are byte for byte what the dict code
wrote (tests/hooks/experiments/test_results.py). Version 1 files carry no version key; a later form will
write ``"format_version"`` and :meth:`EvaluationResults.from_json` will read both.

- :class:`Interval`: a two-sided interval in % (``[lo, hi]``; ``[None, None]`` when no episode
  supports one).
- :class:`SeedFigures`: one evaluation seed's (or one agent's) rates of a case.
- :class:`CaseFigures`: a case's counts, rates (% of executed, discarded % of drawn), their
  Clopper-Pearson intervals and NGOM means with normal half-widths
  (:func:`~domains.hooks.experiments.evaluation.summarise_case`).
- :class:`Guarantee`: a guarantee-mode case's threshold and its validation evidence.
- :class:`CaseResult`: one case of the evaluation: its name, policy, intent, figures, the
  scene-bootstrap interval, and where pooled over agent seeds its agents.
- :class:`EvaluationResults`: every case of a run (``evaluation/results.json``).
- :class:`HeldoutScores`: a MAP's scores on held-out label rates; :class:`VariantMetrics` a MAP
  variant's scores on test and validation scenes and how it was chosen; :class:`DeployedMap`
  the variant a run deploys; :class:`PolicyMaps` one policy's entry of ``maps/metrics.json``
  (:func:`load_map_metrics` reads the file).
- :class:`ReportResults`: ``report/results.json``, with the paper's figures of each case
  (:class:`PaperFigures`), each policy's risk-coverage curve (:class:`RiskCoverage`) and its
  MAP's calibration on the realised test episodes (:class:`TestCalibration` of
  :class:`HeadCalibration` per head).
- :class:`PolicyFigures`: a policy's (or one seed's) counts and rates on the held-out test TAGs
  in ``gam study agents``' ``results.json``.
- :class:`SignalResults`: ``gam study signal``'s ``signal/signal.json``, per policy a
  :class:`SignalPolicy` (the run's variants as :class:`VariantAUC`, the CNN as
  :class:`ConvVariant`, the :class:`PrivilegedCeiling` of :class:`FittedScores` per learner and
  the :class:`Repeatability` ceiling).
- :class:`ScaleResults`: ``gam study scale``'s ``scale/scale.json``, per policy a
  :class:`ScalePolicy` of :class:`ScaleSize` rows (each variant's :class:`FittedScores` and the
  :class:`ScaleFilters` of :class:`FilterCase` on the test labels) and its repeatability.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from domains.hooks.errors import InvalidConfigError

__all__ = ["FORMAT_VERSION", "CaseFigures", "CaseResult", "ConvVariant", "DeployedMap", "EvaluationResults",
           "FilterCase", "FittedScores", "Guarantee", "HeadCalibration", "HeldoutScores", "Interval", "PaperFigures",
           "PolicyFigures", "PolicyMaps", "PrivilegedCeiling", "Repeatability", "ReportResults", "RiskCoverage",
           "ScaleFilters", "ScalePolicy", "ScaleResults", "ScaleSize", "SeedFigures", "SignalPolicy", "SignalResults",
           "TestCalibration", "VariantAUC", "VariantMetrics", "load_map_metrics"]

FORMAT_VERSION = 1
"""The JSON form the records read and write (module docstring)."""


def _fields(record: str, data: Mapping[str, Any], required: Sequence[str], optional: Sequence[str] = ()) -> None:
    """``data`` is a JSON object with every ``required`` key and no key beyond ``optional``."""
    if not isinstance(data, Mapping):
        raise InvalidConfigError(f"{record}: expected a JSON object, got {type(data).__name__}")
    missing = [k for k in required if k not in data]
    unknown = sorted(set(data) - set(required) - set(optional))
    if missing or unknown:
        raise InvalidConfigError(f"{record} (format version {FORMAT_VERSION}): missing keys {missing}, unknown "
                                 f"keys {unknown}")


@dataclass(frozen=True)
class Interval:
    """A two-sided interval (in %, or points); both ends None when there is no evidence."""

    lo: float | None
    hi: float | None

    def to_json(self) -> list[float | None]:
        return [self.lo, self.hi]

    @classmethod
    def from_json(cls, value: Sequence[float | None] | None) -> Interval:
        if value is None:
            return cls(None, None)
        if len(value) != 2:
            raise InvalidConfigError(f"an interval is [lo, hi], got {list(value)!r}")
        return cls(value[0], value[1])

    def contains(self, x: float, tolerance: float = 0.0) -> bool:
        """``lo - tolerance <= x <= hi + tolerance`` (False for an empty interval)."""
        return self.lo is not None and self.hi is not None and self.lo - tolerance <= x <= self.hi + tolerance


@dataclass(frozen=True)
class SeedFigures:
    """One seed's (or, pooled over agent seeds, one agent's) figures of a case."""

    success_pct: float | None
    dropped_pct: float | None
    ngom_mean: float | None
    discarded_pct: float | None
    executed: int

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SeedFigures:
        names = [f.name for f in dataclasses.fields(cls)]
        _fields("per-seed figures", data, names)
        return cls(**{k: data[k] for k in names})


_INTERVALS = ("success_ci", "dropped_ci", "discarded_ci")
_OPTIONAL_FIGURES = ("ngom_rotation_mean", "ngom_rotation_ci_half")  # absent in results older than the figure


@dataclass(frozen=True)
class CaseFigures:
    """A case's counts and rates over the episodes it executed (``per_seed``: each seed's, or
    None where the case is reported without them)."""

    drawn: int
    executed: int
    discarded: int
    successes: int
    drops: int
    success_pct: float | None
    success_ci: Interval
    dropped_pct: float | None
    dropped_ci: Interval
    ngom_mean: float | None
    ngom_ci_half: float | None
    ngom_rotation_mean: float | None
    ngom_rotation_ci_half: float | None
    discarded_pct: float | None
    discarded_ci: Interval
    per_seed: tuple[SeedFigures, ...] | None = None

    def without_per_seed(self) -> CaseFigures:
        return dataclasses.replace(self, per_seed=None)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "per_seed":
                if v is not None:
                    out["per_seed"] = [s.to_json() for s in v]
            else:
                out[f.name] = v.to_json() if isinstance(v, Interval) else v
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CaseFigures:
        names = [f.name for f in dataclasses.fields(cls) if f.name != "per_seed"]
        values: dict[str, Any] = {k: (Interval.from_json(data.get(k)) if k in _INTERVALS else data.get(k))
                                  for k in names}
        per_seed = data.get("per_seed")
        return cls(**values, per_seed=None if per_seed is None else tuple(SeedFigures.from_json(s) for s in per_seed))

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The JSON keys of the figures (``per_seed`` excluded)."""
        return tuple(f.name for f in dataclasses.fields(cls) if f.name != "per_seed")


@dataclass(frozen=True)
class Guarantee:
    """A guarantee-mode case (``<policy>-G:<t>``): the target and confidence, the threshold on
    P(success) chosen on validation scenes (pooled over agent seeds: each agent's), its
    validation evidence, and whether the realised test success met the target.
    ``joint_confidence`` is the pooled case's (the union bound over its agents); ``pooled``
    says whether the case is pooled (its JSON then has ``joint_confidence``, possibly null).

    A drop-guarantee case (``<policy>-GD:<t>``, ``measurement`` "drop") keeps the TAGs whose
    P(drop) is at most its threshold: ``validation_rate`` is the drop rate of the kept
    validation episodes, ``validation_upper_bound`` its Clopper-Pearson upper bound (<= the
    target when a threshold passed; ``validation_lower_bound`` is None), ``met_on_test`` whether
    the realised test drop rate is <= the target, and ``test_difference_pct`` /
    ``test_difference_ci_scenes`` the kept episodes' drop rate minus every drawn episode's
    (points), with its paired scene-bootstrap interval. Its JSON has these four keys; a
    success guarantee's JSON is version 1's, without them."""

    target: float
    confidence: float
    threshold: float | tuple[float | None, ...] | None
    validation_episodes: int
    validation_accepted: int
    validation_rate: float | None
    validation_lower_bound: float | None
    met_on_test: bool | None
    joint_confidence: float | None = None
    pooled: bool = False
    measurement: str = "success"
    validation_upper_bound: float | None = None
    test_difference_pct: float | None = None
    test_difference_ci_scenes: Interval | None = None

    _DROP_KEYS: ClassVar[tuple[str, ...]] = ("measurement", "validation_upper_bound", "test_difference_pct",
                                             "test_difference_ci_scenes")

    def to_json(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name not in ("pooled", "joint_confidence", *self._DROP_KEYS)}
        if isinstance(self.threshold, tuple):
            out["threshold"] = list(self.threshold)
        if self.pooled:
            out["joint_confidence"] = self.joint_confidence
        if self.measurement != "success":
            out.update({k: getattr(self, k) for k in self._DROP_KEYS})
            ci = self.test_difference_ci_scenes
            out["test_difference_ci_scenes"] = None if ci is None else ci.to_json()
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Guarantee:
        required = ("target", "confidence", "threshold", "validation_episodes", "validation_accepted",
                    "validation_rate", "validation_lower_bound", "met_on_test")
        _fields("guarantee", data, required, ("joint_confidence", *cls._DROP_KEYS))
        thr = data["threshold"]
        ci = data.get("test_difference_ci_scenes")
        return cls(**{k: data[k] for k in required if k != "threshold"},
                   threshold=tuple(thr) if isinstance(thr, list) else thr,
                   joint_confidence=data.get("joint_confidence"), pooled="joint_confidence" in data,
                   measurement=data.get("measurement", "success"),
                   validation_upper_bound=data.get("validation_upper_bound"),
                   test_difference_pct=data.get("test_difference_pct"),
                   test_difference_ci_scenes=None if ci is None else Interval.from_json(ci))


_CASE_KEYS = ("name", "policy", "intent", "paper_threshold", "pooled_over")


@dataclass(frozen=True)
class CaseResult:
    """One case of the evaluation (:mod:`~domains.hooks.experiments.evaluation`): the policy
    unfiltered (``intent`` None) or filtered by an intent (or a guarantee target). ``agents``
    and ``per_agent``: a case pooled over agent seeds; ``agent`` and ``train_seed``: one
    agent's own case (``agent_cases``)."""

    name: str
    policy: str
    intent: str | None
    paper_threshold: bool
    pooled_over: str
    figures: CaseFigures
    success_ci_scenes: Interval
    agents: tuple[str, ...] | None = None
    per_agent: tuple[SeedFigures, ...] | None = None
    guarantee: Guarantee | None = None
    agent: str | None = None
    train_seed: int | None = None

    def for_agent(self, agent: str, train_seed: int | None) -> CaseResult:
        """This case as one agent's own (an ``agent_cases`` entry)."""
        return dataclasses.replace(self, agent=agent, train_seed=train_seed)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k) for k in _CASE_KEYS}
        if self.agents is not None:
            out["agents"] = list(self.agents)
        out.update(self.figures.to_json())
        if self.per_agent is not None:
            out["per_agent"] = [s.to_json() for s in self.per_agent]
        out["success_ci_scenes"] = self.success_ci_scenes.to_json()
        if self.guarantee is not None:
            out["guarantee"] = self.guarantee.to_json()
        if self.agent is not None:
            out["agent"] = self.agent
            out["train_seed"] = self.train_seed
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CaseResult:
        optional = ("agents", "per_agent", "per_seed", "success_ci_scenes", "guarantee", "agent", "train_seed",
                    *_OPTIONAL_FIGURES)
        required = (*_CASE_KEYS, *(k for k in CaseFigures.keys() if k not in _OPTIONAL_FIGURES))
        _fields(f"case {data.get('name')!r}" if isinstance(data, Mapping) else "case", data, required, optional)
        per_agent = data.get("per_agent")
        return cls(**{k: data[k] for k in _CASE_KEYS}, figures=CaseFigures.from_json(data),
                   success_ci_scenes=Interval.from_json(data.get("success_ci_scenes")),
                   agents=None if data.get("agents") is None else tuple(data["agents"]),
                   per_agent=None if per_agent is None else tuple(SeedFigures.from_json(s) for s in per_agent),
                   guarantee=None if data.get("guarantee") is None else Guarantee.from_json(data["guarantee"]),
                   agent=data.get("agent"), train_seed=data.get("train_seed"))


@dataclass(frozen=True)
class EvaluationResults:
    """Every case of a run's evaluation on its test scenes (``evaluation/results.json``, and
    ``report/results.json``'s ``evaluation``). ``agent_seeds`` and ``agent_cases``: with
    several training seeds per agent, each agent's own cases."""

    cases: tuple[CaseResult, ...]
    seeds: tuple[int, ...]
    n_test_tags: int
    n_test_scenes: int
    draws: int | None
    confidence: float
    checks: Mapping[str, float]
    agent_seeds: tuple[int, ...] | None = None
    agent_cases: tuple[CaseResult, ...] | None = None
    format_version: ClassVar[int] = FORMAT_VERSION

    def case(self, name: str) -> CaseResult:
        """The case called ``name``; an unknown name raises :class:`InvalidConfigError` listing them."""
        for c in self.cases:
            if c.name == name:
                return c
        raise InvalidConfigError(f"no case {name!r}; the cases are {[c.name for c in self.cases]}")

    @property
    def policies(self) -> tuple[str, ...]:
        """The policies of the cases, in order of first appearance."""
        return tuple(dict.fromkeys(c.policy for c in self.cases))

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"cases": [c.to_json() for c in self.cases], "seeds": list(self.seeds),
                               "n_test_tags": self.n_test_tags, "n_test_scenes": self.n_test_scenes,
                               "draws": self.draws, "confidence": self.confidence, "checks": dict(self.checks)}
        if self.agent_cases is not None:
            out["agent_seeds"] = None if self.agent_seeds is None else list(self.agent_seeds)
            out["agent_cases"] = [c.to_json() for c in self.agent_cases]
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> EvaluationResults:
        required = ("cases", "seeds", "n_test_tags", "n_test_scenes", "draws", "confidence")
        _fields("evaluation results", data, required, ("checks", "agent_seeds", "agent_cases"))
        agent_cases = data.get("agent_cases")
        return cls(cases=tuple(CaseResult.from_json(c) for c in data["cases"]), seeds=tuple(data["seeds"]),
                   n_test_tags=data["n_test_tags"], n_test_scenes=data["n_test_scenes"], draws=data["draws"],
                   confidence=data["confidence"], checks=dict(data.get("checks", {})),
                   agent_seeds=None if data.get("agent_seeds") is None else tuple(data["agent_seeds"]),
                   agent_cases=None if agent_cases is None else tuple(CaseResult.from_json(c) for c in agent_cases))

    @classmethod
    def load(cls, path: str | Path) -> EvaluationResults:
        """The results a JSON file holds (``evaluation/results.json``)."""
        return cls.from_json(json.loads(Path(path).read_text(encoding="utf-8")))


@dataclass(frozen=True)
class HeldoutScores:
    """A MAP's scores against held-out label rates
    (:func:`~domains.hooks.experiments.map_training.heldout_metrics`): success BCE and AUC
    (None when the held-out TAGs are all one class), drop BCE, NGOM mean absolute error (m)."""

    success_bce: float
    success_auc: float | None
    drop_bce: float
    ngom_mae: float

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> HeldoutScores:
        names = [f.name for f in dataclasses.fields(cls)]
        return cls(**{k: data[k] for k in names})


_SCORES = ("success_bce", "success_auc", "drop_bce", "ngom_mae")


@dataclass(frozen=True)
class VariantMetrics:
    """One MAP variant of a policy (``pose+latent``, ``gb:pose`` ...; or the ``constant``
    baseline): its scores on the test and the validation scenes and, for a fitted variant, how
    its length was chosen (``selection``: steps, the validation loss per length, learner), its
    file in ``maps/``, learner and input width."""

    test: HeldoutScores
    validation: HeldoutScores
    selection: Mapping[str, Any] | None = None
    file: str | None = None
    learner: str | None = None
    n_features: int | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {**self.test.to_json(), "validation": self.validation.to_json()}
        for k in ("selection", "file", "learner", "n_features"):
            if getattr(self, k) is not None:
                out[k] = dict(self.selection or {}) if k == "selection" else getattr(self, k)
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> VariantMetrics:
        _fields("MAP variant", data, (*_SCORES, "validation"), ("selection", "file", "learner", "n_features"))
        return cls(test=HeldoutScores.from_json(data), validation=HeldoutScores.from_json(data["validation"]),
                   selection=data.get("selection"), file=data.get("file"), learner=data.get("learner"),
                   n_features=data.get("n_features"))


@dataclass(frozen=True)
class DeployedMap:
    """The variant a policy's filters use (``maps/<policy>.npz``): the pose + latent variant
    with the lowest validation loss among the ``candidates``."""

    variant: str
    learner: str
    file: str
    validation_loss: float
    candidates: Mapping[str, float]

    def to_json(self) -> dict[str, Any]:
        return {"variant": self.variant, "learner": self.learner, "file": self.file,
                "validation_loss": self.validation_loss, "candidates": dict(self.candidates)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> DeployedMap:
        keys = ("variant", "learner", "file", "validation_loss", "candidates")
        _fields("deployed MAP", data, keys)
        return cls(**{k: data[k] for k in keys})


_POLICY_COUNTS = ("n_train", "n_validation", "n_test", "train_scenes", "test_scenes")


@dataclass(frozen=True)
class PolicyMaps:
    """One policy's entry of ``maps/metrics.json``: its split sizes, the ``constant`` baseline,
    every fitted variant (in the file's order) and the deployed one."""

    n_train: int
    n_validation: int
    n_test: int
    train_scenes: int
    test_scenes: int
    constant: VariantMetrics
    variants: Mapping[str, VariantMetrics]
    deployed: DeployedMap

    @property
    def files(self) -> tuple[str, ...]:
        """Every MAP file of the policy in ``maps/`` (each variant's and the deployed one)."""
        return (*(v.file for v in self.variants.values() if v.file is not None), self.deployed.file)

    def to_json(self) -> dict[str, Any]:
        return {**{k: getattr(self, k) for k in _POLICY_COUNTS}, "constant": self.constant.to_json(),
                **{name: v.to_json() for name, v in self.variants.items()}, "deployed": self.deployed.to_json()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PolicyMaps:
        _fields("policy MAPs", data, (*_POLICY_COUNTS, "constant", "deployed"),
                tuple(k for k, v in data.items() if isinstance(v, Mapping)))
        variants = {k: VariantMetrics.from_json(v) for k, v in data.items()
                    if isinstance(v, Mapping) and k not in ("constant", "deployed")}
        return cls(**{k: data[k] for k in _POLICY_COUNTS}, constant=VariantMetrics.from_json(data["constant"]),
                   variants=variants, deployed=DeployedMap.from_json(data["deployed"]))


def load_map_metrics(path: str | Path) -> dict[str, PolicyMaps]:
    """``maps/metrics.json``: per policy instance its :class:`PolicyMaps`."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    if not isinstance(data, Mapping):
        raise InvalidConfigError(f"{str(path)!r} holds a JSON {type(data).__name__}, expected an object of policies")
    return {p: PolicyMaps.from_json(m) for p, m in data.items()}


@dataclass(frozen=True)
class PaperFigures:
    """The paper's Fig. 7/8 figures of one case on one task (``report/results.json``'s
    ``paper``): success, dropped and discarded in %, NGOM in m + quaternion units."""

    success_pct: float
    dropped_pct: float
    ngom: float
    discarded_pct: float

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PaperFigures:
        names = [f.name for f in dataclasses.fields(cls)]
        _fields("paper figures", data, names)
        return cls(**{k: data[k] for k in names})

    def figure(self, name: str) -> float | None:
        """A figure by its name (None for one the paper does not give, e.g. ``ngom_rotation``)."""
        return getattr(self, name, None) if name in {f.name for f in dataclasses.fields(self)} else None


_CURVE = ("threshold", "coverage", "success_pct", "dropped_pct", "ngom_mean")


@dataclass(frozen=True)
class RiskCoverage:
    """A policy's risk-coverage curve on its test episodes
    (:func:`~domains.hooks.experiments.report.risk_coverage`): per point the threshold, the
    accepted fraction and the realised success %, dropped % and mean NGOM (m) among the accepted."""

    ranked_by: str
    episodes: int
    threshold: tuple[float, ...]
    coverage: tuple[float, ...]
    success_pct: tuple[float, ...]
    dropped_pct: tuple[float, ...]
    ngom_mean: tuple[float, ...]

    def to_json(self) -> dict[str, Any]:
        return {"ranked_by": self.ranked_by, "episodes": self.episodes, **{k: list(getattr(self, k)) for k in _CURVE}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RiskCoverage:
        _fields("risk-coverage curve", data, ("ranked_by", "episodes", *_CURVE))
        return cls(ranked_by=data["ranked_by"], episodes=data["episodes"], **{k: tuple(data[k]) for k in _CURVE})


@dataclass(frozen=True)
class HeadCalibration:
    """One probability head's calibration against the realised test outcomes: ECE, Brier,
    AUC (None when the outcomes are all one class), the mean prediction and the realised rate."""

    ece: float
    brier: float
    auc: float | None
    mean_predicted: float
    realised: float

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> HeadCalibration:
        names = [f.name for f in dataclasses.fields(cls)]
        _fields("head calibration", data, names)
        return cls(**{k: data[k] for k in names})


@dataclass(frozen=True)
class TestCalibration:
    """A policy's MAP against its realised test episodes (``report/results.json``'s
    ``test_calibration``): the episode count and each probability head's scores (success, drop)."""

    __test__: ClassVar[bool] = False  # not a pytest test class

    episodes: int
    heads: Mapping[str, HeadCalibration]

    def to_json(self) -> dict[str, Any]:
        return {"episodes": self.episodes, **{h: c.to_json() for h, c in self.heads.items()}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> TestCalibration:
        if not isinstance(data, Mapping) or "episodes" not in data:
            raise InvalidConfigError(f"test calibration (format version {FORMAT_VERSION}): expected an object with "
                                     f"episodes, got {data!r}")
        return cls(episodes=data["episodes"],
                   heads={h: HeadCalibration.from_json(c) for h, c in data.items() if h != "episodes"})


_REPORT_KEYS = ("config", "evaluation", "map", "paper", "figures", "stage_seconds")
_REPORT_SINCE_CURVES = ("risk_coverage", "test_calibration")  # absent in reports older than commit 6d3fec8


@dataclass(frozen=True)
class ReportResults:
    """``report/results.json``: the run's configuration (its JSON, :meth:`run_config` reads it),
    the evaluation, the MAP metrics, the paper's figures for the task (None where the paper has
    none), the figure files, the risk-coverage curves, the test-scene calibration and each
    stage's seconds. What the multi-task summary reads of each task. A report older than the
    curves (commit 6d3fec8) reads with no ``risk_coverage`` or ``test_calibration`` (empty)."""

    config: Mapping[str, Any]
    evaluation: EvaluationResults
    map: Mapping[str, PolicyMaps]
    paper: Mapping[str, PaperFigures] | None
    figures: tuple[str, ...]
    risk_coverage: Mapping[str, RiskCoverage]
    test_calibration: Mapping[str, TestCalibration]
    stage_seconds: Mapping[str, float | None]
    format_version: ClassVar[int] = FORMAT_VERSION

    def run_config(self) -> Any:
        """The run's :class:`~domains.hooks.experiments.config.RunConfig`."""
        from domains.hooks.experiments.config import RunConfig

        return RunConfig(**self.config)

    def paper_figure(self, case: str, name: str) -> float | None:
        """The paper's figure ``name`` of ``case`` (None where the paper gives none)."""
        figures = None if self.paper is None else self.paper.get(case)
        return None if figures is None else figures.figure(name)

    def to_json(self) -> dict[str, Any]:
        return {"config": dict(self.config), "evaluation": self.evaluation.to_json(),
                "map": {p: m.to_json() for p, m in self.map.items()},
                "paper": None if self.paper is None else {c: f.to_json() for c, f in self.paper.items()},
                "figures": list(self.figures), "risk_coverage": {p: c.to_json() for p, c in self.risk_coverage.items()},
                "test_calibration": {p: c.to_json() for p, c in self.test_calibration.items()},
                "stage_seconds": dict(self.stage_seconds)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ReportResults:
        _fields("report results", data, _REPORT_KEYS, _REPORT_SINCE_CURVES)
        paper = data["paper"]
        return cls(config=dict(data["config"]), evaluation=EvaluationResults.from_json(data["evaluation"]),
                   map={p: PolicyMaps.from_json(m) for p, m in data["map"].items()},
                   paper=None if paper is None else {c: PaperFigures.from_json(f) for c, f in paper.items()},
                   figures=tuple(data["figures"]),
                   risk_coverage={p: RiskCoverage.from_json(c) for p, c in data.get("risk_coverage", {}).items()},
                   test_calibration={p: TestCalibration.from_json(c)
                                     for p, c in data.get("test_calibration", {}).items()},
                   stage_seconds=dict(data["stage_seconds"]))

    @classmethod
    def load(cls, path: str | Path) -> ReportResults:
        """The results a run's ``report/results.json`` holds."""
        return cls.from_json(json.loads(Path(path).read_text(encoding="utf-8")))


@dataclass(frozen=True)
class PolicyFigures:
    """A policy's episodes on the held-out test TAGs in ``gam study agents``
    (``study-agents/results.json``, per policy and per training seed): counts, success and
    dropped % with their Clopper-Pearson intervals, the NGOM mean (m) with its normal half-width."""

    episodes: int
    successes: int
    success_pct: float
    success_ci: Interval
    drops: int
    dropped_pct: float
    dropped_ci: Interval
    ngom_mean: float
    ngom_ci_half: float | None

    def to_json(self) -> dict[str, Any]:
        return {f.name: (v.to_json() if isinstance(v := getattr(self, f.name), Interval) else v)
                for f in dataclasses.fields(self)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PolicyFigures:
        names = [f.name for f in dataclasses.fields(cls)]
        _fields("policy figures", data, names, ("seed", "per_seed", "kind"))
        return cls(episodes=data["episodes"], successes=data["successes"], success_pct=data["success_pct"],
                   success_ci=Interval.from_json(data["success_ci"]), drops=data["drops"],
                   dropped_pct=data["dropped_pct"], dropped_ci=Interval.from_json(data["dropped_ci"]),
                   ngom_mean=data["ngom_mean"], ngom_ci_half=data["ngom_ci_half"])


# -- the signal and scale studies (signal/signal.json, scale/scale.json) ---------------------
_REPEATABILITY = ("policy", "n_tags", "k", "sigma_position_m", "sigma_rotation_rad", "seed", "rows",
                  "success_rate_perturbed", "success_rate_label", "flip_fraction", "label_agreement",
                  "mean_tag_variance", "repeatability_auc", "repeatability_auc_vs_label", "perturbed_success")


@dataclass(frozen=True)
class Repeatability:
    """The repeatability ceiling of one policy
    (:func:`~domains.hooks.experiments.signal.repeatability`): the settings (TAGs, perturbed
    rollouts ``k`` per TAG, the perturbation's sigmas, seed, rows), the success rate perturbed
    and of the labels, the fraction of TAGs whose outcomes flip, the agreement with the labels,
    the mean per-TAG variance, the leave-one-out AUC and the AUC against the labels, and every
    perturbed success (n, k). ``agent_sha256``: the labelling agent's weights, recorded by the
    scale study (``records_agent``; its JSON then has the key)."""

    policy: str
    n_tags: int
    k: int
    sigma_position_m: float
    sigma_rotation_rad: float
    seed: int
    rows: tuple[int, ...]
    success_rate_perturbed: float
    success_rate_label: float
    flip_fraction: float
    label_agreement: float
    mean_tag_variance: float
    repeatability_auc: float | None
    repeatability_auc_vs_label: float | None
    perturbed_success: tuple[tuple[float, ...], ...]
    agent_sha256: str | None = None
    records_agent: bool = False

    def to_json(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in _REPEATABILITY}
        out["rows"] = list(self.rows)
        out["perturbed_success"] = [list(r) for r in self.perturbed_success]
        if self.records_agent:
            out["agent_sha256"] = self.agent_sha256
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Repeatability:
        _fields("repeatability", data, _REPEATABILITY, ("agent_sha256",))
        values = {k: data[k] for k in _REPEATABILITY}
        try:
            values["rows"] = tuple(int(r) for r in data["rows"])
            values["perturbed_success"] = tuple(tuple(float(x) for x in r) for r in data["perturbed_success"])
        except (TypeError, ValueError) as err:
            raise InvalidConfigError(f"repeatability: rows and perturbed_success must be lists of numbers ({err})") \
                from None
        return cls(**values, agent_sha256=data.get("agent_sha256"), records_agent="agent_sha256" in data)


def _scores_of(record: str, data: Mapping[str, Any], extra: Sequence[str]) -> HeldoutScores:
    _fields(record, data, (*_SCORES, *extra))
    return HeldoutScores.from_json(data)


@dataclass(frozen=True)
class FittedScores:
    """A MAP a study fitted (a privileged learner, a variant at one train size): its scores on
    the test scenes and the steps its length selection chose."""

    scores: HeldoutScores
    steps: int

    def to_json(self) -> dict[str, Any]:
        return {**self.scores.to_json(), "steps": self.steps}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> FittedScores:
        return cls(scores=_scores_of("fitted MAP", data, ("steps",)), steps=data["steps"])


@dataclass(frozen=True)
class VariantAUC:
    """A MAP variant of the run beside the signal study's ceilings: its success AUC on the test
    and on the validation scenes (None where those TAGs are all one class)."""

    success_auc: float | None
    validation_auc: float | None

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> VariantAUC:
        _fields("variant AUC", data, ("success_auc", "validation_auc"))
        return cls(success_auc=data["success_auc"], validation_auc=data["validation_auc"])


@dataclass(frozen=True)
class ConvVariant:
    """The signal study's CNN-encoder MAP of a policy
    (:func:`~domains.hooks.experiments.signal.conv_variant`): its scores on the test and the
    validation scenes, the step its early stopping chose and its settings (JSON)."""

    test: HeldoutScores
    validation: HeldoutScores
    best_step: int
    settings: Mapping[str, Any]

    def to_json(self) -> dict[str, Any]:
        return {**self.test.to_json(), "validation": self.validation.to_json(), "best_step": self.best_step,
                "settings": dict(self.settings)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ConvVariant:
        test = _scores_of("CNN variant", data, ("validation", "best_step", "settings"))
        return cls(test=test, validation=HeldoutScores.from_json(data["validation"]), best_step=data["best_step"],
                   settings=dict(data["settings"]))


@dataclass(frozen=True)
class PrivilegedCeiling:
    """The privileged MAP of a policy (pose + simulator truth,
    :func:`~domains.hooks.experiments.signal.privileged_ceiling`): its input width and, per
    learner (``mlp``, ``gb`` ...), its test scores."""

    n_features: int
    learners: Mapping[str, FittedScores]

    def to_json(self) -> dict[str, Any]:
        return {"n_features": self.n_features, **{k: v.to_json() for k, v in self.learners.items()}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PrivilegedCeiling:
        _fields("privileged MAP", data, ("n_features",), tuple(k for k in data if k != "n_features"))
        return cls(n_features=data["n_features"],
                   learners={k: FittedScores.from_json(v) for k, v in data.items() if k != "n_features"})

    def auc(self, learner: str) -> float | None:
        """The test success AUC of ``learner``'s privileged MAP (None if not fitted or undefined)."""
        fitted = self.learners.get(learner)
        return None if fitted is None else fitted.scores.success_auc


_SIGNAL_POLICY = ("n_test", "deployed", "variants", "privileged", "repeatability")


@dataclass(frozen=True)
class SignalPolicy:
    """One policy of ``gam study signal``: its test TAGs, the deployed variant, every MAP
    variant of the run (and the CNN) by its AUCs, the CNN variant in full (None in studies older
    than it, commit c00c8b9), the privileged ceiling and the repeatability ceiling."""

    n_test: int
    deployed: str
    variants: Mapping[str, VariantAUC]
    conv: ConvVariant | None
    privileged: PrivilegedCeiling
    repeatability: Repeatability

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"n_test": self.n_test, "deployed": self.deployed,
                               "variants": {k: v.to_json() for k, v in self.variants.items()}}
        if self.conv is not None:
            out["conv"] = self.conv.to_json()
        out["privileged"] = self.privileged.to_json()
        out["repeatability"] = self.repeatability.to_json()
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SignalPolicy:
        _fields("signal policy", data, _SIGNAL_POLICY, ("conv",))
        conv = data.get("conv")
        return cls(n_test=data["n_test"], deployed=data["deployed"],
                   variants={k: VariantAUC.from_json(v) for k, v in data["variants"].items()},
                   conv=None if conv is None else ConvVariant.from_json(conv),
                   privileged=PrivilegedCeiling.from_json(data["privileged"]),
                   repeatability=Repeatability.from_json(data["repeatability"]))


@dataclass(frozen=True)
class SignalResults:
    """``signal/signal.json`` (``gam study signal``): the run folder's name, its task and each
    studied policy's :class:`SignalPolicy`."""

    run: str
    task: str
    policies: Mapping[str, SignalPolicy]
    format_version: ClassVar[int] = FORMAT_VERSION

    def to_json(self) -> dict[str, Any]:
        return {"run": self.run, "task": self.task, "policies": {p: e.to_json() for p, e in self.policies.items()}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SignalResults:
        _fields("signal results", data, ("run", "task", "policies"))
        return cls(run=data["run"], task=data["task"],
                   policies={p: SignalPolicy.from_json(e) for p, e in data["policies"].items()})

    @classmethod
    def load(cls, path: str | Path) -> SignalResults:
        """The results a ``signal.json`` holds."""
        return cls.from_json(json.loads(Path(path).read_text(encoding="utf-8")))


_BUDGET = ("threshold", "validation_discarded_pct")


@dataclass(frozen=True)
class FilterCase:
    """One filter case of the scale study on a size's test labels: the case's figures
    (:class:`CaseFigures` without per-seed figures), the scene-bootstrap interval of its
    success (None in studies older than it, commit 93a9aec) and, for a discard-budget case
    (``I@discard<=b``), the threshold set on the validation scenes and the validation fraction
    it discarded (%)."""

    figures: CaseFigures
    success_scene_ci: Interval | None = None
    threshold: float | None = None
    validation_discarded_pct: float | None = None

    def to_json(self) -> dict[str, Any]:
        out = self.figures.to_json()
        if self.success_scene_ci is not None:
            out["success_scene_ci"] = self.success_scene_ci.to_json()
        for k in _BUDGET:
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> FilterCase:
        _fields("filter case", data, tuple(k for k in CaseFigures.keys() if k not in _OPTIONAL_FIGURES),
                (*_OPTIONAL_FIGURES, "success_scene_ci", *_BUDGET))
        ci = data.get("success_scene_ci")
        return cls(figures=CaseFigures.from_json(data), success_scene_ci=None if ci is None else Interval.from_json(ci),
                   threshold=data.get("threshold"), validation_discarded_pct=data.get("validation_discarded_pct"))


@dataclass(frozen=True)
class ScaleFilters:
    """The filter cases of one train size (deterministic policies only): the deployable
    variant that filters and each case by name, in order (``unfiltered`` first)."""

    deployed: str
    cases: Mapping[str, FilterCase]

    def to_json(self) -> dict[str, Any]:
        return {"deployed": self.deployed, **{k: c.to_json() for k, c in self.cases.items()}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ScaleFilters:
        _fields("scale filters", data, ("deployed",), tuple(k for k in data if k != "deployed"))
        return cls(deployed=data["deployed"],
                   cases={k: FilterCase.from_json(v) for k, v in data.items() if k != "deployed"})


_SIZE_KEYS = ("size", "n_train", "train_scenes")


@dataclass(frozen=True)
class ScaleSize:
    """One train size of the scale study: the size asked for, the train TAGs and scenes taken,
    every fitted variant (``pose``, ``gb:pose+latent``, ``cnn:pose+latent``, ``privileged`` ...,
    in fitting order) and the filter cases (None for a stochastic policy)."""

    size: int
    n_train: int
    train_scenes: int
    variants: Mapping[str, FittedScores]
    filters: ScaleFilters | None = None

    def auc(self, variant: str) -> float | None:
        """The test success AUC of ``variant`` (None where not fitted or undefined)."""
        fitted = self.variants.get(variant)
        return None if fitted is None else fitted.scores.success_auc

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k) for k in _SIZE_KEYS}
        out.update({k: v.to_json() for k, v in self.variants.items()})
        if self.filters is not None:
            out["filters"] = self.filters.to_json()
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ScaleSize:
        _fields("scale size", data, _SIZE_KEYS, tuple(k for k in data if isinstance(data[k], Mapping)))
        filters = data.get("filters")
        return cls(**{k: data[k] for k in _SIZE_KEYS},
                   variants={k: FittedScores.from_json(v) for k, v in data.items()
                             if isinstance(v, Mapping) and k != "filters"},
                   filters=None if filters is None else ScaleFilters.from_json(filters))


_SCALE_POLICY = ("n_validation", "n_test", "test_scenes", "success_rate_test", "sizes")


@dataclass(frozen=True)
class ScalePolicy:
    """One policy of ``gam study scale``: its validation and test TAGs, test scenes, test
    success rate, every train size and, with ``--repeatability``, its repeatability ceiling."""

    n_validation: int
    n_test: int
    test_scenes: int
    success_rate_test: float
    sizes: tuple[ScaleSize, ...]
    repeatability: Repeatability | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k) for k in _SCALE_POLICY}
        out["sizes"] = [s.to_json() for s in self.sizes]
        if self.repeatability is not None:
            out["repeatability"] = self.repeatability.to_json()
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ScalePolicy:
        _fields("scale policy", data, _SCALE_POLICY, ("repeatability",))
        rep = data.get("repeatability")
        return cls(**{k: data[k] for k in _SCALE_POLICY if k != "sizes"},
                   sizes=tuple(ScaleSize.from_json(s) for s in data["sizes"]),
                   repeatability=None if rep is None else Repeatability.from_json(rep))


_SCALE_KEYS = ("task", "tags", "agents_from", "seed", "label_seed", "map_seed", "learners", "policies")
_SCALE_SINCE_CONV = ("conv", "privileged")  # absent in studies older than commit 659454b (neither was fitted)


@dataclass(frozen=True)
class ScaleResults:
    """``scale/scale.json`` (``gam study scale``): the task, the TAGs, the run whose agents and
    settings labelled them, the study's seed, the label and MAP seeds, the learners, whether the
    CNN and the privileged ceiling were fitted (the CNN's settings where it was) and each
    policy's :class:`ScalePolicy`. A study older than the CNN (commit 659454b) reads with
    ``conv`` and ``privileged`` False."""

    task: str
    tags: int
    agents_from: str
    seed: int
    label_seed: int
    map_seed: int
    learners: tuple[str, ...]
    conv: bool
    privileged: bool
    policies: Mapping[str, ScalePolicy]
    conv_settings: Mapping[str, Any] | None = None
    format_version: ClassVar[int] = FORMAT_VERSION

    def variants(self) -> list[str]:
        """Every fitted variant's name, in order of first appearance over policies and sizes."""
        names: list[str] = []
        for e in self.policies.values():
            for row in e.sizes:
                names += [k for k in row.variants if k not in names]
        return names

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k) for k in _SCALE_KEYS if k != "policies"}
        out["learners"] = list(self.learners)
        out.update(conv=self.conv, privileged=self.privileged,
                   policies={p: e.to_json() for p, e in self.policies.items()})
        if self.conv_settings is not None:
            out["conv_settings"] = dict(self.conv_settings)
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ScaleResults:
        _fields("scale results", data, _SCALE_KEYS, (*_SCALE_SINCE_CONV, "conv_settings"))
        settings = data.get("conv_settings")
        return cls(**{k: data[k] for k in _SCALE_KEYS if k not in ("learners", "policies")},
                   learners=tuple(data["learners"]), conv=bool(data.get("conv", False)),
                   privileged=bool(data.get("privileged", False)),
                   policies={p: ScalePolicy.from_json(e) for p, e in data["policies"].items()},
                   conv_settings=None if settings is None else dict(settings))

    @classmethod
    def load(cls, path: str | Path) -> ScaleResults:
        """The results a ``scale.json`` holds."""
        return cls.from_json(json.loads(Path(path).read_text(encoding="utf-8")))
