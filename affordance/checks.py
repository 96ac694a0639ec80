"""Conformance checks for user-defined measurements, intents, predictors and filters.

Like scikit-learn's ``check_estimator`` or Gymnasium's ``check_env``: each public function runs
many small ``_check_*`` functions and raises :class:`~affordance.errors.CheckFailedError`
(an ``AssertionError``) whose message starts with the name of the property that failed, e.g.
``"predictor fit_returns_self: fit returned None, expected the estimator itself"``. Each returns
the names of the checks it ran, so a test can assert that nothing was silently skipped.

>>> from affordance import Measurement
>>> from affordance.checks import check_measurement
>>> check_measurement(Measurement("success", kind="probability"))[:2]
('measurement_type', 'measurement_valid')
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.base import clone
from sklearn.exceptions import NotFittedError as SklearnNotFittedError

from affordance.errors import AffordanceError, CheckFailedError, InvalidInputError
from affordance.filters.base import Filter
from affordance.filters.intent_filter import IntentFilter
from affordance.intents.base import Intent, intent_distance, intent_types
from affordance.intents.compose import AnyOf, intent_from_json
from affordance.intents.metrics import Metric, SetDistance, TotalVariation, Wasserstein1
from affordance.measurements import Measurement, check_measurement_names
from affordance.predictors import AffordancePredictor, DistributionalPredictor

__all__ = ["check_filter", "check_intent", "check_measurement", "check_predictor"]

_EPSILONS = (0.0, 1e-3, 0.05, 0.2, 1.0, math.inf)


def _fail(subject: str, check: str, message: str) -> CheckFailedError:
    return CheckFailedError(f"{subject} {check}: {message}")


# --------------------------------------------------------------------------- measurements


def _check_measurement_type(m: Any) -> None:
    if not isinstance(m, Measurement):
        raise _fail("measurement", "measurement_type", f"expected a Measurement, got {type(m).__name__}")


def _check_measurement_valid(m: Measurement) -> None:
    try:
        rebuilt = type(m)(**m.model_dump())
    except AffordanceError as exc:
        raise _fail("measurement", "measurement_valid", f"{m!r} does not validate: {exc}") from None
    if rebuilt != m:
        raise _fail("measurement", "measurement_valid", f"rebuilding {m!r} gave {rebuilt!r}")


def _check_measurement_bounds(m: Measurement) -> None:
    lo, hi = m.resolved_bounds
    if math.isnan(lo) or math.isnan(hi) or not lo < hi:
        raise _fail("measurement", "measurement_bounds", f"{m.name!r}: bounds ({lo}, {hi}) need low < high")
    if m.kind == "probability" and not (0.0 <= lo and hi <= 1.0):
        raise _fail("measurement", "measurement_bounds", f"{m.name!r}: probability bounds ({lo}, {hi}) leave [0, 1]")


def _check_measurement_json(m: Measurement) -> None:
    text = m.model_dump_json()
    try:
        back = type(m).model_validate_json(text)
    except (AffordanceError, ValueError) as exc:
        raise _fail("measurement", "measurement_json_round_trip", f"{text} does not load back: {exc}") from None
    if back != m:
        raise _fail("measurement", "measurement_json_round_trip", f"{m!r} came back as {back!r}")


def _check_measurement_hash(m: Measurement) -> None:
    try:
        same = hash(m) == hash(m.model_copy()) == hash(type(m).model_validate_json(m.model_dump_json()))
    except TypeError as exc:
        raise _fail("measurement", "measurement_hash", f"{m!r} is not hashable: {exc}") from None
    if not same:
        raise _fail("measurement", "measurement_hash", f"equal copies of {m!r} hash differently")


def check_measurement(m: Measurement) -> tuple[str, ...]:
    """Check a measurement: validates, sane bounds, JSON round trip, stable hash."""
    _check_measurement_type(m)
    checks: list[tuple[str, Callable[[Measurement], None]]] = [
        ("measurement_valid", _check_measurement_valid),
        ("measurement_bounds", _check_measurement_bounds),
        ("measurement_json_round_trip", _check_measurement_json),
        ("measurement_hash", _check_measurement_hash),
    ]
    for _, fn in checks:
        fn(m)
    return ("measurement_type", *(name for name, _ in checks))


# --------------------------------------------------------------------------- intents


def _check_intent_type(intent: Any) -> None:
    if not isinstance(intent, Intent):
        raise _fail("intent", "intent_type", f"expected an Intent, got {type(intent).__name__}")


def _check_intent_names(intent: Intent) -> None:
    names = intent.measurement_names
    if not isinstance(names, tuple) or not names or not all(isinstance(n, str) and n for n in names):
        raise _fail("intent", "measurement_names", f"expected a non-empty tuple of names, got {names!r}")
    if len(set(names)) != len(names):
        raise _fail("intent", "measurement_names", f"names repeat: {names!r}")


def _check_intent_binds(intent: Intent, ms: Sequence[Measurement]) -> None:
    try:
        intent._bind(ms)
    except AffordanceError as exc:
        raise _fail("intent", "binds_to_measurements", str(exc)) from None


def _is_registered(intent: Intent) -> bool:
    tag = getattr(intent, "type", None)
    return isinstance(tag, str) and intent_types().get(tag) is type(intent)


def _check_intent_json(intent: Intent) -> None:
    text = intent.model_dump_json()
    loaders: list[Callable[[str], Any]] = [type(intent).model_validate_json]
    if _is_registered(intent):  # its type tag restores it, alone and nested
        loaders += [intent_from_json, Intent.model_validate_json]
    for load in loaders:
        try:
            back = load(text)
        except (AffordanceError, ValueError) as exc:
            raise _fail("intent", "json_round_trip", f"{text} does not load back: {exc}") from None
        if type(back) is not type(intent) or back != intent:
            raise _fail("intent", "json_round_trip", f"{intent!r} came back as {back!r}")
    if _is_registered(intent):
        nested = AnyOf([intent])
        back = intent_from_json(nested.model_dump_json())
        if back != nested or not isinstance(back, AnyOf) or type(back.intents[0]) is not type(intent):
            raise _fail("intent", "json_round_trip", f"AnyOf([{intent!r}]) came back as {back!r}")


def _check_intent_hash(intent: Intent) -> None:
    try:
        h = hash(intent)
        same = h == hash(intent) == hash(type(intent).model_validate_json(intent.model_dump_json()))
    except TypeError as exc:
        raise _fail("intent", "hash_stable", f"{intent!r} is not hashable: {exc}") from None
    if not same:
        raise _fail("intent", "hash_stable", f"equal copies of {intent!r} hash differently")


def _check_boxes_declared(intent: Intent) -> None:
    names = set(intent.measurement_names)
    for box in intent.boxes():
        extra = sorted(set(box) - names)
        if extra:
            raise _fail(
                "intent", "boxes_declared",
                f"a box constrains {extra}, which measurement_names {intent.measurement_names!r} do not list",
            )


def _check_box_set_nonempty(intent: Intent, ms: Sequence[Measurement]) -> None:
    try:
        intent._check_nonempty(ms)
    except AffordanceError as exc:
        raise _fail("intent", "desired_set_nonempty", str(exc)) from None


def _probe_points(intent: Intent, ms: Sequence[Measurement], rng: np.random.Generator, n: int) -> np.ndarray:
    """Points (n, m) spread over the measurements' ranges and around the intent's boundaries."""
    edges: dict[str, list[float]] = {m.name: [] for m in ms}
    if intent.has_boxes:
        for box in intent.boxes():
            for name, (lo, hi) in box.items():
                edges[name].extend(v for v in (lo, hi) if math.isfinite(v))
    Y = np.empty((n, len(ms)))
    for j, m in enumerate(ms):
        lo, hi = m.resolved_bounds
        e = edges[m.name]
        a = min([*e, 0.0]) - 1.0
        b = max([*e, 1.0]) + 1.0
        a, b = max(a, lo), min(b, hi)
        col = rng.uniform(a, b, size=n)
        if e:  # exact boundary values are where inclusive/exclusive bugs hide
            picks = rng.integers(0, n, size=min(n, 2 * len(e)))
            col[picks] = np.clip(rng.choice(e, size=picks.size), lo, hi)
        Y[:, j] = col
    return Y


def _inside_points(intent: Intent, ms: Sequence[Measurement], Y: np.ndarray) -> np.ndarray:
    """Rows of Y moved into each box of Y+ (per-axis clip), where the box meets the bounds."""
    out = []
    index = {m.name: j for j, m in enumerate(ms)}
    for box in intent.boxes():
        P = Y.copy()
        ok = True
        for name, (lo, hi) in box.items():
            blo, bhi = ms[index[name]].resolved_bounds
            lo2, hi2 = max(lo, blo), min(hi, bhi)
            if lo2 > hi2:
                ok = False
                break
            P[:, index[name]] = np.clip(P[:, index[name]], lo2, hi2)
        if ok:
            out.append(P)
    return np.concatenate(out) if out else Y[:0]


def _reads_samples(metric: Metric | None) -> bool:
    return metric is not None and metric.sample_input


def _as_input(metric: Metric | None, Y: np.ndarray, rng: np.random.Generator, ms: Sequence[Measurement], k: int) -> np.ndarray:
    """Point predictions for point metrics; k noisy samples around them for sample metrics."""
    if not _reads_samples(metric):
        return Y
    lo = np.array([m.resolved_bounds[0] for m in ms])
    hi = np.array([m.resolved_bounds[1] for m in ms])
    noisy = Y[None] + rng.normal(0.0, 0.05, size=(k, *Y.shape))
    return np.clip(noisy, lo, hi)


def _take(metric: Metric | None, Y: np.ndarray, rows: np.ndarray) -> np.ndarray:
    return Y[:, rows] if _reads_samples(metric) else Y[rows]


def _distance(intent: Intent, Y: np.ndarray, ms: Sequence[Measurement], metric: Metric | None,
              groups: np.ndarray | None, check: str = "distance_computes") -> np.ndarray:
    """The intent's distance as IntentFilter computes it; any error becomes a CheckFailedError."""
    try:
        return np.asarray(intent_distance(intent, Y, ms, metric, groups))
    except CheckFailedError:
        raise
    except Exception as exc:  # a user's distance may raise anything: report it as a failed check
        raise _fail("intent", check, f"{metric!r} raised {type(exc).__name__}: {exc}") from exc


