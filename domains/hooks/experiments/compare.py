"""``gam study compare``: which policy beats which, on the same held-out test TAGs of a finished run.

Reads nothing but what the evaluate stage left in ``runs/NAME/evaluation/``: the realised
outcomes ``outcomes-<instance>.npz`` of every labelled policy instance (``SLM``, ``RandomCM``,
``FixedCM``, ``CM``, ``CM.1``, ``CM.2``, ... :meth:`~domains.hooks.experiments.config.RunConfig.instances`:
``<policy>.<k>`` is the (k+1)-th training seed of an agent) and ``results.json`` (its
evaluation seeds and confidence, and which instances its cases cover). Nothing is rolled out.

Per policy instance (each training seed of a compared policy, and each reference) a row: its
test TAGs and scenes, its episodes, success % and dropped % with two-sided Clopper-Pearson
intervals at ``confidence`` (:func:`affordance.statistics.binomial_interval`, as the
evaluation's). The episodes counted are those of the outcomes file, which are exactly those the
evaluation's unfiltered case counts: a deterministic policy (SLM, a greedy agent, FixedCM,
AffSeq) repeats the same episode on every evaluation seed and its file holds each distinct TAG
once ("distinct TAGs"); a stochastic one (RandomCM) has one episode per TAG per evaluation seed
("seeds"). A row's rate, successes over episodes, is therefore the evaluation's figure for that
instance; with every TAG drawn on every seed (``evaluate.draws`` unset) it is also the mean over
TAGs of each TAG's mean over its episodes. A policy with several training seeds also gets a
pooled row ("CM (pooled)"): every seed's episodes counted, as the evaluation's case pooled over
agent seeds does (the agents share the test TAGs, so its binomial interval is somewhat
optimistic). A reference with several instances enters the comparisons through its pooled row.

Per pair A vs B, in points of the measurement (``success``, or ``drop`` with ``--measurement
drop``): the paired difference over the TAGs both executed, the mean over those TAGs of A's
per-TAG mean outcome minus B's, with a percentile interval at ``confidence`` from resampling
whole test scenes with replacement (:func:`~domains.hooks.experiments.evaluation.paired_scene_bootstrap`,
``resamples`` resamples from ``bootstrap_seed``; the TAGs of a scene share its tangle). The
pairs: every instance of every compared policy, and its pooled row, against every reference;
and every two compared policies at the same training-seed index (``AffSeq.k`` vs ``CM.k``) and
pooled. Two booleans judge each pair (issue 24): ``clears_paired``, the paired interval excludes
0 (``paired_sign`` says which side: ``higher`` when A's rate is above B's), and
``intervals_disjoint``, the two rows' Clopper-Pearson intervals do not overlap (``disjoint_sign``
likewise). The paired test removes the between-TAG spread the two separate intervals carry, so
it clears more often; disjoint intervals are the stricter bar.

Writes ``runs/NAME/compare/compare.json`` and ``compare.md`` (the table and one verdict line per
pair, e.g. ``CM.1 vs RandomCM: +4.4 [+0.9, +7.8] points, paired clears (CM.1 higher); CP intervals
overlap``). An outcomes file of an instance the run's ``results.json`` does not cover (left by an
earlier evaluation of the folder with other policies) or made with other evaluation seeds is
used, and named in the notes.

    gam study compare --run runs/NAME [--policies AffSeq,CM] [--references RandomCM,FixedCM]
                      [--measurement drop] [--bootstrap-seed 0] [--resamples 2000]
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from affordance import AffordanceDataset
from affordance.atomic import write_json_atomic, write_text_atomic
from affordance.measurements import measurement_index
from affordance.statistics import binomial_interval
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.evaluation import paired_scene_bootstrap
from domains.hooks.experiments.results import Interval

__all__ = ["COMPARE_MEASUREMENTS", "DEFAULT_REFERENCES", "OUTPUT", "CompareResults", "PairResult", "PolicyRow",
           "compare_outcomes", "evaluated_instances", "format_compare", "group_instances", "outcome_instances",
           "pooled_name", "resolve_policies", "study_compare"]

OUTPUT = "compare"
"""The folder the study writes in the run folder."""

COMPARE_MEASUREMENTS = ("success", "drop")
"""What a comparison can be of (``--measurement``)."""

DEFAULT_REFERENCES = ("RandomCM", "FixedCM")
"""The references when ``--references`` is not given (those with outcomes in the run)."""

_PREFIX, _SUFFIX = "outcomes-", ".npz"


def outcome_instances(run: str | Path) -> tuple[str, ...]:
    """The policy instances with an outcomes file in ``run/evaluation`` (sorted names); a folder
    without any raises :class:`InvalidConfigError` naming what is missing."""
    ev = Path(run) / "evaluation"
    names = sorted(p.name[len(_PREFIX):-len(_SUFFIX)] for p in ev.glob(f"{_PREFIX}*{_SUFFIX}")) if ev.is_dir() else []
    if not names:
        raise InvalidConfigError(f"--run {str(run)!r} has no evaluation outputs (no {ev}/{_PREFIX}<policy>{_SUFFIX}; "
                                 "finish the run's evaluate stage with gam run)")
    return tuple(names)


def _split(name: str) -> tuple[str, int]:
    """``CM.2`` -> ("CM", 2); ``CM`` -> ("CM", 0)."""
    head, dot, tail = name.rpartition(".")
    if dot and head and tail.isdigit() and not tail.startswith("0"):
        return head, int(tail)
    return name, 0


def group_instances(names: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """Instance names by policy, each policy's in training-seed order (``CM``, ``CM.1``, ``CM.2``)."""
    groups: dict[str, list[tuple[int, str]]] = {}
    for n in names:
        policy, k = _split(n)
        groups.setdefault(policy, []).append((k, n))
    return {p: tuple(n for _, n in sorted(v)) for p, v in groups.items()}


