"""Calibration of probability heads, and acceptance thresholds with a statistical guarantee.

Reliability and scores, for predicted probabilities p_i and outcomes y_i (0/1, or observed
rates in [0, 1]) over n rows, with equal-width bins B_1..B_K of [0, 1]:

    reliability:  for each bin b, mean p_i and mean y_i over i in B_b, and |B_b|
    ECE   = sum_b (|B_b| / n) * | mean_{B_b} y - mean_{B_b} p |
    Brier = (1 / n) * sum_i (p_i - y_i)^2

Threshold choice (:func:`choose_threshold`). For ``direction="at_least"`` (a success-type
intent, accept when p_hat >= t) we want the smallest t whose *accepted* actions succeed at a
rate of at least ``target_rate``:

    r(t) = P(Y = 1 | p_hat(X) >= t) >= target_rate.

On held-out data, let n_t be the number of rows with p_hat >= t and k_t their successes. The
one-sided Clopper-Pearson lower bound at level alpha = 1 - confidence,

    L(k, n) = Beta.ppf(alpha; k, n - k + 1)      (L = 0 when k = 0),

satisfies P(L(k_t, n_t) > r(t)) <= alpha for k_t ~ Binomial(n_t, r(t)). We test
H_t: r(t) < target_rate by rejecting when L(k_t, n_t) >= target_rate.

Choosing t over a grid would normally need a union bound over the grid. Fixed-sequence
testing avoids it: the thresholds are tested in an order fixed before seeing the outcomes
(from the highest, most conservative, downwards), each at level alpha, and testing stops at the
first H_t that is not rejected. The family-wise error is then at most alpha (a false rejection
can only happen at the first true null reached), so the returned t (the last rejected one)
satisfies r(t) >= target_rate with probability >= confidence. ``direction="at_most"`` is the
mirror image for violation-type intents (drop, NGOM over a limit): accept when score <= t,
outcomes are 1 for a violation, the upper bound U(k, n) = Beta.ppf(1 - alpha; k + 1, n - k)
(U = 1 when k = n) must be <= target_rate, and thresholds are tested from the lowest upwards;
the largest passing t is returned.

Assumptions: the held-out rows are exchangeable with (drawn from the same distribution as) the
rows the threshold will be used on, and were not used to fit the predictor. The grid and the
starting point (the first grid threshold with at least ``min_accepted`` accepted rows) depend
only on the predictions, never on the outcomes. Given the features, the accepted outcomes are
independent Bernoulli with possibly different means; the binomial test stays valid for their
average in the tail it uses (Hoeffding, 1956: a Poisson-binomial sum is no more spread out than
the binomial with the same mean).

The row-level guarantee is about a random accepted row. A decision rule executes one candidate
per state (:mod:`affordance.selection`), and its success is not the rows' success: the first
accepted candidate of a hard state is often a false positive, while easy states, with many
accepted rows, dominate the row average. :func:`calibrate` therefore sets a rule's threshold by
the same fixed-sequence Clopper-Pearson test applied to STATES: the success of the candidate the
rule chooses in each validation state, from one fresh rollout of every candidate
(:func:`calibration_set` makes them). Its guarantee and assumptions are in its docstring; the
facts are in docs/reference.md, *Statistics of the guarantees*.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any, Literal, NamedTuple

import numpy as np
from scipy.stats import beta as beta_dist

from affordance._validation import as_float_array, check_int, check_real
from affordance.consequences import RolloutSimulator, estimate_consequences
from affordance.data import AffordanceDataset
from affordance.errors import (
    InvalidInputError,
    InvalidIntentError,
    MeasurementMismatchError,
    NonFiniteError,
    ShapeError,
)
from affordance.measurements import Measurement, measurement_index
from affordance.policies import BaselinePolicy
from affordance.predictors import AffordancePredictor
from affordance.selection import DecisionRule, IntentMargin, PredictedMeasurement

__all__ = [
    "SCOPES",
    "CalibratedRule",
    "CalibrationRow",
    "ReliabilityCurve",
    "RiskCoverageCurve",
    "RuleGuarantee",
    "Scope",
    "ThresholdResult",
    "brier_score",
    "calibrate",
    "calibration_report",
    "calibration_set",
    "choose_threshold",
    "clopper_pearson_lower",
    "clopper_pearson_upper",
    "expected_calibration_error",
    "format_calibration_report",
    "quantile_thresholds",
    "reliability_curve",
    "risk_coverage_curve",
]


class ReliabilityCurve(NamedTuple):
    """Per-bin summary; empty bins have ``count`` 0 and NaN means."""

    bin_edges: np.ndarray  # (K + 1,)
    mean_predicted: np.ndarray  # (K,)
    observed_rate: np.ndarray  # (K,)
    counts: np.ndarray  # (K,) int


def _pair(y_true: Any, p_hat: Any) -> tuple[np.ndarray, np.ndarray]:
    y = as_float_array(y_true, "y_true")
    p = as_float_array(p_hat, "p_hat")
    if y.ndim != 1 or p.ndim != 1 or y.shape != p.shape:
        raise ShapeError(f"y_true and p_hat must be 1-D of equal length, got {np.shape(y_true)} and {np.shape(p_hat)}")
    if y.size == 0:
        raise InvalidInputError("y_true and p_hat are empty")
    for name, a in (("y_true", y), ("p_hat", p)):
        if not np.isfinite(a).all():
            raise NonFiniteError(f"{name} holds NaN or infinite values")
        if (a < 0).any() or (a > 1).any():
            raise InvalidInputError(f"{name} must lie in [0, 1], got values in [{a.min()}, {a.max()}]")
    return y, p


def _check_bins(n_bins: int) -> int:
    return check_int(n_bins, "n_bins", minimum=1)


def reliability_curve(y_true: Any, p_hat: Any, n_bins: int = 10) -> ReliabilityCurve:
    """Equal-width reliability diagram data over [0, 1]; p = 1 falls in the last bin."""
    n_bins = _check_bins(n_bins)
    y, p = _pair(y_true, p_hat)
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    b = np.minimum((p * n_bins).astype(np.int64), n_bins - 1)  # (n,) bin of each row
    counts = np.bincount(b, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_p = np.bincount(b, weights=p, minlength=n_bins) / counts
        obs = np.bincount(b, weights=y, minlength=n_bins) / counts
    return ReliabilityCurve(edges, mean_p, obs, counts)


def expected_calibration_error(y_true: Any, p_hat: Any, n_bins: int = 10) -> float:
    """ECE = sum_b (|B_b| / n) |observed_b - predicted_b| over equal-width bins."""
    curve = reliability_curve(y_true, p_hat, n_bins)
    nz = curve.counts > 0
    w = curve.counts[nz] / curve.counts.sum()
    return float(np.sum(w * np.abs(curve.observed_rate[nz] - curve.mean_predicted[nz])))


def brier_score(y_true: Any, p_hat: Any) -> float:
    """Mean squared difference between predicted probability and outcome (or observed rate)."""
    y, p = _pair(y_true, p_hat)
    return float(np.mean((p - y) ** 2))


@dataclass(frozen=True)
class CalibrationRow:
    """One measurement's scores. ``ece``/``brier`` only for probability measurements."""

    measurement: str
    kind: str
    n: int
    mean_predicted: float
    mean_observed: float
    mae: float
    rmse: float
    ece: float | None
    brier: float | None


