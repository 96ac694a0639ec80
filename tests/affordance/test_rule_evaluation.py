"""affordance.evaluation: a decision rule against the unfiltered choice, on a problem whose
answer is known: an action a in [0, 1] succeeds with probability a."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from affordance import Measurement
from affordance.adapters.gym import GymState
from affordance.errors import InvalidInputError
from affordance.evaluation import Evaluation, Interval, Proposals, evaluate

MEASUREMENTS = [Measurement(name="success", kind="probability"),
                Measurement(name="effort", kind="value", bounds=(0, 1), unit="J")]


class CoinSimulator:
    """One-step episodes: action a succeeds when the rollout generator's uniform draw is below a."""

    def reset_to(self, state: Any, rng: np.random.Generator) -> Any:
        self.rng, self.state = rng, state
        return state

    def step(self, action: Any) -> tuple[Any, bool]:
        self.a = float(action)
        self.u = float(self.rng.random())
        return self.state, True

    def measure(self) -> dict[str, float]:
        return {"success": float(self.u < self.a), "effort": self.a}


class Best:
    """Choose the largest first feature if it reaches ``threshold``, else abstain."""

    def __init__(self, threshold: float = 0.0) -> None:
        self.threshold = threshold

    def choose(self, X: np.ndarray) -> Any:
        j = int(np.argmax(X[:, 0]))
        if X[j, 0] < self.threshold:
            return SimpleNamespace(index=None, accepted=False, n_drawn=X.shape[0], score=float("nan"))
        return SimpleNamespace(index=j, accepted=True, n_drawn=X.shape[0], score=float(X[j, 0]))