def resolve_policies(run: str | Path, policies: Sequence[str] | None, references: Sequence[str] | None,
                     label_policies: Sequence[str] | None = None) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The compared policies and the references, checked against the run's outcomes files: a
    name that is not a policy with outcomes raises :class:`InvalidConfigError` listing the run's
    instances. Defaults: references :data:`DEFAULT_REFERENCES` present in the run; policies
    every agent-type policy (:data:`~domains.hooks.experiments.config.AGENTS`) of
    ``label_policies`` (the run's ``label.policies``) with outcomes that is not a reference."""
    from domains.hooks.experiments.config import AGENTS

    instances = outcome_instances(run)
    groups = group_instances(instances)

    def known(names: Sequence[str], flag: str) -> tuple[str, ...]:
        bad = [n for n in names if n not in groups]
        if bad:
            seeds = [n for n in bad if _split(n)[0] in groups]
            hint = (f" ({', '.join(seeds)}: a training seed's instance; name its policy, whose seeds are "
                    "compared each and pooled)" if seeds else "")
            raise InvalidConfigError(f"--{flag} {','.join(names)}: {', '.join(bad)} is not a policy with outcomes in "
                                     f"{Path(run) / 'evaluation'}{hint}; the run's instances are "
                                     f"{', '.join(instances)}, its policies {', '.join(groups)}")
        if len(set(names)) != len(names):
            raise InvalidConfigError(f"--{flag} {','.join(names)}: a policy is named twice")
        return tuple(names)

    refs = known(references, "references") if references is not None else tuple(
        r for r in DEFAULT_REFERENCES if r in groups)
    if policies is not None:
        chosen = known(policies, "policies")
    else:
        chosen = tuple(p for p in (label_policies or ()) if p in AGENTS and p in groups and p not in refs)
        if not chosen:
            raise InvalidConfigError(f"--run {str(run)!r}: no agent-type policy of the run's label.policies "
                                     f"({', '.join(label_policies or ()) or 'none'}) has outcomes beside the "
                                     f"references {', '.join(refs) or 'none'}; name them with --policies (the "
                                     f"run's policies: {', '.join(groups)})")
    both = [p for p in chosen if p in refs]
    if both:
        raise InvalidConfigError(f"{', '.join(both)} is named by both --policies and --references")
    return chosen, refs


@dataclass(frozen=True)
class _Tags:
    """One row's evidence: its distinct TAG rows (sorted), their scenes, each TAG's mean outcome
    per measurement over its episodes, and the episode counts."""

    rows: np.ndarray  # (t,) int
    scenes: np.ndarray  # (t,)
    means: Mapping[str, np.ndarray]  # measurement -> (t,)
    episodes: int
    counts: Mapping[str, int]  # measurement -> episodes with outcome 1


def _tags(label: str, rows: np.ndarray, scenes: np.ndarray, values: Mapping[str, np.ndarray]) -> _Tags:
    rows = np.asarray(rows, dtype=np.int64)
    scenes = np.asarray(scenes)
    if rows.ndim != 1 or rows.size == 0 or scenes.shape != rows.shape:
        raise InvalidConfigError(f"{label}: expected equal, non-empty (n,) TAG rows and scenes, got {rows.shape} "
                                 f"and {scenes.shape}")
    u, inv = np.unique(rows, return_inverse=True)
    per_tag = np.empty(u.size, dtype=scenes.dtype)
    per_tag[inv] = scenes
    if not np.array_equal(per_tag[inv], scenes):
        bad = int(rows[np.flatnonzero(per_tag[inv] != scenes)[0]])
        raise InvalidConfigError(f"{label}: TAG row {bad} has episodes in two scenes (a damaged outcomes file)")
    n = np.bincount(inv, minlength=u.size).astype(float)
    means = {m: np.bincount(inv, weights=np.asarray(v, dtype=float), minlength=u.size) / n for m, v in values.items()}
    return _Tags(rows=u, scenes=per_tag, means=means, episodes=int(rows.size),
                 counts={m: round(float(np.sum(v))) for m, v in values.items()})


def _episodes(name: str, ds: AffordanceDataset) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """(TAG rows, scenes, per measurement the 0/1 outcomes) of one outcomes dataset's episodes."""
    if "row" not in ds.extras or ds.groups is None:
        raise InvalidConfigError(f"outcomes of {name}: no TAG rows (extras['row']) or scene ids (groups); not an "
                                 "evaluation's outcomes file")
    Y = np.asarray(ds.Y, dtype=float)
    values = {m: Y[:, measurement_index(ds.measurements, m)] for m in COMPARE_MEASUREMENTS}
    return np.asarray(ds.extras["row"]), np.asarray(ds.groups), values


@dataclass(frozen=True)
class PolicyRow:
    """One row of the table: a policy instance, or a policy pooled over its training seeds
    (``pooled``; ``instances`` those pooled). Rates in % of the episodes, Clopper-Pearson
    intervals at the study's confidence."""

    name: str
    policy: str
    instances: tuple[str, ...]
    pooled: bool
    reference: bool
    test_tags: int
    test_scenes: int
    episodes: int
    successes: int
    drops: int
    success_pct: float
    success_ci: Interval
    dropped_pct: float
    dropped_ci: Interval

    def rate(self, measurement: str) -> tuple[float, Interval]:
        return (self.success_pct, self.success_ci) if measurement == "success" else (self.dropped_pct,
                                                                                     self.dropped_ci)

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "policy": self.policy, "instances": list(self.instances), "pooled": self.pooled,
                "reference": self.reference, "test_tags": self.test_tags, "test_scenes": self.test_scenes,
                "episodes": self.episodes, "successes": self.successes, "drops": self.drops,
                "success_pct": self.success_pct, "success_ci": self.success_ci.to_json(),
                "dropped_pct": self.dropped_pct, "dropped_ci": self.dropped_ci.to_json()}


