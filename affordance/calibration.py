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
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
from scipy.stats import beta as beta_dist

from affordance._validation import as_float_array, check_int, check_real
from affordance.data import AffordanceDataset
from affordance.errors import (
    InvalidInputError,
    MeasurementMismatchError,
    NonFiniteError,
    ShapeError,
)
from affordance.predictors import AffordancePredictor

__all__ = [
    "CalibrationRow",
    "ReliabilityCurve",
    "RiskCoverageCurve",
    "ThresholdResult",
    "brier_score",
    "calibration_report",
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
            the sequence adds about n / n_thresholds rows. (A dense fixed grid, e.g. 1,001 points
            over [0, 1], adds a row or two per step near the target, and the first dip of the
            bound ends the sequence: it accepted 66 rows where 100 points accepted 553.)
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
