"""Interval estimates for evaluations: exact binomial intervals and cluster bootstraps.

Success among n independent episodes with k successes gets the two-sided exact
(Clopper-Pearson) interval at ``confidence`` c: each side is the one-sided bound at level
(1 + c) / 2 (:func:`binomial_interval`).

Episodes that share a cluster (the states of one map, the grasps of one scene, the episodes of
one user group) are not independent trials, and the binomial interval is then narrower than the
evidence warrants. The cluster bootstrap resamples whole clusters with replacement: with
per-cluster sums K_g = sum of the numerator over cluster g and N_g of the denominator, each of B
resamples draws G cluster indices g_1..g_G uniformly with replacement and computes

    r* = sum_b K_{g_b} / sum_b N_{g_b},

skipping resamples whose denominator is 0; the interval is the (1 - c) / 2 and (1 + c) / 2
quantiles of r* (numpy's default linear interpolation; docs/reference.md,
*Evaluation statistics*). A rate among accepted episodes is
numerator = accepted * success, denominator = accepted (:func:`cluster_bootstrap_rate`); the
mean of a paired per-item difference is numerator = diff, denominator = 1
(:func:`paired_cluster_bootstrap`). The resamples are drawn from
``default_rng(SeedSequence([seed, G, *stream]))``, so an interval is a pure function of its
inputs and seed (the rate uses stream (), the paired difference stream (1,)).

All functions return fractions (a rate of 0.73, not 73 %).
"""

from __future__ import annotations

from statistics import NormalDist
from typing import Any

import numpy as np

from affordance.calibration import clopper_pearson_lower, clopper_pearson_upper
from affordance.errors import InvalidInputError, ShapeError

__all__ = [
    "binomial_interval",
    "cluster_bootstrap_rate",
    "cluster_bootstrap_ratio",
    "normal_quantile",
    "paired_cluster_bootstrap",
]


def _check_confidence(confidence: float) -> float:
    c = float(confidence)
    if not 0.0 < c < 1.0:
        raise InvalidInputError(f"confidence must be in (0, 1), got {confidence!r}")
    return c


def normal_quantile(level: float) -> float:
    """The standard normal quantile z with P(Z <= z) = ``level`` (1.96 at 0.975)."""
    return float(NormalDist().inv_cdf(level))


def binomial_interval(k: int, n: int, confidence: float) -> tuple[float | None, float | None]:
    """Two-sided exact (Clopper-Pearson) interval for k successes in n trials; (None, None) if n = 0."""
    if n == 0:
        return None, None
    level = 0.5 + _check_confidence(confidence) / 2.0
    return float(clopper_pearson_lower(k, n, level)), float(clopper_pearson_upper(k, n, level))


def cluster_bootstrap_ratio(clusters: Any, numerator: Any, denominator: Any, confidence: float,
                            n_boot: int = 2000, seed: int = 0, stream: tuple[int, ...] = ()) -> tuple[float, float]:
    """Percentile interval of sum(numerator) / sum(denominator) when whole clusters are resampled
    with replacement (module docstring). ``clusters``, ``numerator``, ``denominator``: (e,) per
    episode; resamples whose denominator is 0 are skipped."""
    confidence = _check_confidence(confidence)
    clusters = np.asarray(clusters)
    numerator, denominator = np.asarray(numerator, dtype=float), np.asarray(denominator, dtype=float)
    if clusters.ndim != 1 or clusters.size == 0 or numerator.shape != clusters.shape \
            or denominator.shape != clusters.shape:
        raise ShapeError(f"cluster_bootstrap_ratio needs equal, non-empty (e,) arrays, got clusters "
                         f"{clusters.shape}, numerator {numerator.shape}, denominator {denominator.shape}")
    if isinstance(n_boot, bool) or not isinstance(n_boot, int | np.integer) or n_boot < 1:
        raise InvalidInputError(f"n_boot must be an integer >= 1, got {n_boot!r}")
    ids, inv = np.unique(clusters, return_inverse=True)
    k = np.bincount(inv, weights=numerator, minlength=ids.size)  # (G,) per cluster
    n = np.bincount(inv, weights=denominator, minlength=ids.size)  # (G,)
    rng = np.random.default_rng(np.random.SeedSequence([seed, ids.size, *stream]))
    draw = rng.integers(0, ids.size, size=(n_boot, ids.size))  # (B, G) cluster indices
    kk, nn = k[draw].sum(axis=1), n[draw].sum(axis=1)
    rates = kk[nn > 0] / nn[nn > 0]
    if rates.size == 0:
        raise InvalidInputError("cluster_bootstrap_ratio: every resample has a zero denominator")
    lo, hi = np.quantile(rates, [0.5 - confidence / 2.0, 0.5 + confidence / 2.0])
    return float(lo), float(hi)


def cluster_bootstrap_rate(clusters: Any, accept: Any, success: Any, confidence: float,
                           n_boot: int = 2000, seed: int = 0) -> tuple[float | None, float | None]:
    """Percentile interval of the success rate among accepted episodes, whole clusters resampled
    with replacement. ``clusters``, ``accept`` (bool), ``success`` (0/1 or rates): (e,) per episode.
    Resamples that accept nothing are skipped; (None, None) if no episode is accepted."""
    clusters, accept = np.asarray(clusters), np.asarray(accept, dtype=bool)
    success = np.asarray(success, dtype=float)
    if not accept.any():
        return None, None
    return cluster_bootstrap_ratio(clusters, success * accept, accept.astype(float), confidence, n_boot, seed)


def paired_cluster_bootstrap(clusters: Any, diff: Any, confidence: float, n_boot: int = 2000,
                             seed: int = 0) -> tuple[float, float]:
    """Percentile interval of the mean of a paired per-item difference ``diff`` (e.g. the filtered
    minus the unfiltered outcome of the same state under common random numbers), whole clusters
    resampled with replacement. Pairing removes the between-item spread two separate intervals
    carry; resampling clusters keeps the items of one cluster together. (t,) inputs."""
    clusters, diff = np.asarray(clusters), np.asarray(diff, dtype=float)
    if diff.size == 0 or diff.shape != clusters.shape:
        raise ShapeError(f"paired_cluster_bootstrap needs equal, non-empty (t,) arrays, got "
                         f"{clusters.shape} and {diff.shape}")
    return cluster_bootstrap_ratio(clusters, diff, np.ones(diff.size), confidence, n_boot, seed, stream=(1,))