def _check_distance_values(intent: Intent, Y: np.ndarray, ms: Sequence[Measurement], metric: Metric | None,
                           groups: np.ndarray | None) -> np.ndarray:
    n = Y.shape[1] if _reads_samples(metric) else Y.shape[0]
    d = _distance(intent, Y, ms, metric, groups)
    if d.shape != (n,):
        raise _fail("intent", "distance_shape", f"{metric!r} returned shape {d.shape}, expected ({n},)")
    if not np.issubdtype(d.dtype, np.number) or not np.all(np.isfinite(d)):
        raise _fail("intent", "distance_finite", f"{metric!r} returned non-finite distances {d[~np.isfinite(d)][:5]}")
    if np.any(d < 0.0):
        raise _fail("intent", "distance_nonnegative", f"{metric!r} returned negative distances {d[d < 0][:5]}")
    return d


def _check_zero_at(intent: Intent, inside: np.ndarray, ms: Sequence[Measurement], metric: Metric | None,
                   what: str) -> None:
    if inside.shape[0] == 0:
        return
    Y = np.broadcast_to(inside, (3, *inside.shape)).copy() if _reads_samples(metric) else inside
    d = _distance(intent, Y, ms, metric, None, "zero_inside")
    if d.shape != (inside.shape[0],) or np.any(d != 0.0):
        i = int(np.flatnonzero(d != 0.0)[0]) if d.shape == (inside.shape[0],) else 0
        raise _fail(
            "intent", "zero_inside",
            f"{metric!r} gives d = {float(np.ravel(d)[i])!r} at {inside[i].tolist()}, a point {what}",
        )