@dataclass(frozen=True)
class PairResult:
    """A vs B (``kind``: ``reference``, a compared policy against a reference; ``seed``, two
    compared policies at the same training-seed index; ``pooled``, two compared policies pooled
    over their seeds): the paired difference A - B of the measurement in points over the
    ``tags`` TAGs both executed (``scenes`` scenes), its scene-bootstrap interval, and the two
    judgements (module docstring). A sign is ``higher`` (A above B), ``lower`` or None."""

    a: str
    b: str
    kind: str
    measurement: str
    tags: int
    scenes: int
    difference: float
    difference_ci: Interval
    clears_paired: bool
    paired_sign: str | None
    intervals_disjoint: bool
    disjoint_sign: str | None
    a_ci: Interval
    b_ci: Interval

    def verdict(self) -> str:
        """One line: ``A vs B: +4.4 [+0.9, +7.8] points, paired clears (A higher); CP intervals overlap``."""
        lo, hi = self.difference_ci.lo, self.difference_ci.hi
        paired = f"paired clears ({self.a} {self.paired_sign})" if self.clears_paired else "paired does not clear"
        cp = f"CP intervals disjoint ({self.a} {self.disjoint_sign})" if self.intervals_disjoint else \
            "CP intervals overlap"
        return f"{self.a} vs {self.b}: {self.difference:+.1f} [{lo:+.1f}, {hi:+.1f}] points, {paired}; {cp}"

    def to_json(self) -> dict[str, Any]:
        return {"a": self.a, "b": self.b, "kind": self.kind, "measurement": self.measurement, "tags": self.tags,
                "scenes": self.scenes, "difference_points": self.difference,
                "difference_ci_scenes": self.difference_ci.to_json(), "clears_paired": self.clears_paired,
                "paired_sign": self.paired_sign, "intervals_disjoint": self.intervals_disjoint,
                "disjoint_sign": self.disjoint_sign, "a_ci": self.a_ci.to_json(), "b_ci": self.b_ci.to_json(),
                "verdict": self.verdict()}