def calibration_report(
    predictor: AffordancePredictor, dataset: AffordanceDataset, n_bins: int = 10
) -> dict[str, CalibrationRow]:
    """Score ``predictor`` on ``dataset`` (held-out rows): one row per measurement."""
    pred_names = [m.name for m in predictor.measurements]
    if pred_names != dataset.measurement_names:
        raise MeasurementMismatchError(
            f"predictor measurements {pred_names} differ from the dataset's {dataset.measurement_names}"
        )
    Y_hat = np.asarray(predictor.predict(dataset.X), dtype=np.float64)  # (n, m)
    if Y_hat.shape != dataset.Y.shape:
        raise ShapeError(f"predictor returned shape {Y_hat.shape}, expected {dataset.Y.shape}")
    rows = {}
    for j, m in enumerate(dataset.measurements):
        y, p = dataset.Y[:, j], Y_hat[:, j]
        err = p - y
        prob = m.is_probability
        rows[m.name] = CalibrationRow(
            measurement=m.name, kind=m.kind, n=len(dataset),
            mean_predicted=float(p.mean()), mean_observed=float(y.mean()),
            mae=float(np.mean(np.abs(err))), rmse=float(np.sqrt(np.mean(err ** 2))),
            ece=expected_calibration_error(y, np.clip(p, 0, 1), n_bins) if prob else None,
            brier=brier_score(y, np.clip(p, 0, 1)) if prob else None,
        )
    return rows