def _check_vectorised(intent: Intent, Y: np.ndarray, ms: Sequence[Measurement], metric: Metric | None, d: np.ndarray) -> None:
    looped = np.array([_distance(intent, _take(metric, Y, np.array([i])), ms, metric, None)[0] for i in range(d.size)])
    if not np.allclose(d, looped, rtol=1e-12, atol=1e-12):
        i = int(np.flatnonzero(~np.isclose(d, looped, rtol=1e-12, atol=1e-12))[0])
        raise _fail("intent", "vectorised_equals_rows", f"{metric!r}: row {i} gives {float(d[i])!r} in a batch but {float(looped[i])!r} alone")


def _check_states(intent: Intent, Y: np.ndarray, ms: Sequence[Measurement], metric: Metric | None, d: np.ndarray,
                  groups: np.ndarray, rng: np.random.Generator) -> None:
    """A relative intent: each state's candidates scored alone (groups=None) give the batch's
    answers, and permuting the rows (and their labels) permutes the answers."""
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g)
        alone = _distance(intent, _take(metric, Y, rows), ms, metric, None)
        if not np.allclose(alone, d[rows], rtol=1e-12, atol=1e-12):
            raise _fail("intent", "states_independent",
                        f"{metric!r}: state {g!r} scored alone differs from the same state in a batch of states")
    perm = rng.permutation(d.size)
    permuted = _distance(intent, _take(metric, Y, perm), ms, metric, groups[perm])
    if not np.allclose(permuted, d[perm], rtol=1e-12, atol=1e-12):
        raise _fail("intent", "permutation_equivariant", f"{metric!r}: permuted candidates do not get the permuted distances")


