"""A decision rule against the unfiltered baseline on held-out states, with intervals.

:func:`evaluate` runs, for every held-out state s_i and evaluation seed e:

1. the proposals: ``proposals(s_i, g)`` -> the k candidate actions a_1..a_k, with
   ``g = default_rng(SeedSequence(e, spawn_key=(i, 1)))``;
2. the rule's choice ``rule.choose(X)`` on their rows ``X[j] = features(s_i, a_j)`` (k, d);
3. the *unfiltered* action: the first proposal a_1 (``reference="first"``), or the baseline
   policy's own action in s_i (``reference="baseline"``: the observation from
   ``simulator.reset_to(s_i, g)``, the action drawn from ``g`` after the proposals);
4. two FRESH episodes: restore s_i, take the chosen (resp. the unfiltered) action, follow the
   baseline policy until done, read the measurements. Both use the same rollout generator,
   ``default_rng(SeedSequence(e, spawn_key=(i, 0)))``: common random numbers, so the two
   episodes differ only through the first action (and the pairing removes the state-to-state
   spread from their difference). When the rule keeps the unfiltered action, its episode is
   the unfiltered one (the same action with the same generator gives the same episode on a
   simulator that is reproducible from its generator, which :class:`RolloutSimulator` asks
   for), so it is run once. When the rule abstains no episode is run for it.

Reported (:class:`Evaluation`), at two-sided ``confidence``:

- the rule's success among the decisions it acted on, and the unfiltered success over all
  decisions: rate with the exact Clopper-Pearson interval (episodes as independent trials),
  and the rule's rate with a cluster-bootstrap interval over the groups
  (:mod:`affordance.statistics`: the states of one group, and the seeds of one state, are not
  independent);
- the paired difference, rule minus unfiltered, on the decisions the rule acted on, with the
  cluster bootstrap of the paired mean over groups;
- coverage (decisions acted on / all), the fallback rate (acted although nothing was
  accepted) and the discard rate (candidates examined and not executed / examined, the paper's
  "discarded % of the drawn");
- each measurement's mean for the rule and unfiltered, with an interval (Clopper-Pearson for a
  probability measurement whose outcomes are 0/1; mean +- z s / sqrt(n) otherwise, z the
  (1 + confidence) / 2 normal quantile) and the paired difference's cluster bootstrap.

Groups default to the states' own ``group`` (a :class:`~affordance.adapters.gym.GymState`
records its episode) when every state has one, else each state is its own group; pass
``groups=`` for others (maps, scenes, users).

The guarantee a calibrated rule states (:mod:`affordance.calibration`) is about the quantity
reported as ``rule_success``: success of the executed action among the states where the rule
acts, on states exchangeable with the calibration states.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from tqdm.auto import tqdm

from affordance.errors import InvalidInputError, ShapeError
from affordance.measurements import Measurement, check_measurement_names
from affordance.rollouts import PolicyLike, RolloutSimulator, as_policy, check_outcome, run_episode
from affordance.statistics import (
    binomial_interval,
    cluster_bootstrap_rate,
    normal_quantile,
    paired_cluster_bootstrap,
)

__all__ = ["Evaluation", "EvaluationEpisodes", "Interval", "MeasurementResult", "Proposals", "evaluate"]

FigureKind = Literal["risk_coverage", "reliability"]


# ---------------------------------------------------------------------- proposals
class Proposals:
    """The candidate actions of a state: ``Proposals(source, k)(state, rng) -> [actions]``, the
    form :func:`evaluate`, :func:`affordance.calibration.calibration_set` and
    :class:`~affordance.adapters.gym.AffordanceWrapper` take.

    ``source`` is one of:

    - an action space with ``sample()`` and ``seed()`` (a Gymnasium space): k independent draws
      (``Box`` with finite bounds: uniform from ``rng`` directly; ``Discrete``: integers from
      ``rng``; other spaces are reseeded from ``rng`` and sampled);
    - a policy (:class:`~affordance.BaselinePolicy` or a callable ``fn(observation, rng)``):
      k draws of its action (the paper's proposals of pi_hat), given the state's
      ``observation`` attribute (a :class:`~affordance.adapters.gym.GymState`'s) or else the
      state itself;
    - a sequence of actions: the same candidates in every state (``k`` must be None), e.g.
      ``range(4)`` for all moves of a ``Discrete(4)`` space.
    """

    def __init__(self, source: Any, k: int | None = None) -> None:
        is_space = callable(getattr(source, "sample", None)) and callable(getattr(source, "seed", None))
        if isinstance(source, Sequence | range) and not isinstance(source, str):
            if k is not None:
                raise InvalidInputError(f"Proposals of a fixed sequence of actions take no k, got k={k!r}")
            if len(source) == 0:
                raise InvalidInputError("Proposals needs at least one action")
            self._fixed: list[Any] | None = list(source)
        else:
            self._fixed = None
            if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
                raise InvalidInputError(f"Proposals needs k >= 1 candidates per state, got {k!r}")
        self.k = len(self._fixed) if self._fixed is not None else int(k)  # type: ignore[arg-type]
        self._space = source if is_space and self._fixed is None else None
        self._policy = None if is_space or self._fixed is not None else as_policy(source)
        self._source = source

    def __call__(self, state: Any, rng: np.random.Generator) -> list[Any]:
        if self._fixed is not None:
            return list(self._fixed)
        if self._policy is not None:
            observation = getattr(state, "observation", state)
            return [self._policy.act(observation, rng) for _ in range(self.k)]
        space = self._space
        low, high = getattr(space, "low", None), getattr(space, "high", None)
        if low is not None and high is not None and np.all(np.isfinite(low)) and np.all(np.isfinite(high)):
            draws = rng.uniform(low, high, size=(self.k, *np.shape(low))).astype(space.dtype)  # type: ignore[union-attr]
            return list(draws)
        n = getattr(space, "n", None)
        if n is not None and getattr(space, "shape", None) == ():
            start = int(getattr(space, "start", 0))
            return [start + int(a) for a in rng.integers(0, int(n), size=self.k)]
        space.seed(int(rng.integers(0, 2**31 - 1)))  # type: ignore[union-attr]
        return [space.sample() for _ in range(self.k)]  # type: ignore[union-attr]

    def __repr__(self) -> str:
        return f"Proposals({self._source!r}, k={self.k})"


# ---------------------------------------------------------------------- results
@dataclass(frozen=True)
class Interval:
    """An estimate with its two-sided interval at ``confidence`` (None: no data); ``method``
    names how it was computed ("clopper-pearson", "normal", "cluster-bootstrap")."""

    estimate: float | None
    low: float | None
    high: float | None
    confidence: float
    method: str
    n: int

    def __str__(self) -> str:
        if self.estimate is None:
            return "n/a"
        if self.low is None or self.high is None:
            return f"{self.estimate:.3f}"
        return f"{self.estimate:.3f} [{self.low:.3f}, {self.high:.3f}]"

    def contains(self, value: float) -> bool:
        return self.low is not None and self.high is not None and self.low <= value <= self.high


@dataclass(frozen=True)
class MeasurementResult:
    """One measurement's mean under the rule (on the decisions it acted on), unfiltered (all
    decisions) and the paired difference (rule - unfiltered, decisions acted on)."""

    name: str
    kind: str
    unit: str | None
    rule: Interval
    unfiltered: Interval
    difference: Interval


@dataclass(frozen=True)
class EvaluationEpisodes:
    """Per decision (state x seed, E of them) records, read-only arrays.

    ``state`` (E,) index into ``states``, ``seed`` (E,), ``group`` (E,), ``acted`` / ``accepted``
    (E,) bool, ``chosen`` (E,) candidate index (-1 = abstained), ``n_drawn`` (E,), ``score``
    (E,) the chosen candidate's score (nan if abstained or the rule gives none), ``rule`` and
    ``unfiltered`` (E, m) realised outcomes (``rule`` nan where the rule abstained),
    ``p_rule`` / ``p_unfiltered`` (E,) the predicted success of the executed actions (nan
    without a predictor)."""

    state: np.ndarray
    seed: np.ndarray
    group: np.ndarray
    acted: np.ndarray
    accepted: np.ndarray
    chosen: np.ndarray
    n_drawn: np.ndarray
    score: np.ndarray
    rule: np.ndarray
    unfiltered: np.ndarray
    p_rule: np.ndarray
    p_unfiltered: np.ndarray


@dataclass(frozen=True)
class Evaluation:
    """What :func:`evaluate` measured (module docstring)."""

    measurements: tuple[Measurement, ...]
    success: str
    confidence: float
    seeds: tuple[int, ...]
    n_states: int
    n_decisions: int
    rule_success: Interval
    rule_success_clustered: Interval
    unfiltered_success: Interval
    difference: Interval
    coverage: Interval
    fallback_rate: float
    discard_rate: float
    per_measurement: tuple[MeasurementResult, ...]
    episodes: EvaluationEpisodes
    n_groups: int

    def measurement(self, name: str) -> MeasurementResult:
        for r in self.per_measurement:
            if r.name == name:
                return r
        raise InvalidInputError(f"no measurement {name!r}; the evaluation has {[r.name for r in self.per_measurement]}")

    def meets(self, target: float) -> bool:
        """True when the realised success of the rule's actions is at least ``target``."""
        return self.rule_success.estimate is not None and self.rule_success.estimate >= target

    def table(self) -> str:
        """A markdown table: success, paired difference, coverage, discards and every measurement."""
        c = f"{100 * self.confidence:g} %"
        lines = [
            f"| {self.n_states} held-out states x {len(self.seeds)} seed{'s' if len(self.seeds) > 1 else ''} | rule | unfiltered | rule - unfiltered ({c}, "
            f"cluster bootstrap over {self.n_groups} groups) |",
            "|---|---|---|---|",
            f"| success `{self.success}` ({c}, Clopper-Pearson) | {self.rule_success} | {self.unfiltered_success} "
            f"| {self.difference} |",
            f"| success, cluster bootstrap | {self.rule_success_clustered} | | |",
            f"| coverage (acted / decisions) | {self.coverage} | 1 | |",
            f"| fallback rate / discard rate | {self.fallback_rate:.3f} / {self.discard_rate:.3f} | 0 / 0 | |",
        ]
        for r in self.per_measurement:
            if r.name == self.success:
                continue
            unit = f" ({r.unit})" if r.unit else ""
            lines.append(f"| mean `{r.name}`{unit} | {r.rule} | {r.unfiltered} | {r.difference} |")
        return "\n".join(lines)

    def figure(self, kind: FigureKind, path: str | Path | None = None, target: float | None = None) -> Any:
        """A matplotlib ``Figure`` (no pyplot state; Agg canvas), saved to ``path`` (atomically)
        when given.

        - ``"risk_coverage"``: decisions ranked by the chosen candidate's score; for each
          score threshold, the fraction acted on (coverage) and the realised success of the
          executed actions among them; the unfiltered rate and ``target`` as lines.
        - ``"reliability"``: realised success against the predicted success of the executed
          actions (rule's and unfiltered, 10 bins), with the diagonal.
        """
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from affordance.calibration import reliability_curve, risk_coverage_curve

        ep, j = self.episodes, self._success_column()
        fig = Figure(figsize=(5.0, 3.6), layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        if kind == "risk_coverage":
            keep = ep.acted & np.isfinite(ep.score)
            if not keep.any():
                raise InvalidInputError("risk_coverage needs decisions the rule acted on with a finite score")
            curve = risk_coverage_curve(ep.score[keep], ep.rule[keep, j])
            mean = np.asarray(curve.mean_outcome).reshape(len(curve.coverage), -1)[:, 0]
            ax.plot(curve.coverage * keep.mean(), mean, label="rule, acting above a score")
            ax.axhline(float(ep.unfiltered[:, j].mean()), color="grey", ls="--", label="unfiltered")
            if target is not None:
                ax.axhline(target, color="tab:red", ls=":", label=f"target {target:g}")
            ax.set_xlabel("coverage (decisions acted on)")
            ax.set_ylabel(f"realised {self.success}")
            ax.set_xlim(0, 1)
        elif kind == "reliability":
            if not np.isfinite(ep.p_unfiltered).any():
                raise InvalidInputError("reliability needs predicted success (evaluate(..., predictor=...) or "
                                        "a rule scored by a predictor)")
            for name, p, y, mask in (("rule", ep.p_rule, ep.rule[:, j], ep.acted),
                                     ("unfiltered", ep.p_unfiltered, ep.unfiltered[:, j], np.ones_like(ep.acted))):
                keep = mask & np.isfinite(p)
                if keep.any():  # a rule that never acted has no points
                    rc = reliability_curve(y[keep], p[keep], n_bins=10)
                    filled = rc.counts > 0
                    ax.plot(rc.mean_predicted[filled], rc.observed_rate[filled], "o-", label=f"{name} ({keep.sum()})")
            ax.plot([0, 1], [0, 1], color="grey", lw=0.8)
            ax.set_xlabel(f"predicted {self.success}")
            ax.set_ylabel(f"realised {self.success}")
        else:
            raise InvalidInputError(f"figure kind must be 'risk_coverage' or 'reliability', got {kind!r}")
        ax.legend(fontsize="small")
        if path is not None:
            from affordance.atomic import write_bytes_atomic

            buf = io.BytesIO()
            fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", dpi=120)
            write_bytes_atomic(Path(path), buf.getvalue())
        return fig

    def _success_column(self) -> int:
        return [m.name for m in self.measurements].index(self.success)


# ---------------------------------------------------------------------- evaluate
def _find_predictor(rule: Any) -> Any:
    """A predictor the rule scores with (``rule.predictor``, ``rule.score.predictor`` or
    ``rule.score.filter.predictor``), or None."""
    for path in (("predictor",), ("score", "predictor"), ("score", "filter", "predictor")):
        obj = rule
        for name in path:
            obj = getattr(obj, name, None)
            if obj is None:
                break
        if obj is not None and callable(getattr(obj, "predict", None)):
            return obj
    return None


def _seeds(seeds: int | Sequence[int]) -> tuple[int, ...]:
    if isinstance(seeds, bool):
        raise InvalidInputError(f"seeds must be a count >= 1 or a sequence of ints, got {seeds!r}")
    if isinstance(seeds, int | np.integer):
        if seeds < 1:
            raise InvalidInputError(f"seeds must be a count >= 1 or a sequence of ints, got {seeds!r}")
        return tuple(range(int(seeds)))
    out = tuple(int(s) for s in seeds)
    if not out or len(set(out)) != len(out) or min(out) < 0:
        raise InvalidInputError(f"seeds must be distinct non-negative ints, got {list(seeds)}")
    return out


def _groups(states: Sequence[Any], groups: Sequence[Any] | None) -> np.ndarray:
    if groups is not None:
        g = np.asarray(groups)
        if g.shape != (len(states),):
            raise ShapeError(f"groups must have one label per state ({len(states)}), got shape {g.shape}")
        return g
    own = [getattr(s, "group", None) for s in states]
    if all(v is not None for v in own):
        return np.asarray(own)
    return np.arange(len(states))


def _mean_interval(y: np.ndarray, m: Measurement, confidence: float) -> Interval:
    n = int(y.size)
    if n == 0:
        return Interval(None, None, None, confidence, "none", 0)
    mean = float(y.mean())
    if m.is_probability and np.all((y == 0) | (y == 1)):
        lo, hi = binomial_interval(round(float(y.sum())), n, confidence)
        return Interval(mean, lo, hi, confidence, "clopper-pearson", n)
    if n < 2:
        return Interval(mean, None, None, confidence, "normal", n)
    half = normal_quantile(0.5 + confidence / 2.0) * float(y.std(ddof=1)) / math.sqrt(n)
    return Interval(mean, mean - half, mean + half, confidence, "normal", n)


def _paired(clusters: np.ndarray, diff: np.ndarray, confidence: float, n_boot: int, seed: int) -> Interval:
    if diff.size == 0:
        return Interval(None, None, None, confidence, "cluster-bootstrap", 0)
    lo, hi = paired_cluster_bootstrap(clusters, diff, confidence, n_boot=n_boot, seed=seed)
    return Interval(float(diff.mean()), lo, hi, confidence, "cluster-bootstrap", int(diff.size))


def evaluate(
    rule: Any,
    simulator: RolloutSimulator,
    states: Sequence[Any],
    baseline: PolicyLike,
    proposals: Callable[[Any, np.random.Generator], Sequence[Any]] | Sequence[Any],
    features: Callable[[Any, Any], Any],
    *,
    seeds: int | Sequence[int] = 1,
    confidence: float = 0.95,
    measurements: Sequence[Measurement] | None = None,
    success: str | None = None,
    groups: Sequence[Any] | None = None,
    reference: Literal["first", "baseline"] = "first",
    predictor: Any = None,
    n_boot: int = 2000,
    max_policy_steps: int = 10_000,
    progress: bool = False,
) -> Evaluation:
    """Evaluate ``rule`` against the unfiltered choice on held-out ``states`` (module docstring).

    Args:
        rule: a decision rule, ``rule.choose(X) -> Choice`` (:mod:`affordance.selection`).
        simulator: a :class:`~affordance.RolloutSimulator` (e.g.
            :class:`~affordance.adapters.gym.GymSimulator`).
        states: the held-out states (never used to fit or calibrate the rule).
        baseline: the policy followed after the first action (a policy or a bare callable).
        proposals: ``proposals(state, rng) -> candidate actions`` (e.g. :class:`Proposals`),
            or a sequence of actions used in every state.
        features: ``features(state, action) -> (d,)``, as for ``estimate_consequences``.
        seeds: evaluation seeds (a count n means 0..n-1); each adds one decision per state.
        confidence: two-sided level of every interval.
        measurements: the measurements ``simulator.measure()`` reports (default: the rule's
            predictor's).
        success: the probability measurement that is success (default: the first one).
        groups: (n_states,) cluster labels for the bootstraps (default: the states' ``group``
            when all have one, else the state index).
        reference: the unfiltered action, ``"first"`` proposal or the ``"baseline"``'s own.
        predictor: predicts the success of executed actions for the reliability figure
            (default: the rule's own, when it scores with one).
        n_boot: bootstrap resamples.
        max_policy_steps: an episode not done after this many policy actions is an error.
        progress: show a tqdm bar over the decisions.
    """
    if not callable(getattr(rule, "choose", None)):
        raise InvalidInputError(f"rule must have choose(X) -> Choice, got {type(rule).__name__}")
    if reference not in ("first", "baseline"):
        raise InvalidInputError(f"reference must be 'first' or 'baseline', got {reference!r}")
    if not 0.0 < float(confidence) < 1.0:
        raise InvalidInputError(f"confidence must be in (0, 1), got {confidence!r}")
    if len(states) == 0:
        raise InvalidInputError("evaluate needs at least one held-out state")
    policy = as_policy(baseline)
    predictor = predictor if predictor is not None else _find_predictor(rule)
    if measurements is None:
        measurements = getattr(predictor, "measurements", None)
        if measurements is None:
            raise InvalidInputError("evaluate needs measurements= (the rule has no predictor to read them from)")
    ms = tuple(check_measurement_names(measurements))
    names = [m.name for m in ms]
    if success is None:
        success = next((m.name for m in ms if m.is_probability), None)
        if success is None:
            raise InvalidInputError(f"no probability measurement among {names} to count as success; pass success=")
    if success not in names or not ms[names.index(success)].is_probability:
        raise InvalidInputError(f"success must name a probability measurement of {names}, got {success!r}")
    propose = proposals if callable(proposals) else Proposals(proposals)
    seed_list = _seeds(seeds)
    state_groups = _groups(states, groups)
    p_col = None
    if predictor is not None and success in [m.name for m in getattr(predictor, "measurements", ())]:
        p_col = [m.name for m in predictor.measurements].index(success)

    rec: dict[str, list[Any]] = {k: [] for k in ("state", "seed", "acted", "accepted", "chosen", "n_drawn", "score",
                                                 "rule", "unfiltered", "p_rule", "p_unfiltered")}
    nan_row = np.full(len(ms), np.nan)
    bar = tqdm(total=len(seed_list) * len(states), disable=not progress, desc="evaluate", unit="decision")
    for e in seed_list:
        for i, state in enumerate(states):
            bar.update(1)
            where = f"state {i}, seed {e}"
            g = np.random.default_rng(np.random.SeedSequence(e, spawn_key=(i, 1)))
            candidates = list(propose(state, g))
            if not candidates:
                raise InvalidInputError(f"{where}: proposals returned no candidate action")
            rows = [np.asarray(features(state, a), dtype=np.float64).reshape(-1) for a in candidates]
            X = np.stack(rows)  # (k, d)
            choice = rule.choose(X)
            index = None if choice.index is None else int(choice.index)
            if reference == "first":
                ref_action, ref_row, ref_index = candidates[0], rows[0], 0
            else:
                ref_action = policy.act(simulator.reset_to(state, g), g)
                ref_row = np.asarray(features(state, ref_action), dtype=np.float64).reshape(-1)
                ref_index = -1

            def episode(action: Any, where: str = where, i: int = i, e: int = e, state: Any = state) -> np.ndarray:
                rng = np.random.default_rng(np.random.SeedSequence(e, spawn_key=(i, 0)))
                return check_outcome(run_episode(simulator, policy, state, action, rng, max_policy_steps, where),
                                      ms, where)

            unfiltered = episode(ref_action)
            chosen = nan_row if index is None else unfiltered if index == ref_index else episode(candidates[index])
            p_rule, p_ref = math.nan, math.nan
            if p_col is not None:
                P = np.asarray(predictor.predict(np.stack([ref_row] if index is None else [ref_row, rows[index]])))
                p_ref = float(P[0, p_col])
                p_rule = math.nan if index is None else float(P[1, p_col])
            score = getattr(choice, "score", math.nan)
            rec["state"].append(i)
            rec["seed"].append(e)
            rec["acted"].append(index is not None)
            rec["accepted"].append(bool(choice.accepted))
            rec["chosen"].append(-1 if index is None else index)
            rec["n_drawn"].append(int(choice.n_drawn))
            rec["score"].append(math.nan if score is None or index is None else float(score))
            rec["rule"].append(chosen)
            rec["unfiltered"].append(unfiltered)
            rec["p_rule"].append(p_rule)
            rec["p_unfiltered"].append(p_ref)
    bar.close()

    def arr(key: str, dtype: Any = None) -> np.ndarray:
        a = np.asarray(rec[key], dtype=dtype)
        a.setflags(write=False)
        return a

    state_idx = arr("state", np.int64)
    clusters = np.asarray(state_groups)[state_idx]
    clusters.setflags(write=False)
    ep = EvaluationEpisodes(state=state_idx, seed=arr("seed", np.int64), group=clusters,
                            acted=arr("acted", bool), accepted=arr("accepted", bool), chosen=arr("chosen", np.int64),
                            n_drawn=arr("n_drawn", np.int64), score=arr("score", float),
                            rule=arr("rule", float).reshape(-1, len(ms)),
                            unfiltered=arr("unfiltered", float).reshape(-1, len(ms)),
                            p_rule=arr("p_rule", float), p_unfiltered=arr("p_unfiltered", float))
    return _summarise(ep, ms, success, float(confidence), seed_list, len(states), n_boot)


def _summarise(ep: EvaluationEpisodes, ms: tuple[Measurement, ...], success: str, confidence: float,
               seeds: tuple[int, ...], n_states: int, n_boot: int) -> Evaluation:
    j = [m.name for m in ms].index(success)
    acted = ep.acted
    n, n_acted = int(acted.size), int(acted.sum())
    y_rule = ep.rule[acted, j]
    boot_seed = seeds[0]
    lo, hi = cluster_bootstrap_rate(ep.group, acted, np.nan_to_num(ep.rule[:, j]), confidence, n_boot, boot_seed)
    clustered = Interval(float(y_rule.mean()) if n_acted else None, lo, hi, confidence, "cluster-bootstrap", n_acted)
    cov_lo, cov_hi = binomial_interval(n_acted, n, confidence)
    per = []
    for k, m in enumerate(ms):
        per.append(MeasurementResult(
            name=m.name, kind=m.kind, unit=m.unit,
            rule=_mean_interval(ep.rule[acted, k], m, confidence),
            unfiltered=_mean_interval(ep.unfiltered[:, k], m, confidence),
            difference=_paired(ep.group[acted], ep.rule[acted, k] - ep.unfiltered[acted, k], confidence, n_boot,
                               boot_seed)))
    drawn = int(ep.n_drawn.sum())
    return Evaluation(
        measurements=ms, success=success, confidence=confidence, seeds=seeds, n_states=n_states, n_decisions=n,
        rule_success=per[j].rule, rule_success_clustered=clustered, unfiltered_success=per[j].unfiltered,
        difference=per[j].difference,
        coverage=Interval(n_acted / n, cov_lo, cov_hi, confidence, "clopper-pearson", n),
        fallback_rate=float((acted & ~ep.accepted).mean()),
        discard_rate=(drawn - n_acted) / drawn if drawn else 0.0,
        per_measurement=tuple(per), episodes=ep, n_groups=int(np.unique(ep.group).size))