def format_calibration_report(rows: Mapping[str, CalibrationRow]) -> str:
    """A plain-text table of :func:`calibration_report`'s rows."""
    head = f"{'measurement':<16}{'kind':<12}{'n':>8}{'pred':>9}{'obs':>9}{'MAE':>9}{'RMSE':>9}{'ECE':>9}{'Brier':>9}"
    lines = [head, "-" * len(head)]
    for r in rows.values():
        ece = "-" if r.ece is None else f"{r.ece:.4f}"
        brier = "-" if r.brier is None else f"{r.brier:.4f}"
        lines.append(f"{r.measurement:<16}{r.kind:<12}{r.n:>8}{r.mean_predicted:>9.4f}{r.mean_observed:>9.4f}"
                     f"{r.mae:>9.4f}{r.rmse:>9.4f}{ece:>9}{brier:>9}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- risk-coverage
class RiskCoverageCurve(NamedTuple):
    """What accepting the best-scored actions buys, one point per distinct score.

    Point j accepts the rows whose score is at least ``thresholds[j]`` (``direction="at_least"``)
    or at most it (``"at_most"``); ``coverage[j]`` is their fraction of all rows,
    ``accepted[j]`` their number and ``mean_outcome[j]`` (m,) the mean of each outcome column
    over them. Tied scores enter together, so every point is a threshold a filter could use."""

    thresholds: np.ndarray  # (J,)
    coverage: np.ndarray  # (J,) in (0, 1], increasing
    accepted: np.ndarray  # (J,) int
    mean_outcome: np.ndarray  # (J, m)


def risk_coverage_curve(scores: Any, outcomes: Any, direction: Literal["at_least", "at_most"] = "at_least"
                        ) -> RiskCoverageCurve:
    """The risk-coverage curve of ranking rows by ``scores`` (n,): for each threshold, the
    accepted fraction and the realised mean of ``outcomes`` ((n,) or (n, m), e.g. success,
    drop, disturbance) among the accepted (Geifman & El-Yaniv 2017, selective classification).

    >>> c = risk_coverage_curve([0.9, 0.2, 0.6, 0.6], [1, 0, 1, 0])
    >>> c.coverage.tolist(), c.mean_outcome[:, 0].tolist()
    ([0.25, 0.75, 1.0], [1.0, 0.6666666666666666, 0.5])
    """
    s = as_float_array(scores, "scores")
    y = as_float_array(outcomes, "outcomes")
    if s.ndim != 1 or s.size == 0:
        raise ShapeError(f"scores must be a non-empty 1-D array, got shape {np.shape(scores)}")
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or y.shape[0] != s.shape[0]:
        raise ShapeError(f"outcomes must be (n,) or (n, m) with n = len(scores) = {s.shape[0]}, "
                         f"got shape {np.shape(outcomes)}")
    for name, a in (("scores", s), ("outcomes", y)):
        if not np.isfinite(a).all():
            raise NonFiniteError(f"{name} holds NaN or infinite values")
    if direction not in ("at_least", "at_most"):
        raise InvalidInputError(f"direction must be 'at_least' or 'at_most', got {direction!r}")
    key = -s if direction == "at_least" else s
    order = np.argsort(key, kind="stable")
    ks, ys = key[order], y[order]
    last = np.flatnonzero(np.r_[ks[1:] != ks[:-1], True])  # (J,) last row of each tie group
    accepted = last + 1
    sums = np.cumsum(ys, axis=0)[last]  # (J, m)
    return RiskCoverageCurve(thresholds=s[order][last], coverage=accepted / s.size, accepted=accepted,
                             mean_outcome=sums / accepted[:, None])


# ---------------------------------------------------------------------- thresholds
def _counts(k: Any, n: Any) -> tuple[np.ndarray, np.ndarray]:
    """(k, n) as float arrays with 0 <= k <= n (broadcast), else InvalidInputError."""
    ka, na = as_float_array(k, "k"), as_float_array(n, "n")
    try:
        ka, na = np.broadcast_arrays(ka, na)
    except ValueError:
        raise ShapeError(f"k and n must broadcast, got shapes {ka.shape} and {na.shape}") from None
    if not (np.isfinite(ka).all() and np.isfinite(na).all()) or (ka < 0).any() or (ka > na).any():
        raise InvalidInputError("k and n must be finite counts with 0 <= k <= n")
    return ka, na


def clopper_pearson_lower(k: Any, n: Any, confidence: float) -> np.ndarray:
    """One-sided exact lower bound on a binomial rate: Beta.ppf(1 - confidence; k, n - k + 1)."""
    k, n = _counts(k, n)
    alpha = 1.0 - check_real(confidence, "confidence", low=0.0, high=1.0, low_open=True, high_open=True)
    with np.errstate(invalid="ignore"):
        out = beta_dist.ppf(alpha, np.maximum(k, 1e-300), n - k + 1)
    return np.where(k > 0, out, 0.0)


def clopper_pearson_upper(k: Any, n: Any, confidence: float) -> np.ndarray:
    """One-sided exact upper bound on a binomial rate: Beta.ppf(confidence; k + 1, n - k)."""
    k, n = _counts(k, n)
    confidence = check_real(confidence, "confidence", low=0.0, high=1.0, low_open=True, high_open=True)
    with np.errstate(invalid="ignore"):
        out = beta_dist.ppf(confidence, k + 1, np.maximum(n - k, 1e-300))
    return np.where(k < n, out, 1.0)


@dataclass(frozen=True)
class ThresholdResult:
    """Outcome of :func:`choose_threshold`.

    ``threshold`` is None when no grid threshold passed (then accept nothing). ``n_events``
    counts successes (at_least) or violations (at_most) among the ``n_accepted`` held-out rows
    the threshold accepts; ``bound`` is the Clopper-Pearson bound on their rate.
    """

    threshold: float | None
    direction: str
    target_rate: float
    confidence: float
    n_accepted: int
    n_events: int
    empirical_rate: float
    bound: float
    n_heldout: int
    n_tested: int

    def accept(self, scores: Any) -> np.ndarray:
        """Boolean mask of the rows ``scores`` the threshold accepts."""
        s = np.asarray(scores, dtype=np.float64)
        if self.threshold is None:
            return np.zeros(s.shape, dtype=bool)
        return s >= self.threshold if self.direction == "at_least" else s <= self.threshold


def quantile_thresholds(scores: Any, n_thresholds: int = 100,
                        direction: Literal["at_least", "at_most"] = "at_least") -> np.ndarray:
    """Candidate thresholds at score quantiles, in testing order (strictest first).

    For ``"at_least"`` (accept score >= t) the j-th threshold is the score of the
    ceil(j n / n_thresholds)-th best row, j = 1..n_thresholds, so it accepts about j / n_thresholds
    of the rows (ties enter together; repeated thresholds are dropped); ``"at_most"`` mirrors it
    from the smallest scores. The grid depends on the scores only, never on the outcomes, as
    fixed-sequence testing requires.

    >>> quantile_thresholds([0.1, 0.9, 0.5, 0.7], n_thresholds=2).tolist()
    [0.7, 0.1]
    """
    s = as_float_array(scores, "scores").reshape(-1)
    if s.size == 0 or not np.isfinite(s).all():
        raise InvalidInputError("scores must be a non-empty array of finite numbers")
    n_thresholds = check_int(n_thresholds, "n_thresholds", minimum=1)
    if direction not in ("at_least", "at_most"):
        raise InvalidInputError(f"direction must be 'at_least' or 'at_most', got {direction!r}")
    ordered = np.sort(s)[::-1] if direction == "at_least" else np.sort(s)  # best first
    counts = np.ceil(np.arange(1, n_thresholds + 1) * s.size / n_thresholds).astype(np.int64)
    grid = ordered[np.clip(counts, 1, s.size) - 1]
    _, first = np.unique(grid, return_index=True)
    return grid[np.sort(first)]


def choose_threshold(
    p_hat_heldout: Any,
    outcomes_heldout: Any,
    target_rate: float,
    confidence: float = 0.95,
    direction: Literal["at_least", "at_most"] = "at_least",
    thresholds: Sequence[float] | np.ndarray | None = None,
    min_accepted: int = 50,
    n_thresholds: int = 100,
) -> ThresholdResult:
    """Acceptance threshold with a Clopper-Pearson guarantee, by fixed-sequence testing.

    Args:
        p_hat_heldout: ``(n,)`` held-out scores (predicted probability of success for
            ``"at_least"``; predicted violation probability or value for ``"at_most"``).
        outcomes_heldout: ``(n,)`` 0/1 outcomes: 1 = success (at_least) or violation (at_most).
        target_rate: required success rate (at_least) or allowed violation rate (at_most).
        confidence: 1 - alpha, in (0, 1).
        direction: ``"at_least"`` accepts score >= t and returns the smallest passing t;
            ``"at_most"`` accepts score <= t and returns the largest passing t.
        thresholds: the grid, fixed before looking at outcomes. Default
            (:func:`quantile_thresholds`): ``n_thresholds`` score quantiles, the scores at which
            1/n_thresholds, 2/n_thresholds, ... of the held-out rows are accepted, so each step of
            the sequence adds about n / n_thresholds rows, and the grid depends on the scores'
            ranks only (scores crowded into a narrow band get as many steps). A dense fixed grid,
            e.g. 1,001 points over [0, 1], may add a row or two per step near the target, where
            the first dip of the bound ends the sequence.
        n_thresholds: size of the default quantile grid (ignored with ``thresholds``).
        min_accepted: the sequence starts at the first grid threshold (in testing order)
            accepting at least this many held-out rows (a few rows cannot pass the bound, and a
            failed first test would end the sequence).

    Returns:
        A :class:`ThresholdResult`; the maths and assumptions are in the module docstring.
    """
    s = as_float_array(p_hat_heldout, "p_hat_heldout").reshape(-1)
    y = as_float_array(outcomes_heldout, "outcomes_heldout").reshape(-1)
    if s.shape != y.shape or s.size == 0:
        raise ShapeError(f"scores and outcomes must be non-empty 1-D of equal length, got {np.shape(p_hat_heldout)} and {np.shape(outcomes_heldout)}")
    if not np.isfinite(s).all():
        raise NonFiniteError("p_hat_heldout holds NaN or infinite values")
    if not np.isin(y, (0.0, 1.0)).all():
        raise InvalidInputError("outcomes_heldout must be 0/1 (the exact binomial bound needs binary outcomes)")
    if direction not in ("at_least", "at_most"):
        raise InvalidInputError(f"direction must be 'at_least' or 'at_most', got {direction!r}")
    target_rate = check_real(target_rate, "target_rate", low=0.0, high=1.0, low_open=True, high_open=True)
    confidence = check_real(confidence, "confidence", low=0.0, high=1.0, low_open=True, high_open=True)
    min_accepted = check_int(min_accepted, "min_accepted", minimum=1)
    n_thresholds = check_int(n_thresholds, "n_thresholds", minimum=1)
    if thresholds is None:
        grid = np.sort(quantile_thresholds(s, n_thresholds, direction))
    else:
        grid = np.unique(as_float_array(thresholds, "thresholds").reshape(-1))
        if grid.size == 0 or not np.isfinite(grid).all():
            raise InvalidInputError("thresholds must be a non-empty sequence of finite numbers")
    at_least = direction == "at_least"
    # Testing order: most conservative first.
    grid = grid[::-1] if at_least else grid
    order = np.argsort(-s if at_least else s, kind="stable")
    s_sorted, y_sorted = s[order], y[order]
    cum = np.concatenate([[0.0], np.cumsum(y_sorted)])  # (n + 1,)
    if at_least:  # rows with s >= t are a prefix of the descending order
        n_t = np.searchsorted(-s_sorted, -grid, side="right")
    else:  # rows with s <= t are a prefix of the ascending order
        n_t = np.searchsorted(s_sorted, grid, side="right")
    k_t = cum[n_t]
    if at_least:
        bound = clopper_pearson_lower(k_t, n_t, confidence)
        passed = bound >= target_rate
    else:
        bound = clopper_pearson_upper(k_t, n_t, confidence)
        passed = bound <= target_rate
    start = int(np.argmax(n_t >= min_accepted)) if (n_t >= min_accepted).any() else grid.size
    chosen = None
    n_tested = 0
    for i in range(start, grid.size):
        n_tested += 1
        if not passed[i]:
            break
        chosen = i
    if chosen is None:
        return ThresholdResult(None, direction, float(target_rate), float(confidence), 0, 0,
                               math.nan, math.nan, int(s.size), n_tested)
    n_acc, k_acc = int(n_t[chosen]), int(k_t[chosen])
    return ThresholdResult(float(grid[chosen]), direction, float(target_rate), float(confidence),
                           n_acc, k_acc, k_acc / n_acc, float(bound[chosen]), int(s.size), n_tested)


# ---------------------------------------------------------------------- the deployed rule
Scope = Literal["accepted", "acted"]
SCOPES: tuple[str, ...] = ("acted", "accepted")


@dataclass(frozen=True)
class RuleGuarantee:
    """What :func:`calibrate` established for a decision rule (see :func:`calibrate`).

    Attributes:
        threshold: the rule's raw threshold, or None when no candidate threshold passed (then
            the calibrated rule accepts nothing; with scope "acted" it also abstains instead of
            falling back, since the fallback's actions were part of what failed).
        target, confidence: the required success rate and the confidence 1 - alpha.
        scope: ``"accepted"`` (success of the chosen action among the states where the rule
            accepted a candidate) or ``"acted"`` (among the states where it acted at all,
            fallback choices included).
        success: what counted as success (a measurement name, or the intent's desired set).
        n_states: validation states used.
        n_in_scope, n_successes: validation states in scope at the threshold, and how many of
            their chosen actions succeeded in their fresh rollout.
        empirical_rate, bound: n_successes / n_in_scope, and its one-sided Clopper-Pearson lower
            bound at ``confidence`` (>= target when the threshold passed; nan when none did).
        coverage: fraction of the validation states in scope at the threshold.
        n_tested: candidate thresholds tested (the sequence stops at the first failure).
    """

    threshold: float | None
    target: float
    confidence: float
    scope: str
    success: str
    n_states: int
    n_in_scope: int
    n_successes: int
    empirical_rate: float
    bound: float
    coverage: float
    n_tested: int

    @property
    def passed(self) -> bool:
        return self.threshold is not None

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain JSON-able values (nan becomes None), with ``passed`` and the
        ``statement``, for a run's results file."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = None if isinstance(v, float) and math.isnan(v) else v
        out.update(passed=self.passed, statement=self.statement())
        return out

    def statement(self) -> str:
        """The guarantee in one sentence (or why there is none)."""
        if self.threshold is None:
            acts = ("accepts nothing and abstains everywhere" if self.scope == "acted"
                    else "accepts nothing (its fallback still acts, outside the guarantee)")
            return (f"no threshold met the target {self.target} at confidence {self.confidence} on "
                    f"{self.n_states} validation states: the calibrated rule {acts}")
        where = ("in the states where it accepts a candidate" if self.scope == "accepted"
                 else "in the states where it acts (fallback choices included)")
        return (f"with probability >= {self.confidence} over the {self.n_states} validation states, the rule's chosen "
                f"action succeeds ({self.success}) with probability >= {self.target} {where}, for a new state "
                f"drawn from the validation states' distribution (validation: {self.n_successes}/{self.n_in_scope}, "
                f"lower bound {self.bound:.4f}, coverage {self.coverage:.3f})")


class CalibratedRule(DecisionRule):
    """A decision rule at its calibrated threshold, with the :class:`RuleGuarantee` it carries.

    It chooses exactly as ``rule.with_threshold(guarantee threshold)`` (``inf``-strict when
    none passed); :meth:`with_threshold` returns the plain rule at another threshold, which no
    longer carries the guarantee."""

    def __init__(self, rule: DecisionRule, guarantee: RuleGuarantee) -> None:
        if not isinstance(rule, DecisionRule):
            raise InvalidInputError(f"rule must be a DecisionRule, got {type(rule).__name__}")
        self.rule, self.guarantee = rule, guarantee
        self.score, self.k, self.fallback, self.threshold = rule.score, rule.k, rule.fallback, rule.threshold

    def __repr__(self) -> str:
        return f"CalibratedRule({self.rule!r}, target={self.guarantee.target}, confidence={self.guarantee.confidence})"

    def with_threshold(self, threshold: float) -> DecisionRule:  # type: ignore[override]
        return self.rule.with_threshold(threshold)

    def table(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        return self.rule.table(X, groups)

    def _decide(self, T: np.ndarray, valid: np.ndarray, keys: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.rule._decide(T, valid, keys)


def calibration_set(
    simulator: RolloutSimulator,
    policy: BaselinePolicy,
    states: Sequence[Any],
    proposals: Sequence[Sequence[Any]] | Callable[[Any, np.random.Generator], Sequence[Any]],
    featurize: Callable[[Any, Any], Any],
    measurements: Sequence[Measurement],
    seed: int,
    *,
    progress: bool = False,
    max_policy_steps: int = 10_000,
) -> AffordanceDataset:
    """The single-rollout calibration set of :func:`calibrate`: for every validation state, its
    candidate actions, each rolled out ONCE (restore the state, apply the candidate, follow
    ``policy``), by :func:`~affordance.consequences.estimate_consequences` with ``n_rollouts=1``.

    Args:
        simulator, policy, featurize, measurements: as for ``estimate_consequences``.
        states: the validation states: drawn from the distribution the rule will meet, and not
            used to fit the predictor.
        proposals: each state's candidates in the order they are drawn (a sequence per state), or
            ``proposals(state, rng) -> candidates``, called with its own stream per state,
            ``SeedSequence(seed, spawn_key=(i,))``, distinct from the rollouts'
            ``(row, 0)`` streams. Draw them as the deployed agent will (the same k and order).
        seed: root seed of the proposals and the rollouts. Use another seed than the labels the
            predictor was fitted on: the outcomes must be fresh.

    Returns:
        An :class:`~affordance.AffordanceDataset` with one row per (state, candidate), in state
        order and, within a state, in the order drawn; ``groups`` = the state's position in
        ``states``, ``extras["candidate"]`` = the candidate's position, ``Y`` = the 0/1 (or
        measured) outcome of the single rollout, ``metadata["calibration_set"] = True``.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidInputError(f"seed must be a non-negative int (the calibration set is seeded), got {seed!r}")
    if len(states) == 0:
        raise InvalidInputError("calibration_set needs at least one validation state")
    if not callable(proposals) and len(proposals) != len(states):
        raise ShapeError(f"proposals must hold one sequence of candidates per state: {len(states)} states, "
                         f"{len(proposals)} proposal lists (for the same candidates in every state pass "
                         "affordance.evaluation.Proposals(actions) or a function (state, rng) -> actions)")
    flat_states: list[Any] = []
    flat_actions: list[Any] = []
    state_of: list[int] = []
    position: list[int] = []
    for i, state in enumerate(states):
        if callable(proposals):
            cands = list(proposals(state, np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(i,)))))
        else:
            cands = list(proposals[i])
        if not cands:
            raise InvalidInputError(f"state {i} has no candidate actions")
        for j, a in enumerate(cands):
            flat_states.append(state)
            flat_actions.append(a)
            state_of.append(i)
            position.append(j)
    with warnings.catch_warnings():  # one rollout per row is the point here, not a label-noise problem
        warnings.filterwarnings("ignore", message="one rollout per row")
        data = estimate_consequences(simulator, policy, flat_states, flat_actions, featurize, measurements,
                                     n_rollouts=1, seed=int(seed), groups=state_of,
                                     progress=progress, max_policy_steps=max_policy_steps,
                                     metadata={"calibration_set": True})
    return AffordanceDataset(data.X, data.Y, data.measurements, groups=data.groups, metadata=data.metadata,
                             extras={**data.extras, "candidate": np.asarray(position, dtype=np.int64)})


def _success_rows(rule: DecisionRule, data: AffordanceDataset,
                  success: str | Callable[[np.ndarray, Sequence[Measurement]], Any] | None) -> tuple[np.ndarray, str]:
    """``(N,)`` 0/1 success of each row's single rollout, and a description of the event."""
    ms = data.measurements
    Y = np.asarray(data.Y, dtype=np.float64)
    if callable(success):
        out = np.asarray(success(Y, ms))
        if out.shape != (Y.shape[0],) or not np.isin(out, (0, 1, True, False)).all():
            raise InvalidInputError(f"success(Y, measurements) must return ({Y.shape[0]},) 0/1 or bool, got "
                                    f"shape {out.shape}")
        return out.astype(np.float64), getattr(success, "__name__", "success(Y)")
    probability = [m.name for m in ms if m.is_probability]

    def binary(name: str) -> np.ndarray:
        col = Y[:, measurement_index(ms, name)]
        if not np.isin(col, (0.0, 1.0)).all():
            raise InvalidInputError(
                f"measurement {name!r} must be a 0/1 outcome of ONE rollout per candidate (calibration_set makes "
                f"such a set); got values such as {np.unique(col)[:5].tolist()}")
        return col

    if success is not None:
        if not isinstance(success, str):
            raise InvalidInputError(f"success must be a measurement name or a callable, got {success!r}")
        return binary(success), f"{success} = 1"
    score = rule.score
    if isinstance(score, IntentMargin):
        intent = score.filter.intent
        relative_name = getattr(intent, "measurement", None) if getattr(intent, "relative", False) else None
        if relative_name is not None:  # "near the state's best": success is that measurement's event
            if relative_name in probability:
                col = binary(relative_name)
                if getattr(intent, "sense", "max") == "max":
                    return col, f"{relative_name} = 1"
                return 1.0 - col, f"{relative_name} = 0"
        else:
            for name in intent.measurement_names:
                if name in probability:
                    binary(name)
            try:
                return intent.contains(Y, ms).astype(np.float64), f"outcome in {intent!r}"
            except InvalidIntentError:  # a distribution or an intent with its own distance: not a set
                pass
    if isinstance(score, PredictedMeasurement) and score.name in probability:
        col = binary(score.name)
        return (col, f"{score.name} = 1") if score.sense == "max" else (1.0 - col, f"{score.name} = 0")
    if len(probability) == 1:
        return binary(probability[0]), f"{probability[0]} = 1"
    raise InvalidInputError(f"which outcome is a success? pass success=<one of {probability}> or "
                            "success=fn(Y, measurements)")


def auto_min_states(target: float, confidence: float) -> int:
    """The fewest states n at which a success rate of (1 + target) / 2 passes the test:
    ``clopper_pearson_lower(floor(n (1 + target) / 2), n, confidence) >= target`` (at least 10).
    E.g. 38 for target 0.8 and 78 for 0.9 at confidence 0.9. :func:`calibrate` starts its fixed
    sequence there: fewer states cannot pass unless nearly all succeed, and a failed first test
    ends the sequence."""
    target = check_real(target, "target", low=0.0, high=1.0, low_open=True, high_open=True)
    confidence = check_real(confidence, "confidence", low=0.0, high=1.0, low_open=True, high_open=True)
    half = (1.0 + target) / 2.0
    for upper in (500, 10_000, 200_000):  # scanned at once, a wider range only when needed
        n = np.arange(10, upper + 1)  # (N,) candidate counts
        passes = clopper_pearson_lower(np.floor(n * half), n, confidence) >= target
        if passes.any():
            return int(n[np.argmax(passes)])
    return 200_000


def calibrate(
    rule: DecisionRule,
    data: AffordanceDataset,
    target: float,
    confidence: float = 0.9,
    *,
    success: str | Callable[[np.ndarray, Sequence[Measurement]], Any] | None = None,
    scope: Scope = "acted",
    thresholds: Sequence[float] | np.ndarray | None = None,
    n_thresholds: int = 100,
    min_states: int | Literal["auto"] = "auto",
) -> CalibratedRule:
    """The rule's threshold, chosen so that the action it CHOOSES succeeds at a rate >= ``target``
    per state, with probability >= ``confidence``: state-level fixed-sequence testing.

    Let t be the rule's threshold and, for a state s with candidates drawn as deployed,
    c_t(s) the rule's choice. With ``scope="acted"`` (the default) the quantity is

        r(t) = P( the chosen action succeeds | the rule acts at t ),

    over a new state s, its candidates and the rollout of the choice: every action the deployed
    rule executes counts, fallback choices included, abstentions not (they execute nothing).
    ``scope="accepted"`` conditions on the rule having accepted a candidate instead (fallback
    choices excluded). With ``fallback="abstain"`` the two coincide. On the n
    validation states, let n_t be those in scope at t and k_t the successes among their chosen
    candidates' single fresh rollouts; H_t: r(t) < target is rejected when the Clopper-Pearson
    lower bound L(k_t, n_t) >= target. Thresholds are tested from the strictest down, starting
    at the first that puts at least ``min_states`` states in scope, and the sequence stops at
    the first H_t not rejected; the loosest rejected t is returned. (This is Learn-then-Test
    with fixed-sequence testing; docs/reference.md, *Statistics of the guarantees*.)

    Guarantee: P( r(t_hat) >= target ) >= confidence over the draw of the validation states and
    their rollouts, when (1) the validation states are i.i.d. from the distribution the rule
    will meet (exchangeable with the test states), with candidates drawn as deployed (same
    proposal process, k and order); (2) the predictor and everything else in the rule were fixed
    without these states' outcomes (fitted on other data); (3) each outcome is one fresh
    rollout, independent of the labels the predictor saw, under the policy that will follow the
    action. Given which states are in scope (a function of the features only), their outcomes
    are i.i.d. Bernoulli(r(t)), so the exact binomial test applies; the order of the tested
    thresholds depends on the scores only, so fixed-sequence testing needs no union bound. It
    is a rate over states, not a promise for each state, and says nothing about the states
    where the rule abstains (report the coverage beside it).

    Args:
        rule: a :class:`~affordance.selection.DecisionRule` (its threshold is replaced).
        data: the calibration set (:func:`calibration_set`): one row per (state, candidate),
            ``groups`` naming the state, a state's rows in the order drawn, single-rollout
            outcomes.
        target, confidence: in (0, 1).
        success: what counts as success of one rollout: a 0/1 probability measurement's name, or
            ``fn(Y, measurements) -> (N,) bool``. Default: the outcome lies in the rule's intent
            (e.g. ``AtMost("drop", 0.2)``: drop = 0; for a relative intent such as
            ``NearBest("success", d)``, its measurement's event), else the rule's predicted
            probability measurement (1 for sense "max", 0 for "min"), else the only probability
            measurement.
        scope: ``"acted"`` or ``"accepted"`` (see above). ``"acted"`` is what
            :func:`affordance.evaluation.evaluate` reports as the rule's success.
        thresholds: raw candidate thresholds to test (any order; tested strictest first).
            Default: ``n_thresholds`` quantiles of each state's best candidate score.
        min_states: the sequence starts where at least this many states are in scope.
            ``"auto"`` (default): :func:`auto_min_states`, the fewest states at which a success
            rate halfway between ``target`` and 1 would pass, so that one early miss among a
            handful of states does not end the sequence before it reaches thresholds the data
            can support (it depends on target and confidence only, not on outcomes, so the
            guarantee is unchanged).

    Returns:
        A :class:`CalibratedRule`; its ``guarantee`` says what holds. When no threshold passes a
        ``UserWarning`` says so and the rule accepts nothing (with ``scope="acted"`` it abstains
        everywhere: the fallback's actions were part of what failed).
    """
    if not isinstance(rule, DecisionRule):
        raise InvalidInputError(f"rule must be a DecisionRule (affordance.selection), got {type(rule).__name__}")
    if isinstance(rule, CalibratedRule):
        rule = rule.rule
    if not isinstance(data, AffordanceDataset):
        raise InvalidInputError(f"data must be an AffordanceDataset (calibration_set makes one), got "
                                f"{type(data).__name__}")
    if data.groups is None:
        raise InvalidInputError("the calibration set needs groups naming each row's state (calibration_set sets them)")
    if "n_rollouts" in data.extras and not np.all(np.asarray(data.extras["n_rollouts"]) == 1):
        raise InvalidInputError("calibrate needs ONE fresh rollout per candidate (n_rollouts=1, as calibration_set "
                                f"makes); this set has n_rollouts {np.unique(data.extras['n_rollouts']).tolist()}")
    target = check_real(target, "target", low=0.0, high=1.0, low_open=True, high_open=True)
    confidence = check_real(confidence, "confidence", low=0.0, high=1.0, low_open=True, high_open=True)
    if scope not in SCOPES:
        raise InvalidInputError(f"scope must be one of {list(SCOPES)}, got {scope!r}")
    min_states = auto_min_states(target, confidence) if min_states == "auto" else check_int(
        min_states, "min_states", minimum=1)
    n_thresholds = check_int(n_thresholds, "n_thresholds", minimum=1)
    ok, event = _success_rows(rule, data, success)  # (N,)
    T, valid, rows, _states = rule.padded_table(data.X, data.groups)  # (n, k, c), (n, k), (n, k)
    n = T.shape[0]
    outcome = np.where(valid, ok[np.maximum(rows, 0)], 0.0)  # (n, k) success of each candidate
    sign = rule.score.sign
    considered = valid if rule.k is None else valid & (np.cumsum(valid, axis=1) <= rule.k)
    if thresholds is None:
        best = np.where(considered, T[..., 0], -np.inf).max(axis=1)  # (n,) each state's best key
        keys = quantile_thresholds(best, n_thresholds, "at_least")
    else:
        raw = as_float_array(thresholds, "thresholds").reshape(-1)
        if raw.size == 0 or np.isnan(raw).any():
            raise InvalidInputError("thresholds must be a non-empty sequence of numbers")
        keys = np.unique(sign * raw)[::-1]
    n_in = np.zeros(keys.size, dtype=np.int64)  # (J,) states in scope at each threshold
    k_in = np.zeros(keys.size, dtype=np.int64)  # (J,) their successes
    step = max(1, 2**20 // max(1, T.shape[0] * T.shape[1]))  # thresholds decided at once
    for j in range(0, keys.size, step):
        index, accepted, _ = rule.decide_many(T, valid, keys[j:j + step] * sign)  # (J', n)
        in_scope = accepted if scope == "accepted" else index >= 0
        hit = np.take_along_axis(np.broadcast_to(outcome, (index.shape[0], *outcome.shape)),
                                 np.maximum(index, 0)[..., None], axis=2)[..., 0]  # (J', n)
        n_in[j:j + step] = in_scope.sum(axis=1)
        k_in[j:j + step] = (hit * in_scope).sum(axis=1)
    bound = clopper_pearson_lower(k_in, n_in, confidence)  # (J,)
    # the fixed sequence: from the first threshold with min_states in scope (scores only), stop at
    # the first bound below the target (outcomes are read only along this sequence)
    start = int(np.argmax(n_in >= min_states)) if (n_in >= min_states).any() else keys.size
    fails = np.flatnonzero(bound[start:] < target)
    stop = start + (int(fails[0]) if fails.size else keys.size - start)  # first failure (or the end)
    n_tested = min(stop + 1, keys.size) - start
    chosen = None
    if stop > start:
        j = stop - 1
        chosen = (float(keys[j]), int(n_in[j]), int(k_in[j]), float(bound[j]), float(n_in[j]) / n)
    if chosen is None:
        none = RuleGuarantee(None, target, confidence, scope, event, n, 0, 0, math.nan, math.nan, 0.0, n_tested)
        strict = rule.with_threshold(math.inf * sign)
        if scope == "acted":  # its fallback's actions failed too: act nowhere rather than unguaranteed
            strict.fallback = "abstain"
        warnings.warn(f"calibrate: {none.statement()}", UserWarning, stacklevel=2)
        return CalibratedRule(strict, none)
    key, n_t, k_t, lower, coverage = chosen
    g = RuleGuarantee(key * sign, target, confidence, scope, event, n, n_t, k_t, k_t / n_t, lower, coverage, n_tested)
    return CalibratedRule(rule.with_threshold(key * sign), g)