def _check_monotone_epsilon(intent: Intent, Y: np.ndarray, ms: Sequence[Measurement], metric: Metric | None,
                            d: np.ndarray, groups: np.ndarray | None) -> None:
    prev: np.ndarray | None = None
    for eps in _EPSILONS:
        try:
            if intent.relative:
                sat = np.asarray(intent.satisfied(Y, ms, eps, metric, groups=groups))
            else:
                sat = np.asarray(intent.satisfied(Y, ms, eps, metric))
        except Exception as exc:  # a user's satisfied() may raise anything
            raise _fail("intent", "satisfied_mask", f"satisfied(epsilon={eps}) raised {type(exc).__name__}: {exc}") from exc
        if sat.shape != d.shape or sat.dtype != bool:
            raise _fail("intent", "satisfied_mask", f"satisfied returned {sat.dtype} {sat.shape}, expected bool {d.shape}")
        if not np.array_equal(sat, d <= eps):
            raise _fail("intent", "satisfied_matches_distance", f"{metric!r}: satisfied(epsilon={eps}) differs from distance <= {eps}")
        if prev is not None and np.any(prev & ~sat):
            raise _fail("intent", "satisfied_monotone_in_epsilon", f"{metric!r}: a point satisfied at a smaller epsilon fails at epsilon={eps}")
        prev = sat
    if prev is not None and not prev.all():
        raise _fail("intent", "satisfied_monotone_in_epsilon", "not every point is satisfied at epsilon=inf")


def _default_metrics(intent: Intent) -> list[Metric]:
    if intent.has_boxes or intent.own_distance:
        return [SetDistance()]  # what IntentFilter passes when given no metric
    return [TotalVariation(), Wasserstein1()]  # a target distribution