@dataclass(frozen=True)
class CompareResults:
    """``compare/compare.json``: the rows, the pairs, and what they were computed with."""

    run: str
    measurement: str
    confidence: float
    resamples: int
    bootstrap_seed: int
    evaluation_seeds: tuple[int, ...]
    policies: tuple[str, ...]
    references: tuple[str, ...]
    rows: tuple[PolicyRow, ...]
    pairs: tuple[PairResult, ...]
    notes: tuple[str, ...] = ()

    def row(self, name: str) -> PolicyRow:
        """The row called ``name``; an unknown one raises :class:`InvalidConfigError` listing them."""
        for r in self.rows:
            if r.name == name:
                return r
        raise InvalidConfigError(f"no row {name!r}; the rows are {[r.name for r in self.rows]}")

    def pair(self, a: str, b: str) -> PairResult:
        """The pair ``a`` vs ``b``; an unknown one raises :class:`InvalidConfigError` listing them."""
        for p in self.pairs:
            if (p.a, p.b) == (a, b):
                return p
        raise InvalidConfigError(f"no pair {a} vs {b}; the pairs are {[(p.a, p.b) for p in self.pairs]}")

    def to_json(self) -> dict[str, Any]:
        return {"run": self.run, "measurement": self.measurement, "confidence": self.confidence,
                "resamples": self.resamples, "bootstrap_seed": self.bootstrap_seed,
                "evaluation_seeds": list(self.evaluation_seeds), "policies": list(self.policies),
                "references": list(self.references), "rows": [r.to_json() for r in self.rows],
                "pairs": [p.to_json() for p in self.pairs], "notes": list(self.notes)}


def _pct_ci(k: int, n: int, confidence: float) -> Interval:
    lo, hi = binomial_interval(k, n, confidence)
    return Interval(None if lo is None else 100.0 * lo, None if hi is None else 100.0 * hi)


