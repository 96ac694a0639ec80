"""affordance.statistics: the evaluation statistics moved from domains/hooks/experiments/evaluation.py.

The recorded values were printed by the domain's own functions before the move (same inputs,
same seeds); the core must give them bit for bit, and the domain's wrappers (in %) too.
"""

from __future__ import annotations

import numpy as np
import pytest

from affordance.errors import InvalidInputError, ShapeError
from affordance.statistics import (
    binomial_interval,
    cluster_bootstrap_rate,
    cluster_bootstrap_ratio,
    normal_quantile,
    paired_cluster_bootstrap,
)


def _inputs() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    scenes = rng.integers(0, 15, size=120)
    accept = rng.random(120) < 0.6
    success = (rng.random(120) < 0.7).astype(float)
    diff = rng.normal(0.1, 0.5, size=120)
    return scenes, accept, success, diff


# printed by domains.hooks.experiments.evaluation at commit d1398e0 (before the move), in %
RECORDED = {
    "rate_95": [55.066619915848534, 78.46153846153847],
    "rate_90_500_3": [57.351960784313725, 75.87493566649509],
    "paired_95": [1.866818949086261, 16.186456916695438],
    "paired_90_700_11": [3.633912454443211, 15.126098214879569],
    "ratio_stream": [56.88407415680143, 76.8928798474253],
}


def test_values_recorded_before_the_move_are_reproduced_bit_for_bit() -> None:
    scenes, accept, success, diff = _inputs()
    assert normal_quantile(0.975) == 1.9599639845400536 and normal_quantile(0.8) == 0.8416212335729144
    assert binomial_interval(37, 50, 0.95) == (0.5965523212719344, 0.8536994156034454)
    assert binomial_interval(0, 10, 0.9) == (0.0, 0.2588655508930522)
    assert binomial_interval(10, 10, 0.9) == (0.7411344491069478, 1.0)
    assert binomial_interval(0, 0, 0.9) == (None, None)
    got = {
        "rate_95": cluster_bootstrap_rate(scenes, accept, success, 0.95),
        "rate_90_500_3": cluster_bootstrap_rate(scenes, accept, success, 0.9, n_boot=500, seed=3),
        "paired_95": paired_cluster_bootstrap(scenes, diff, 0.95),
        "paired_90_700_11": paired_cluster_bootstrap(scenes, diff, 0.9, n_boot=700, seed=11),
        "ratio_stream": cluster_bootstrap_ratio(scenes, success, np.ones(120), 0.95, 300, 5, stream=(2, 4)),
    }
    for key, (lo, hi) in got.items():
        assert [100.0 * lo, 100.0 * hi] == RECORDED[key], key  # type: ignore[operator]


def test_the_hook_domain_uses_the_core_and_gives_the_recorded_values() -> None:
    from domains.hooks.experiments import evaluation as hooks_eval

    scenes, accept, success, diff = _inputs()
    assert hooks_eval.binomial_interval is binomial_interval and hooks_eval.normal_quantile is normal_quantile
    assert hooks_eval.scene_bootstrap_interval(scenes, accept, success, 0.95) == RECORDED["rate_95"]
    assert hooks_eval.paired_scene_bootstrap(scenes, diff, 0.9, n_boot=700, seed=11) == RECORDED["paired_90_700_11"]
    assert hooks_eval._scene_ratio_interval(scenes, success, np.ones(120), 0.95, 300, 5,
                                            stream=(2, 4)) == RECORDED["ratio_stream"]


def test_cluster_bootstrap_widens_when_outcomes_cluster() -> None:
    clusters = np.repeat(np.arange(20), 10)
    rng = np.random.default_rng(0)
    spread = rng.choice([0.0, 1.0], size=200)
    clustered = np.repeat(rng.choice([0.0, 1.0], size=20), 10)
    every = np.ones(200, dtype=bool)
    lo_s, hi_s = cluster_bootstrap_rate(clusters, every, spread, 0.95)
    lo_c, hi_c = cluster_bootstrap_rate(clusters, every, clustered, 0.95)
    assert lo_s is not None and hi_s is not None and lo_c is not None and hi_c is not None
    assert lo_s < spread.mean() < hi_s and lo_c < clustered.mean() < hi_c
    assert hi_c - lo_c > 2.0 * (hi_s - lo_s)
    assert cluster_bootstrap_rate(clusters, np.zeros(200, dtype=bool), spread, 0.95) == (None, None)


def test_bad_inputs_name_the_value() -> None:
    with pytest.raises(ShapeError, match="equal, non-empty"):
        paired_cluster_bootstrap(np.arange(5), np.zeros(4), 0.9)
    with pytest.raises(InvalidInputError, match="confidence must be in"):
        binomial_interval(3, 10, 1.5)
    with pytest.raises(InvalidInputError, match="n_boot"):
        cluster_bootstrap_ratio(np.arange(3), np.ones(3), np.ones(3), 0.9, n_boot=0)