def check_intent(
    intent: Intent,
    measurements: Sequence[Measurement],
    *,
    metrics: Sequence[Metric] | None = None,
    inside: Any = None,
    n: int = 64,
    seed: int = 0,
) -> tuple[str, ...]:
    """Check an intent against measurements, with each metric in ``metrics``.

    Properties: the measurement names are a tuple without repeats; the JSON round trip
    restores an equal object of the same type (also through ``intent_from_json`` and nested in
    ``AnyOf`` when its tag is registered); the hash is stable; the intent binds to the
    measurements; a set intent's boxes name only its measurements and its desired set meets
    the measurements' bounds; and for every metric, on ``n`` probe points drawn from
    ``numpy.random.default_rng(seed)`` (in 8 states for a relative intent): distances of shape
    (n,), finite, >= 0; 0 inside Y+ (set intents, except under Bernoulli violation, and at the
    rows of ``inside``); the vectorised distance equals the row-by-row one (for a relative
    intent: each state alone equals the batch, and permuting rows permutes distances);
    ``satisfied`` equals ``distance <= epsilon`` and is monotone in epsilon. For an intent
    that is not a union of boxes, its desired set counts as non-empty when a probe point or a
    row of ``inside`` has distance 0. Distances are computed as ``IntentFilter`` does (the
    intent's own distance when it has one). ``metrics`` defaults to ``[SetDistance()]``, or
    ``[TotalVariation(), Wasserstein1()]`` for a target distribution.

    Args:
        inside: optional points ``(r, m)`` known to be in Y+ (a small desired set the probe
            points may miss); not for relative intents.

    Raises:
        CheckFailedError: naming the property that failed; every defect of the intent, an
            exception raised by its own code included, is reported this way.
        InvalidInputError: ``inside`` has the wrong shape or is given for a relative intent.
    """
    _check_intent_type(intent)
    try:
        ms = check_measurement_names(measurements)
    except AffordanceError as exc:
        raise _fail("intent", "measurements", str(exc)) from None
    ran = ["intent_type"]

    def run(name: str, fn: Callable[[], Any], record: bool = True) -> Any:
        try:
            out = fn()
        except CheckFailedError:
            raise
        except Exception as exc:  # the intent's own code raised: that is a failed check too
            raise _fail("intent", name, f"{type(exc).__name__}: {exc}") from exc
        if record:
            ran.append(name)
        return out

    run("measurement_names", lambda: _check_intent_names(intent))
    run("json_round_trip", lambda: _check_intent_json(intent))
    run("hash_stable", lambda: _check_intent_hash(intent))
    run("binds_to_measurements", lambda: _check_intent_binds(intent, ms))
    has_boxes = bool(run("set_kind", lambda: intent.has_boxes, record=False))
    relative = bool(run("set_kind", lambda: intent.relative, record=False))
    if has_boxes:
        run("boxes_declared", lambda: _check_boxes_declared(intent))
        run("desired_set_nonempty", lambda: _check_box_set_nonempty(intent, ms))
    extra_inside = None
    if inside is not None:
        if relative:
            raise InvalidInputError(f"{intent!r} is relative: whether a point is desired depends on the other candidates, so inside= does not apply")
        extra_inside = np.asarray(inside, dtype=float)
        if extra_inside.ndim != 2 or extra_inside.shape[1] != len(ms):
            raise InvalidInputError(f"inside must have shape (r, {len(ms)}), got {extra_inside.shape}")
    if metrics is None:
        metrics = run("default_metrics", lambda: _default_metrics(intent), record=False)
    rng = np.random.default_rng(seed)
    probe = run("probe_points", lambda: _probe_points(intent, ms, rng, n), record=False)
    groups = rng.integers(0, 8, size=n) if relative else None
    box_inside = run("zero_inside", lambda: _inside_points(intent, ms, probe), record=False) if has_boxes else probe[:0]
    zero_inside_ran = False
    nonempty_seen = False
    for metric in metrics:
        try:
            intent.check_metric(metric)
        except Exception as exc:  # the intent refuses this metric
            raise _fail("intent", "accepts_metric", f"{type(exc).__name__}: {exc}") from exc
        Y = _as_input(metric, probe, rng, ms, k=5)
        d = _check_distance_values(intent, Y, ms, metric, groups)
        if has_boxes and not relative and not getattr(metric, "bernoulli", False):
            _check_zero_at(intent, box_inside, ms, metric, "inside the desired set")
            zero_inside_ran = True
        if extra_inside is not None and not getattr(metric, "bernoulli", False):
            _check_zero_at(intent, extra_inside, ms, metric, "passed as inside=")
            zero_inside_ran = True
        if not has_boxes and not nonempty_seen and not _reads_samples(metric):
            nonempty_seen = bool(np.any(d == 0.0)) or extra_inside is not None
        if relative:
            assert groups is not None
            _check_states(intent, Y, ms, metric, d, groups, rng)
        else:
            _check_vectorised(intent, Y, ms, metric, d)
        _check_monotone_epsilon(intent, Y, ms, metric, d, groups)
    if not has_boxes and (intent.own_distance or relative):
        if not nonempty_seen:
            raise _fail(
                "intent", "desired_set_nonempty",
                f"no probe point within the measurements' bounds has distance 0 to {intent!r}, so its desired "
                "set looks empty; if it is small, pass points of it as inside=[[...]]",
            )
        ran.append("desired_set_nonempty")
    ran += ["distance_values", *(["zero_inside"] if zero_inside_ran else []),
            *(["states_independent", "permutation_equivariant"] if relative else ["vectorised_equals_rows"]),
            "satisfied_monotone_in_epsilon"]
    return tuple(ran)


# --------------------------------------------------------------------------- predictors


def _is_estimator(obj: Any) -> bool:
    return hasattr(obj, "fit") and hasattr(obj, "get_params")


def _check_predictor_protocol(p: Any, m: int) -> tuple[Measurement, ...]:
    if not isinstance(p, AffordancePredictor):
        raise _fail("predictor", "protocol", f"{type(p).__name__} lacks .measurements or .predict(X)")
    try:
        ms = check_measurement_names(p.measurements)
    except AffordanceError as exc:
        raise _fail("predictor", "protocol", f"bad measurements: {exc}") from None
    if len(ms) != m:
        raise _fail("predictor", "protocol", f"{len(ms)} measurements but Y has {m} columns")
    return ms


def _check_get_params_clone(est: Any) -> None:
    try:
        params = est.get_params(deep=False)
        twin = clone(est)
    except Exception as exc:
        raise _fail("predictor", "get_params_clone", f"{type(exc).__name__}: {exc}") from None
    if type(twin) is not type(est) or twin is est:
        raise _fail("predictor", "get_params_clone", "clone did not return a new object of the same type")
    twin_params = twin.get_params(deep=False)
    if set(twin_params) != set(params) or any(repr(twin_params[k]) != repr(params[k]) for k in params):
        raise _fail("predictor", "get_params_clone", f"clone's parameters {twin_params!r} differ from {params!r}")


def _check_not_fitted(est: Any, X: np.ndarray) -> None:
    try:
        est.predict(X)
    except SklearnNotFittedError:
        return
    except Exception as exc:
        raise _fail("predictor", "not_fitted_error", f"predict before fit raised {type(exc).__name__}, expected NotFittedError") from None
    raise _fail("predictor", "not_fitted_error", "predict before fit returned instead of raising NotFittedError")