def _row(name: str, policy: str, instances: tuple[str, ...], pooled: bool, reference: bool, t: _Tags,
         confidence: float) -> PolicyRow:
    k_s, k_d, n = t.counts["success"], t.counts["drop"], t.episodes
    return PolicyRow(name=name, policy=policy, instances=instances, pooled=pooled, reference=reference,
                     test_tags=int(t.rows.size), test_scenes=int(np.unique(t.scenes).size), episodes=n,
                     successes=k_s, drops=k_d, success_pct=100.0 * k_s / n, success_ci=_pct_ci(k_s, n, confidence),
                     dropped_pct=100.0 * k_d / n, dropped_ci=_pct_ci(k_d, n, confidence))


def _sign(x_lo: float | None, x_hi: float | None, y_lo: float | None, y_hi: float | None) -> str | None:
    """``higher`` when [x_lo, x_hi] lies wholly above [y_lo, y_hi], ``lower`` when below, else None."""
    if None in (x_lo, x_hi, y_lo, y_hi):
        return None
    assert x_lo is not None and x_hi is not None and y_lo is not None and y_hi is not None
    return "higher" if x_lo > y_hi else "lower" if x_hi < y_lo else None


def _pair(a: PolicyRow, b: PolicyRow, ta: _Tags, tb: _Tags, kind: str, measurement: str, confidence: float,
          resamples: int, seed: int) -> PairResult:
    common, ia, ib = np.intersect1d(ta.rows, tb.rows, assume_unique=True, return_indices=True)
    if common.size == 0:
        raise InvalidConfigError(f"{a.name} and {b.name} executed no test TAG in common (outcomes of different TAG "
                                 "datasets?)")
    if not np.array_equal(ta.scenes[ia], tb.scenes[ib]):
        raise InvalidConfigError(f"the outcomes of {a.name} and {b.name} put the same TAG rows in different scenes: "
                                 "they are not of the same TAG dataset")
    diff = ta.means[measurement][ia] - tb.means[measurement][ib]  # (c,) per-TAG difference
    lo, hi = paired_scene_bootstrap(ta.scenes[ia], diff, confidence, n_boot=resamples, seed=seed)
    a_ci, b_ci = a.rate(measurement)[1], b.rate(measurement)[1]
    paired_sign = "higher" if lo > 0.0 else "lower" if hi < 0.0 else None
    disjoint_sign = _sign(a_ci.lo, a_ci.hi, b_ci.lo, b_ci.hi)
    return PairResult(a=a.name, b=b.name, kind=kind, measurement=measurement, tags=int(common.size),
                      scenes=int(np.unique(ta.scenes[ia]).size), difference=100.0 * float(diff.mean()),
                      difference_ci=Interval(lo, hi), clears_paired=paired_sign is not None, paired_sign=paired_sign,
                      intervals_disjoint=disjoint_sign is not None, disjoint_sign=disjoint_sign, a_ci=a_ci, b_ci=b_ci)


def pooled_name(policy: str) -> str:
    """The name of ``policy``'s row pooled over its training seeds."""
    return f"{policy} (pooled)"


