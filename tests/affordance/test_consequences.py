"""Monte-Carlo consequence estimation on a toy stochastic simulator with known answers."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from affordance.consequences import RolloutSimulator, estimate_consequences
from affordance.errors import InvalidInputError, UnknownMeasurementError
from affordance.measurements import Measurement
from affordance.policies import CallablePolicy, RandomPolicy

MS = [Measurement("success", kind="probability"), Measurement("steps", kind="value", unit="s")]


class CoinWalk:
    """State: success probability q. Action a in {0, 1}: a = 1 doubles the chance of a slip.

    After the action the policy takes 2 more steps (each adds 1 to the step count); success
    is a coin flip with probability q (a = 0) or q / 2 (a = 1) drawn from the reset rng.
    Expected outcome: success = q * (1 - a / 2), steps = 3.
    """

    def __init__(self, bad: str = "") -> None:
        self.bad = bad

    def reset_to(self, state: float, rng: np.random.Generator) -> Any:
        self.q, self.rng, self.t = state, rng, 0
        return self.t

    def step(self, action: Any) -> tuple[Any, bool]:
        if self.t == 0:
            self.q = self.q * (1.0 - action / 2.0)
        self.t += 1
        return self.t, self.t >= 3 and self.bad != "never_done"

    def measure(self) -> Mapping[str, float]:
        if self.bad == "missing":
            return {"success": 1.0}
        if self.bad == "prob_out":
            return {"success": 2.0, "steps": 3.0}
        if self.bad == "nan":
            return {"success": 1.0, "steps": float("nan")}
        slipped = float(self.rng.random() < 0.25)  # a per-episode flag, not a measurement
        return {"success": float(self.rng.random() < self.q), "steps": float(self.t), "extra": 1.0,
                "slipped": slipped, "bad_extra": "x"}


def run(sim: Any = None, seed: int | None = 0, n_rollouts: int = 200, order: list[int] | None = None,
        ids: bool = False) -> Any:
    states = [0.2, 0.9, 0.5, 0.9]
    actions = [0, 1, 0, 0]
    idx = order or list(range(4))
    return estimate_consequences(
        sim or CoinWalk(), RandomPolicy(2), [states[i] for i in idx], [actions[i] for i in idx],
        featurize=lambda s, a: [s, a], measurements=MS, n_rollouts=n_rollouts, seed=seed,
        groups=[f"g{i}" for i in idx], progress=False, row_ids=idx if ids else None,
    )


def test_protocol() -> None:
    assert isinstance(CoinWalk(), RolloutSimulator)


def test_estimates_match_expected_consequences() -> None:
    ds = run(n_rollouts=400)
    expected = np.array([0.2, 0.45, 0.5, 0.9])
    np.testing.assert_allclose(ds.column("success"), expected, atol=0.1)
    np.testing.assert_array_equal(ds.column("steps"), 3.0)
    np.testing.assert_array_equal(ds.X, [[0.2, 0], [0.9, 1], [0.5, 0], [0.9, 0]])
    std = ds.extras["Y_std"][:, 0]
    np.testing.assert_allclose(std, np.sqrt(ds.Y[:, 0] * (1 - ds.Y[:, 0])), atol=1e-9)
    assert ds.metadata == {"policy": "random", "seed": 0, "n_rollouts": 400, "estimator": "monte_carlo_mean"}
    assert (ds.extras["n_rollouts"] == 400).all()


def test_results_do_not_depend_on_processing_order() -> None:
    a = run()
    b = run(order=[3, 2, 1, 0], ids=True)
    np.testing.assert_array_equal(a.Y, b.Y[::-1])
    shards = [run(order=[0, 1], ids=True), run(order=[2, 3], ids=True)]
    np.testing.assert_array_equal(a.Y, np.concatenate([s.Y for s in shards]))
    c = run(seed=1)
    assert not np.array_equal(a.Y, c.Y)


def test_seed_none_is_recorded_and_reproducible() -> None:
    a = run(seed=None, n_rollouts=20)
    b = run(seed=a.metadata["seed"], n_rollouts=20)
    np.testing.assert_array_equal(a.Y, b.Y)


@pytest.mark.parametrize(
    ("bad", "err", "msg"),
    [
        ("missing", UnknownMeasurementError, "no value for measurement 'steps'"),
        ("prob_out", InvalidInputError, "probability in \\[0, 1\\]"),
        ("nan", InvalidInputError, "must be finite"),
        ("never_done", InvalidInputError, "max_policy_steps=10000"),
    ],
)
def test_bad_outcomes_are_reported(bad: str, err: type[Exception], msg: str) -> None:
    with pytest.raises(err, match=msg):
        run(CoinWalk(bad), n_rollouts=2)


def test_argument_validation() -> None:
    pol = CallablePolicy(lambda o, r: 0, name="zero")
    with pytest.raises(InvalidInputError, match="n_rollouts"):
        estimate_consequences(CoinWalk(), pol, [0.5], [0], lambda s, a: [s], MS, 0, seed=0, progress=False)
    with pytest.raises(ValueError, match="same length"):
        estimate_consequences(CoinWalk(), pol, [0.5], [0, 1], lambda s, a: [s], MS, 1, seed=0, progress=False)


def test_per_episode_extras_are_averaged_per_row() -> None:
    ds = estimate_consequences(
        CoinWalk(), RandomPolicy(2), [0.2, 0.9], [0, 1], featurize=lambda s, a: [s, a],
        measurements=MS, n_rollouts=400, seed=0, progress=False, extras=("slipped", "extra"))
    np.testing.assert_allclose(ds.extras["slipped"], 0.25, atol=0.06)  # (n,) means of 0/1 flags
    np.testing.assert_array_equal(ds.extras["extra"], [1.0, 1.0])
    assert ds.extras["slipped"].shape == (2,)
    # the same streams: asking for extras changes no measurement
    plain = estimate_consequences(
        CoinWalk(), RandomPolicy(2), [0.2, 0.9], [0, 1], featurize=lambda s, a: [s, a],
        measurements=MS, n_rollouts=400, seed=0, progress=False)
    np.testing.assert_array_equal(ds.Y, plain.Y)
    assert "slipped" not in plain.extras


@pytest.mark.parametrize(
    ("extras", "err", "msg"),
    [
        (("absent",), UnknownMeasurementError, "no value for the extra 'absent'"),
        (("bad_extra",), InvalidInputError, "extra 'bad_extra' is not a number"),
        (("success",), InvalidInputError, "other than the measurements"),
        (("Y_std",), InvalidInputError, "other than the measurements"),
        (("slipped", "slipped"), InvalidInputError, "distinct"),
    ],
)
def test_bad_extras_are_reported(extras: tuple[str, ...], err: type[Exception], msg: str) -> None:
    with pytest.raises(err, match=msg):
        estimate_consequences(CoinWalk(), RandomPolicy(2), [0.5], [0], lambda s, a: [s], MS, 2,
                              seed=0, progress=False, extras=extras)