def _evaluate(rule: Any, **kw: Any) -> Evaluation:
    states = list(range(150))
    return evaluate(rule, CoinSimulator(), states, baseline=lambda obs, rng: 0.0,
                    proposals=lambda state, rng: list(rng.random(4)), features=lambda s, a: [a],
                    measurements=MEASUREMENTS, groups=[s // 10 for s in states], **kw)


def test_best_of_four_beats_the_first_proposal_by_what_theory_says() -> None:
    report = _evaluate(Best(), seeds=2, confidence=0.95)
    assert report.n_decisions == 300 and report.coverage.estimate == 1.0 and report.n_groups == 15
    assert isinstance(report.rule_success, Interval) and report.rule_success.method == "clopper-pearson"
    assert report.rule_success.contains(0.8)  # E[max of 4 uniforms] = 4/5
    assert report.unfiltered_success.contains(0.5)
    assert report.difference.contains(0.3) and report.difference.method == "cluster-bootstrap"
    assert report.discard_rate == pytest.approx(0.75)  # 4 examined, 1 executed
    effort = report.measurement("effort")
    assert effort.rule.method == "normal" and effort.rule.contains(0.8) and effort.unit == "J"


def test_the_two_episodes_of_a_decision_share_their_random_numbers() -> None:
    # the same uniform decides both episodes: a larger action can never do worse
    report = _evaluate(Best())
    ep = report.episodes
    assert np.all(ep.rule[:, 0] >= ep.unfiltered[:, 0])
    kept = ep.chosen == 0  # the rule kept the first proposal: the very same episode
    assert kept.any() and np.array_equal(ep.rule[kept], ep.unfiltered[kept])
    with pytest.raises(ValueError, match="read-only"):
        ep.rule[0, 0] = 0.0


def test_a_rule_that_abstains_is_scored_on_what_it_acted_on() -> None:
    report = _evaluate(Best(threshold=0.9))
    ep = report.episodes
    assert 0.2 < report.coverage.estimate < 0.5  # P(max of 4 >= 0.9) = 1 - 0.9^4 = 0.34
    assert np.isnan(ep.rule[~ep.acted]).all() and not np.isnan(ep.rule[ep.acted]).any()
    assert report.rule_success.n == int(ep.acted.sum()) and report.rule_success.estimate > 0.9 - 0.1
    assert report.meets(0.85) and not report.meets(0.999)


def test_results_depend_only_on_the_seeds() -> None:
    a, b = _evaluate(Best(), seeds=[3, 4]), _evaluate(Best(), seeds=[3, 4])
    assert a.table() == b.table() and np.array_equal(a.episodes.rule, b.episodes.rule)
    assert not np.array_equal(a.episodes.unfiltered, _evaluate(Best(), seeds=[5, 6]).episodes.unfiltered)


def test_the_table_and_the_figures() -> None:
    report = _evaluate(Best(), seeds=1)
    table = report.table()
    assert table.count("\n") == 6 and "| success `success`" in table and "mean `effort` (J)" in table
    fig = report.figure("risk_coverage", target=0.8)
    ax = fig.axes[0]
    assert ax.get_xlabel().startswith("coverage")
    with pytest.raises(InvalidInputError, match="reliability needs predicted success"):
        report.figure("reliability")
    with pytest.raises(InvalidInputError, match="figure kind"):
        report.figure("histogram")  # type: ignore[arg-type]


def test_the_reliability_figure_uses_the_rules_predictor(tmp_path: Any) -> None:
    class Oracle:  # predicts success exactly: P(success | a) = a
        measurements = MEASUREMENTS

        def predict(self, X: np.ndarray) -> np.ndarray:
            return np.column_stack([X[:, 0], X[:, 0]])

    rule = Best()
    rule.score = SimpleNamespace(predictor=Oracle())  # type: ignore[attr-defined]
    report = evaluate(rule, CoinSimulator(), list(range(100)), baseline=lambda obs, rng: 0.0,
                      proposals=lambda state, rng: list(rng.random(3)), features=lambda s, a: [a])
    assert report.success == "success"  # measurements read from the rule's predictor
    assert np.allclose(report.episodes.p_rule, report.episodes.rule[:, 1])
    report.figure("reliability", path=tmp_path / "reliability.png")
    assert (tmp_path / "reliability.png").read_bytes()[:4] == b"\x89PNG"


def test_proposals_from_spaces_policies_and_sequences() -> None:
    import gymnasium as gym

    rng = np.random.default_rng(0)
    box = Proposals(gym.spaces.Box(-1, 1, (2,), np.float32), k=5)(None, rng)
    assert len(box) == 5 and all(b.shape == (2,) and b.dtype == np.float32 and np.all(np.abs(b) <= 1) for b in box)
    disc = Proposals(gym.spaces.Discrete(3, start=2), k=50)(None, rng)
    assert set(disc) == {2, 3, 4}
    assert Proposals(lambda obs, rng: obs + 1, k=2)(1, rng) == [2, 2]
    assert Proposals(lambda obs: obs * 10, k=2)(GymState(observation=3, physics=None), rng) == [30, 30]
    assert Proposals(range(4))(None, rng) == [0, 1, 2, 3]
    with pytest.raises(InvalidInputError, match="k >= 1"):
        Proposals(gym.spaces.Discrete(3))
    with pytest.raises(InvalidInputError, match="take no k"):
        Proposals([0, 1], k=2)


def test_mistakes_are_named() -> None:
    with pytest.raises(InvalidInputError, match="choose"):
        _evaluate(object())
    with pytest.raises(InvalidInputError, match="measurements="):
        evaluate(Best(), CoinSimulator(), [0], baseline=lambda o, r: 0, proposals=[0.5], features=lambda s, a: [a])
    with pytest.raises(InvalidInputError, match="success must name a probability"):
        _evaluate(Best(), success="effort")
    with pytest.raises(InvalidInputError, match="reference"):
        _evaluate(Best(), reference="best")  # type: ignore[arg-type]


def test_first_accepted_of_the_library_counts_its_draws_as_discards() -> None:
    from affordance.selection import CallableScore, FirstAccepted

    rule = FirstAccepted(CallableScore(lambda X: X[:, 0]), threshold=0.5, fallback="first")
    report = _evaluate(rule, seeds=1)
    ep = report.episodes
    assert ep.acted.all()
    accepted = ep.accepted
    # the first candidate >= 0.5 is taken: n_drawn is its position + 1, and a fallback examined all 4
    assert np.array_equal(ep.n_drawn[accepted], ep.chosen[accepted] + 1) and (ep.n_drawn[~accepted] == 4).all()
    assert report.fallback_rate == pytest.approx((~accepted).mean())
    assert report.discard_rate == pytest.approx((ep.n_drawn.sum() - ep.n_drawn.size) / ep.n_drawn.sum())
    assert report.rule_success.contains(0.75 * 15 / 16 + 0.25 / 16)  # P(success) of the taken action