def compare_outcomes(outcomes: Mapping[str, AffordanceDataset], policies: Sequence[str], references: Sequence[str],
                     measurement: str = "success", confidence: float = 0.95, resamples: int = 2000,
                     seed: int = 0) -> tuple[tuple[PolicyRow, ...], tuple[PairResult, ...]]:
    """The rows and pairs (module docstring) of ``policies`` against ``references``, from the
    outcomes datasets by instance name (``CM``, ``CM.1``, ...; a policy's instances are the
    names :func:`group_instances` puts under it)."""
    if measurement not in COMPARE_MEASUREMENTS:
        raise InvalidConfigError(f"measurement must be one of {', '.join(COMPARE_MEASUREMENTS)}, got {measurement!r}")
    groups = group_instances(list(outcomes))
    missing = [p for p in (*policies, *references) if p not in groups]
    if missing:
        raise InvalidConfigError(f"no outcomes of {', '.join(missing)}; the instances are {', '.join(outcomes)}")
    episodes = {n: _episodes(n, outcomes[n]) for p in (*policies, *references) for n in groups[p]}
    rows: dict[str, PolicyRow] = {}
    tags: dict[str, _Tags] = {}

    def add(name: str, policy: str, members: tuple[str, ...], pooled: bool, reference: bool) -> None:
        parts = [episodes[m] for m in members]
        t = _tags(name, np.concatenate([e[0] for e in parts]), np.concatenate([e[1] for e in parts]),
                  {m: np.concatenate([e[2][m] for e in parts]) for m in COMPARE_MEASUREMENTS})
        tags[name] = t
        rows[name] = _row(name, policy, members, pooled, reference, t, confidence)

    compared: dict[str, list[str]] = {}  # policy -> its row names: each instance, then pooled
    for p in policies:
        compared[p] = []
        for inst in groups[p]:
            add(inst, p, (inst,), False, False)
            compared[p].append(inst)
        if len(groups[p]) > 1:
            add(pooled_name(p), p, groups[p], True, False)
            compared[p].append(pooled_name(p))
    ref_rows = []
    for r in references:
        name = groups[r][0] if len(groups[r]) == 1 else pooled_name(r)
        add(name, r, groups[r], len(groups[r]) > 1, True)
        ref_rows.append(name)

    def pair(a: str, b: str, kind: str) -> PairResult:
        return _pair(rows[a], rows[b], tags[a], tags[b], kind, measurement, confidence, resamples, seed)

    pairs = [pair(a, r, "reference") for p in policies for a in compared[p] for r in ref_rows]
    for i, p in enumerate(policies):
        for q in policies[i + 1:]:
            by_seed = [{_split(n)[1]: n for n in groups[x]} for x in (p, q)]
            pairs += [pair(by_seed[0][k], by_seed[1][k], "seed") for k in sorted(by_seed[0].keys() & by_seed[1].keys())]
            if len(groups[p]) > 1 or len(groups[q]) > 1:
                pairs.append(pair(compared[p][-1], compared[q][-1], "pooled"))
    return tuple(rows.values()), tuple(pairs)


def _read_results(run: Path) -> Any:
    from domains.hooks.experiments.results import EvaluationResults

    path = run / "evaluation" / "results.json"
    if not path.is_file():
        raise InvalidConfigError(f"--run {str(run)!r} has no evaluation outputs (no {path}; finish the run's "
                                 "evaluate stage with gam run)")
    try:
        return EvaluationResults.load(path)
    except (OSError, ValueError) as err:  # ValueError: not JSON, not UTF-8
        raise InvalidConfigError(f"cannot read {str(path)!r}: {err}") from None


def evaluated_instances(results: Any) -> set[str]:
    """The instances whose outcomes the evaluation's ``results.json`` covers."""
    names = {c.policy for c in results.cases if c.agents is None}
    names |= {a for c in results.cases for a in (c.agents or ())}
    names |= {c.agent for c in (results.agent_cases or ()) if c.agent is not None}
    return names


