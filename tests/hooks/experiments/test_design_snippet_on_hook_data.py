"""DESIGN.md section 3's snippet, run as written on real data: labels rolled out in the hook simulator.

The snippet's lines below are verbatim; only X and Y come from a small ``gam run`` (the tiny run
shared by the pipeline tests: 2C, its straight-lift baseline's labels of every TAG) instead of
random numbers.
"""

from __future__ import annotations

import numpy as np
import pytest

from affordance import AffordanceDataset
from tests.hooks.tiny_run import tiny_run


@pytest.mark.slow
def test_design_snippet_runs_on_hook_labels() -> None:
    _root, summary = tiny_run()
    labels = AffordanceDataset.load(summary.folder.labels / "SLM.npz")
    X, Y = np.array(labels.X), np.array(labels.Y)
    assert X.shape[0] >= 10 and X.shape[1] == 12 + 512 and Y.shape == (X.shape[0], 3)

    # --- DESIGN.md section 3, verbatim ---
    from affordance import Measurement, MLPAffordancePredictor
    from affordance.filters import IntentFilter
    from affordance.intents import AllOf, AtLeast, AtMost

    ms = [Measurement(name="success", kind="probability"),
          Measurement(name="drop", kind="probability"),
          Measurement(name="ngom", kind="value", unit="m")]
    pred = MLPAffordancePredictor(measurements=ms, random_state=0).fit(X, Y)  # X (n, d), Y (n, 3)
    Y_hat = pred.predict(X)                                                     # (n, 3)
    intent = AllOf([AtLeast("success", 0.8), AtMost("ngom", 0.2)])             # strategy IV
    mask = IntentFilter(pred, intent).accept(X)                                 # (n,) bool
    # --- end of the snippet ---

    assert [m.name for m in labels.measurements] == [m.name for m in ms]
    assert Y_hat.shape == Y.shape and np.isfinite(Y_hat).all()
    assert mask.dtype == bool and mask.shape == (X.shape[0],)
    expected = (Y_hat[:, 0] >= 0.8) & (Y_hat[:, 2] <= 0.2)  # the paper's rule, epsilon = 0
    np.testing.assert_array_equal(mask, expected)