def _check_fit_returns_self(est: Any, X: np.ndarray, Y: np.ndarray) -> Any:
    out = est.fit(X, Y)
    if out is not est:
        raise _fail("predictor", "fit_returns_self", f"fit returned {type(out).__name__ if out is not None else None}, expected the estimator itself")
    return est


def _check_predict_output(p: Any, X: np.ndarray, ms: Sequence[Measurement]) -> np.ndarray:
    Y = p.predict(X)
    if not isinstance(Y, np.ndarray) or Y.shape != (X.shape[0], len(ms)):
        raise _fail("predictor", "predict_shape", f"predict returned {type(Y).__name__} of shape {np.shape(Y)}, expected ({X.shape[0]}, {len(ms)})")
    if not np.issubdtype(Y.dtype, np.floating):
        raise _fail("predictor", "predict_shape", f"predict returned dtype {Y.dtype}, expected floats")
    if not np.all(np.isfinite(Y)):
        raise _fail("predictor", "predict_finite", "predict returned NaN/inf")
    return Y


def _check_probability_range(Y: np.ndarray, ms: Sequence[Measurement]) -> None:
    for j, m in enumerate(ms):
        if m.kind == "probability" and (Y[:, j].min() < 0.0 or Y[:, j].max() > 1.0):
            raise _fail("predictor", "probability_range", f"{m.name!r} predicted in [{Y[:, j].min()}, {Y[:, j].max()}], outside [0, 1]")


def _check_predict_deterministic(p: Any, X: np.ndarray, Y: np.ndarray) -> None:
    if not np.array_equal(p.predict(X), Y):
        raise _fail("predictor", "predict_deterministic", "two predict calls on the same X differ")


def _check_fit_deterministic(make: Callable[[], Any], X: np.ndarray, Y: np.ndarray, first: np.ndarray) -> None:
    """Two fits with the same random_state predict the same (random_state=0 when it is None)."""

    def fresh() -> Any:
        est = make()
        if _is_estimator(est) and est.get_params(deep=False).get("random_state", 0) is None:
            est.set_params(random_state=0)
        return est

    probe = make()
    if _is_estimator(probe) and probe.get_params(deep=False).get("random_state", 0) is None:
        first = fresh().fit(X, Y).predict(X)
    again = fresh().fit(X, Y).predict(X)
    if np.shape(again) != np.shape(first) or not np.allclose(again, first, rtol=1e-5, atol=1e-6):
        gap = np.max(np.abs(np.asarray(again) - first)) if np.shape(again) == np.shape(first) else math.inf
        raise _fail("predictor", "fit_deterministic", f"two fits with the same random_state differ by up to {gap:.3g}")


def _expect_invalid_input(check: str, what: str, call: Callable[[], Any]) -> None:
    try:
        call()
    except InvalidInputError:
        return
    except Exception as exc:
        raise _fail("predictor", check, f"{what} raised {type(exc).__name__} ({exc}), expected an InvalidInputError") from None
    raise _fail("predictor", check, f"{what} was accepted, expected an InvalidInputError")


def _check_rejects_nan(p: Any, X: np.ndarray, Y: np.ndarray, make: Callable[[], Any] | None) -> None:
    bad = X.copy()
    bad[0, 0] = np.nan
    _expect_invalid_input("rejects_nan", "predict(X with NaN)", lambda: p.predict(bad))
    if make is not None:
        _expect_invalid_input("rejects_nan", "fit(X with NaN, Y)", lambda: make().fit(bad, Y))


def _check_rejects_wrong_n_features(p: Any, X: np.ndarray) -> None:
    wider = np.concatenate([X, X[:, :1]], axis=1)
    _expect_invalid_input("rejects_wrong_n_features", f"predict(X with {wider.shape[1]} features)", lambda: p.predict(wider))
    if X.shape[1] > 1:
        _expect_invalid_input("rejects_wrong_n_features", f"predict(X with {X.shape[1] - 1} features)", lambda: p.predict(X[:, :-1]))
    _expect_invalid_input("rejects_wrong_n_features", "predict(a 1-D row)", lambda: p.predict(X[0]))


def _check_predict_samples(p: Any, X: np.ndarray, ms: Sequence[Measurement]) -> None:
    S = p.predict_samples(X)
    if not isinstance(S, np.ndarray) or S.ndim != 3 or S.shape[1:] != (X.shape[0], len(ms)) or S.shape[0] < 1:
        raise _fail("predictor", "predict_samples_shape", f"predict_samples returned shape {np.shape(S)}, expected (k, {X.shape[0]}, {len(ms)})")
    if not np.all(np.isfinite(S)):
        raise _fail("predictor", "predict_samples_shape", "predict_samples returned NaN/inf")