def study_compare(run: str | Path, policies: Sequence[str] | None = None, references: Sequence[str] | None = None,
                  measurement: str = "success", confidence: float | None = None, resamples: int = 2000,
                  bootstrap_seed: int = 0) -> CompareResults:
    """The comparison (module docstring) on the finished run folder ``run``; writes
    ``run/compare/compare.json`` and ``compare.md``. ``confidence`` None: the run's evaluation's."""
    from domains.hooks.experiments.config import RunConfig

    run = Path(run)
    results = _read_results(run)
    label_policies = RunConfig.load(run / "config.json").label.policies if policies is None else None
    chosen, refs = resolve_policies(run, policies, references, label_policies)
    level = results.confidence if confidence is None else confidence
    groups = group_instances(outcome_instances(run))
    outcomes = {n: AffordanceDataset.load(run / "evaluation" / f"{_PREFIX}{n}{_SUFFIX}")
                for p in (*chosen, *refs) for n in groups[p]}
    rows, pairs = compare_outcomes(outcomes, chosen, refs, measurement, level, resamples, bootstrap_seed)
    covered = evaluated_instances(results)
    notes = []
    stale = [n for n in outcomes if n not in covered]
    if stale:
        notes.append(f"{', '.join(stale)}: not among the instances of evaluation/results.json (outcomes left by an "
                     "earlier evaluation of this run folder)")
    other = [n for n, ds in outcomes.items() if list(ds.metadata.get("seeds", results.seeds)) != list(results.seeds)]
    if other:
        notes.append(f"{', '.join(other)}: evaluated with other evaluation seeds than results.json's")
    out = CompareResults(run=run.name, measurement=measurement, confidence=level, resamples=resamples,
                         bootstrap_seed=bootstrap_seed, evaluation_seeds=tuple(results.seeds), policies=chosen,
                         references=refs, rows=rows, pairs=pairs, notes=tuple(notes))
    dest = run / OUTPUT
    write_json_atomic(dest / "compare.json", out.to_json())
    write_text_atomic(dest / "compare.md", format_compare(out))
    return out


def _cell(pct: float, ci: Interval) -> str:
    lo, hi = ci.lo, ci.hi
    return f"{pct:.1f}" if lo is None or hi is None else f"{pct:.1f} [{lo:.1f}, {hi:.1f}]"


def format_compare(result: CompareResults) -> str:
    """The study's table and verdicts (markdown)."""
    c = f"{100 * result.confidence:g} %"
    lines = [f"# Policies compared on the test TAGs: {result.run}", "",
             f"Realised outcomes of `evaluation/outcomes-<instance>.npz` ({len(result.evaluation_seeds)} evaluation "
             f"seed(s)); rates in % of the episodes with {c} Clopper-Pearson intervals. A deterministic policy's "
             "episodes are its distinct test TAGs, a stochastic one's one per TAG per evaluation seed; a pooled row "
             "counts every training seed's episodes.", "",
             f"| policy | test TAGs | scenes | episodes | success % [{c} CP] | dropped % [{c} CP] |",
             "|---|---|---|---|---|---|"]
    for r in result.rows:
        label = f"{r.name} (reference)" if r.reference else r.name
        lines.append(f"| {label} | {r.test_tags} | {r.test_scenes} | {r.episodes} | "
                     f"{_cell(r.success_pct, r.success_ci)} | {_cell(r.dropped_pct, r.dropped_ci)} |")
    if result.pairs:
        what = "success" if result.measurement == "success" else "dropped"
        lines += ["", f"Paired differences of {what} %, A - B in points over the TAGs both executed (per TAG: A's "
                  f"mean outcome minus B's), with {c} percentile intervals from {result.resamples} resamples of "
                  f"whole test scenes (seed {result.bootstrap_seed}). Paired clears: that interval excludes 0. CP "
                  "intervals: whether the two rows' Clopper-Pearson intervals are disjoint.", "",
                  "| A | B | TAGs | scenes | A - B (points) | paired clears | CP intervals |",
                  "|---|---|---|---|---|---|---|"]
        for p in result.pairs:
            lo, hi = p.difference_ci.lo, p.difference_ci.hi
            lines.append(f"| {p.a} | {p.b} | {p.tags} | {p.scenes} | {p.difference:+.1f} [{lo:+.1f}, {hi:+.1f}] | "
                         f"{'yes, ' + str(p.paired_sign) if p.clears_paired else 'no'} | "
                         f"{'disjoint, ' + str(p.disjoint_sign) if p.intervals_disjoint else 'overlap'} |")
        lines += ["", *[f"- {p.verdict()}" for p in result.pairs]]
    if result.notes:
        lines += ["", *[f"Note: {n}." for n in result.notes]]
    return "\n".join(lines) + "\n"