def _check_save_load(p: Any, X: np.ndarray, Y: np.ndarray) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / "predictor"
        try:
            written = p.save(target)
            loaded = type(p).load(written if written is not None else target)
        except Exception as exc:
            raise _fail("predictor", "save_load_round_trip", f"{type(exc).__name__}: {exc}") from None
    if tuple(loaded.measurements) != tuple(p.measurements):
        raise _fail("predictor", "save_load_round_trip", "loaded predictor has different measurements")
    again = loaded.predict(X)
    if not np.allclose(again, Y, rtol=1e-6, atol=1e-7):
        raise _fail("predictor", "save_load_round_trip", f"loaded predictions differ by up to {np.max(np.abs(again - Y)):.3g}")


def check_predictor(
    predictor_or_factory: Any,
    X: np.ndarray,
    Y: np.ndarray,
    *,
    skip: Collection[str] = (),
) -> tuple[str, ...]:
    """Check a predictor (or a zero-argument factory of unfitted ones) on data ``X`` (n, d), ``Y`` (n, m).

    For an estimator (has ``fit`` and ``get_params``, the scikit-learn convention): get_params
    and clone work; predict before fit raises ``NotFittedError``; fit returns self; two fits
    with the same ``random_state`` predict the same; fit rejects NaN. For every predictor:
    the protocol (``measurements`` match Y's columns); predict returns finite floats of shape
    (n, m), probabilities in [0, 1], deterministically; predict rejects NaN and a wrong number
    of features with an ``InvalidInputError``; ``predict_samples`` (if present) returns
    (k, n, m); ``save``/``load`` (if present) round-trip. An estimator is cloned first, so the
    object passed in is never fitted or changed; an object without ``fit`` is taken as already
    fitted. Names in ``skip`` are not run.
    """
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0] or X.shape[0] < 2:
        raise InvalidInputError(f"check_predictor needs X (n, d) and Y (n, m) with n >= 2, got {X.shape} and {Y.shape}")
    is_factory = isinstance(predictor_or_factory, type) or (
        callable(predictor_or_factory) and not hasattr(predictor_or_factory, "predict")
    )
    make: Callable[[], Any] | None
    if is_factory:
        make = predictor_or_factory
    elif _is_estimator(predictor_or_factory):
        make = lambda: clone(predictor_or_factory)  # noqa: E731  (the caller's object stays untouched)
    else:
        make = None
    ran: list[str] = []
    if not is_factory and _is_estimator(predictor_or_factory) and "get_params_clone" not in skip:
        _check_get_params_clone(predictor_or_factory)  # before clone() is relied on below
    first = make() if make is not None else predictor_or_factory

    def run(name: str, fn: Callable[[], Any]) -> Any:
        if name in skip:
            return None
        out = fn()
        ran.append(name)
        return out

    ms = _check_predictor_protocol(first, Y.shape[1])
    ran.append("protocol")
    p = first
    if make is not None:
        run("get_params_clone", lambda: _check_get_params_clone(first) if _is_estimator(first) else None)
        run("not_fitted_error", lambda: _check_not_fitted(first, X))
        fitted = _check_fit_returns_self(first, X, Y)
        ran.append("fit_returns_self")
        p = fitted
    Y_hat = _check_predict_output(p, X, ms)
    ran.append("predict_shape")
    run("probability_range", lambda: _check_probability_range(Y_hat, ms))
    run("predict_deterministic", lambda: _check_predict_deterministic(p, X, Y_hat))
    if make is not None:
        run("fit_deterministic", lambda: _check_fit_deterministic(make, X, Y, Y_hat))
    run("rejects_nan", lambda: _check_rejects_nan(p, X, Y, make))
    run("rejects_wrong_n_features", lambda: _check_rejects_wrong_n_features(p, X))
    if isinstance(p, DistributionalPredictor):
        run("predict_samples_shape", lambda: _check_predict_samples(p, X, ms))
    if hasattr(p, "save") and hasattr(type(p), "load"):
        run("save_load_round_trip", lambda: _check_save_load(p, X, Y_hat))
    return tuple(ran)


# --------------------------------------------------------------------------- filters


def _check_filter_mask(flt: Any, X: np.ndarray) -> np.ndarray:
    mask = flt.accept(X)
    if not isinstance(mask, np.ndarray) or mask.dtype != bool or mask.shape != (X.shape[0],):
        raise _fail("filter", "accept_mask", f"accept returned {type(mask).__name__} {getattr(mask, 'dtype', '')} of shape {np.shape(mask)}, expected bool ({X.shape[0]},)")
    return mask


def check_filter(flt: Filter, X: np.ndarray, *, seed: int = 0, skip: Collection[str] = ()) -> tuple[str, ...]:
    """Check a filter on features ``X`` (n, d).

    Properties: ``accept`` returns a bool mask of shape (n,); the same mask twice; does not
    modify X; row-independent (a permuted or one-row batch gives the permuted / same answers,
    permutation from ``numpy.random.default_rng(seed)``); an empty batch gives an empty mask;
    for an ``IntentFilter`` of a relative intent, whose rows are one state's candidates,
    instead: permuted rows give the permuted mask, and ``accept(X, groups)`` equals each
    state's rows accepted alone;
    X with NaN raises ``InvalidInputError``. For an ``IntentFilter`` also: ``scores`` >= 0 and
    ``accept == scores <= epsilon``.
    """
    if not isinstance(flt, Filter):
        raise _fail("filter", "protocol", f"{type(flt).__name__} has no accept(X)")
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] < 1:
        raise InvalidInputError(f"check_filter needs X of shape (n, d) with n >= 1, got {X.shape}")
    ran = ["protocol"]
    snapshot = X.copy()
    mask = _check_filter_mask(flt, X)
    ran.append("accept_mask")
    if not np.array_equal(X, snapshot):
        raise _fail("filter", "no_mutation", "accept modified its input X")
    ran.append("no_mutation")

    def run(name: str, fn: Callable[[], None]) -> None:
        if name not in skip:
            fn()
            ran.append(name)

    def deterministic() -> None:
        if not np.array_equal(_check_filter_mask(flt, X), mask):
            raise _fail("filter", "deterministic", "two accept calls on the same X differ")

    def row_independent() -> None:
        perm = np.random.default_rng(seed).permutation(X.shape[0])
        if not np.array_equal(_check_filter_mask(flt, X[perm]), mask[perm]):
            raise _fail("filter", "row_independent", "accept on permuted rows is not the permuted mask")
        if not np.array_equal(_check_filter_mask(flt, X[:1]), mask[:1]):
            raise _fail("filter", "row_independent", "accept on the first row alone differs from the batch")
        if _check_filter_mask(flt, X[:0]).shape != (0,):
            raise _fail("filter", "row_independent", "an empty batch did not give an empty mask")

    def states_independent() -> None:
        # a relative intent's filter: the rows of X are the candidates of one state
        rng = np.random.default_rng(seed)
        perm = rng.permutation(X.shape[0])
        if not np.array_equal(_check_filter_mask(flt, X[perm]), mask[perm]):
            raise _fail("filter", "permutation_equivariant", "accept on permuted candidates is not the permuted mask")
        groups = rng.integers(0, 3, size=X.shape[0])
        batch = np.asarray(flt.accept(X, groups))  # type: ignore[call-arg]
        for g in np.unique(groups):
            rows = np.flatnonzero(groups == g)
            if not np.array_equal(_check_filter_mask(flt, X[rows]), batch[rows]):
                raise _fail("filter", "states_independent",
                            f"state {int(g)} accepted alone differs from the same state in a batch with groups")
        if _check_filter_mask(flt, X[:0]).shape != (0,):
            raise _fail("filter", "states_independent", "an empty batch did not give an empty mask")

    def rejects_nan() -> None:
        bad = X.copy()
        bad[0, 0] = np.nan
        try:
            flt.accept(bad)
        except InvalidInputError:
            return
        except Exception as exc:
            raise _fail("filter", "rejects_nan", f"accept(X with NaN) raised {type(exc).__name__}, expected an InvalidInputError") from None
        raise _fail("filter", "rejects_nan", "accept(X with NaN) was accepted, expected an InvalidInputError")

    def scores_consistent() -> None:
        assert isinstance(flt, IntentFilter)
        s = flt.scores(X)
        if s.shape != mask.shape or np.any(s < 0.0) or not np.array_equal(s <= flt.epsilon, mask):
            raise _fail("filter", "scores_consistent", "accept differs from scores <= epsilon or scores < 0")

    run("deterministic", deterministic)
    if isinstance(flt, IntentFilter) and flt.relative:
        run("states_independent", states_independent)
    else:
        run("row_independent", row_independent)
    run("rejects_nan", rejects_nan)
    if isinstance(flt, IntentFilter):
        run("scores_consistent", scores_consistent)
    return tuple(ran)
