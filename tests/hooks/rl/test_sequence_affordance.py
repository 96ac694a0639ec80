"""SequenceAffordancePolicy (AffSeq): the best of the 12 constant sequences under a MAP, chosen
once per episode and repeated.

A fake problem whose best constant is known (the sweep block of one action says "free"), the
drop tie-break on a stub predictor, the observation-size check, the file round trip and the
core's policy protocol. The hook env runs only in the experiments' slow test.
"""

from __future__ import annotations

import numpy as np
import pytest

from affordance import BaselinePolicy
from affordance.checks import check_predictor
from affordance.errors import DatasetError, DatasetIntegrityError
from affordance.measurements import Measurement
from affordance.policies import is_deterministic
from affordance.rollouts import as_policy
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.measurements import HOOK_MEASUREMENTS
from domains.hooks.rl.sequence_affordance import (
    SequenceAffordanceConfig,
    SequenceAffordancePolicy,
    candidate_features,
    fit_sequence_model,
)

A, F, BASE = 12, 10, 3
D = BASE + A * F


def _fake(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """k TAGs: base observation noise; every action's sweep block is "blocked" (feature 0 in
    [0.05, 0.2]) but one free action's (feature 0 below 0.01); a constant succeeds exactly when
    its action is free. Returns (observations (k, D), Y (k, A, 3), the free action (k,))."""
    obs = rng.normal(size=(k, D))
    free = rng.integers(A, size=k)
    sweep = obs[:, BASE:].reshape(k, A, F)
    sweep[:, :, 0] = rng.uniform(0.05, 0.2, size=(k, A))
    sweep[np.arange(k), free, 0] = rng.uniform(0.0, 0.01, size=k)
    Y = np.zeros((k, A, 3))
    Y[np.arange(k), free, 0] = 1.0
    Y[:, :, 2] = 0.02
    return obs, Y, free


@pytest.fixture(scope="module")
def fitted() -> SequenceAffordancePolicy:
    obs, Y, _ = _fake(np.random.default_rng(0), 150)
    return fit_sequence_model(obs, Y, SequenceAffordanceConfig(seed=0, gb_max_iter=40, features="sweep"), base_size=BASE, measurements=HOOK_MEASUREMENTS,
                              meta={"task": "fake"})


def test_the_policy_picks_the_known_best_constant_and_repeats_it(fitted):
    obs, _, free = _fake(np.random.default_rng(1), 100)
    rng = np.random.default_rng(2)
    picks = []
    for o, f in zip(obs, free, strict=True):
        fitted.start_episode()
        first = fitted.act(o, rng)
        # later steps repeat it whatever they observe (here: another TAG's observation)
        assert fitted.act(obs[(int(f) + 1) % len(obs)], rng) == first == fitted.act(obs[0], rng)
        picks.append(first)
    assert np.mean(np.asarray(picks) == free) >= 0.95
    # a caller that never calls start_episode still decides once per max_actions steps
    fitted.start_episode()
    seen = [fitted.act(o, rng) for o in obs[:4] for _ in range(3)]
    assert seen == [a for a in picks[:4] for _ in range(3)]


def test_the_decision_is_the_best_predicted_success_then_the_least_predicted_drop_of_the_full_map(fitted):
    obs, _, _ = _fake(np.random.default_rng(8), 40)
    for o in obs:
        Y = fitted.predictor.predict(fitted.features(o))  # all three measurements, one predict
        assert fitted.choose(o) == int(np.lexsort((np.arange(A), Y[:, 1], -Y[:, 0]))[0])
        np.testing.assert_array_equal(fitted.predict(o), Y)


def test_the_candidate_rows_hold_each_actions_sweep_block_and_one_hot():
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(2, D)).astype(np.float32)
    shift, scale = np.full(D, 0.5, np.float32), np.full(D, 2.0, np.float32)
    X = candidate_features(obs, shift, scale, base_size=BASE, n_actions=A, n_sweep=F)
    assert X.shape == (2 * A, F + A)
    z = (obs - shift) / scale
    np.testing.assert_allclose(X[A + 5, :F], z[1, BASE + 5 * F: BASE + 6 * F], rtol=1e-6)
    np.testing.assert_array_equal(X[A + 5, F:], np.eye(A)[5])
    Xo = candidate_features(obs, shift, scale, base_size=BASE, n_actions=A, n_sweep=F, features="sweep+obs")
    assert Xo.shape == (2 * A, BASE + F + A)
    np.testing.assert_allclose(Xo[7, :BASE], z[0, :BASE], rtol=1e-6)
    np.testing.assert_allclose(Xo[7, BASE:BASE + F], z[0, BASE + 7 * F: BASE + 8 * F], rtol=1e-6)


class _Stub:
    """A predictor whose success ties actions 4 and 8 (drop 0.3 and 0.1), the rest lower."""

    measurements = tuple(HOOK_MEASUREMENTS)

    def predict(self, X: np.ndarray) -> np.ndarray:
        a = np.argmax(X[:, -A:], axis=1)
        success = np.where((a == 4) | (a == 8), 0.9, 0.5)
        drop = np.where(a == 4, 0.3, np.where(a == 8, 0.1, 0.0))
        return np.column_stack([success, drop, np.zeros(len(a))])


def test_a_tie_in_predicted_success_goes_to_the_lower_predicted_drop():
    policy = SequenceAffordancePolicy(_Stub(), np.zeros(D), np.ones(D), base_size=BASE)  # type: ignore[arg-type]
    assert policy.choose(np.zeros(D)) == 8
    wide = SequenceAffordancePolicy(_Stub(), np.zeros(D), np.ones(D), base_size=BASE,  # type: ignore[arg-type]
                                    tie_delta=0.5)
    assert wide.choose(np.zeros(D)) in {i for i in range(A) if i not in (4, 8)}  # drop 0 within 0.5 of the best


def test_a_wrong_observation_or_layout_is_refused(fitted):
    rng = np.random.default_rng(4)
    with pytest.raises(InvalidConfigError, match="'egocentric-sweep' observations of 123 numbers"):
        fitted.act(np.zeros(BASE), rng)  # the egocentric observation alone
    with pytest.raises(InvalidConfigError, match="shift and scale"):
        SequenceAffordancePolicy(fitted.predictor, np.zeros(D + 1), np.ones(D + 1), base_size=BASE)
    with pytest.raises(InvalidConfigError, match="feature set"):
        SequenceAffordancePolicy(fitted.predictor, np.zeros(D), np.ones(D), base_size=BASE, features="obs")
    with pytest.raises(InvalidConfigError, match="takes 22 features"):  # sweep rows, a sweep+obs layout
        SequenceAffordancePolicy(fitted.predictor, np.zeros(D), np.ones(D), base_size=BASE, features="sweep+obs")
    only_success = _Stub()
    only_success.measurements = (Measurement(name="success", kind="probability"),)  # type: ignore[misc]
    with pytest.raises(InvalidConfigError, match="success and drop"):
        SequenceAffordancePolicy(only_success, np.zeros(D), np.ones(D), base_size=BASE)  # type: ignore[arg-type]


def test_save_and_load_give_identical_decisions_and_a_damaged_file_is_refused(fitted, tmp_path):
    from domains.hooks.rl.baselines import make_policy

    path = fitted.save(tmp_path / "policy.npz")
    back = SequenceAffordancePolicy.load(path)
    obs, _, _ = _fake(np.random.default_rng(5), 60)
    assert [back.choose(o) for o in obs] == [fitted.choose(o) for o in obs]
    np.testing.assert_array_equal(back.predict(obs[0]), fitted.predict(obs[0]))
    assert back.meta == {"task": "fake"} and back.name == "AffSeq" and back.max_actions == 3
    made = make_policy("AffSeq", agent_path=str(path))  # how labelling and the evaluation load it
    assert isinstance(made, SequenceAffordancePolicy) and made.name == "AffSeq"
    assert [made.choose(o) for o in obs[:20]] == [fitted.choose(o) for o in obs[:20]]
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (tmp_path / "bad.npz").write_bytes(bytes(raw))
    with pytest.raises(DatasetIntegrityError):
        SequenceAffordancePolicy.load(tmp_path / "bad.npz")
    fitted.predictor.save(tmp_path / "map.npz")  # type: ignore[attr-defined]
    with pytest.raises(DatasetError, match="format"):
        SequenceAffordancePolicy.load(tmp_path / "map.npz")  # a predictor is not a policy


def test_it_is_a_deterministic_baseline_policy_of_the_core(fitted):
    assert isinstance(fitted, BaselinePolicy) and as_policy(fitted) is fitted
    assert is_deterministic(fitted)
    rng = np.random.default_rng(6)
    state = rng.bit_generator.state
    fitted.start_episode()
    fitted.act(np.zeros(D, np.float32), rng)
    assert rng.bit_generator.state == state  # deterministic = True is honest: the generator is not read
    obs, Y, _ = _fake(np.random.default_rng(7), 20)
    X = candidate_features(obs, fitted._shift, fitted._scale, base_size=BASE, n_actions=A, n_sweep=F)
    assert check_predictor(fitted.predictor, X, Y.reshape(-1, 3), skip=("save_load",))
    with pytest.raises(InvalidConfigError, match="too few TAGs"):
        fit_sequence_model(obs[:1], Y[:1], SequenceAffordanceConfig(features="sweep"), base_size=BASE,
                           measurements=HOOK_MEASUREMENTS)
    with pytest.raises(InvalidConfigError, match="needs each TAG's scene"):
        fit_sequence_model(obs, Y, SequenceAffordanceConfig(), base_size=BASE, measurements=HOOK_MEASUREMENTS)


def test_auto_features_take_the_base_observation_only_where_held_out_training_tags_gain_from_it():
    rng = np.random.default_rng(9)
    k = 90
    cfg = SequenceAffordanceConfig(seed=0, gb_max_iter=20, cv_folds=3, cv_draws=1)
    groups = np.arange(k) // 3
    # the best constant is told by the base observation (3 where obs[0] > 0, else 9); the sweep is noise
    obs = rng.normal(size=(k, D))
    best = np.where(obs[:, 0] > 0, 3, 9)
    Y = np.zeros((k, A, 3))
    Y[np.arange(k), best, 0] = 1.0
    policy = fit_sequence_model(obs, Y, cfg, base_size=BASE, measurements=HOOK_MEASUREMENTS, groups=groups)
    selection = policy.meta["feature_selection"]
    assert policy.features_kind == "sweep+obs" == selection["chosen"]
    assert selection["scores"]["sweep+obs"] > 0.9 > 0.6 > selection["scores"]["sweep"]
    # told by the sweep: the smaller input is kept
    obs2, Y2, _ = _fake(np.random.default_rng(10), k)
    assert fit_sequence_model(obs2, Y2, cfg, base_size=BASE, measurements=HOOK_MEASUREMENTS,
                              groups=groups).features_kind == "sweep"
    # too few TAGs or scenes to compare on: the sweep alone, no scores
    few = fit_sequence_model(obs[:6], Y[:6], cfg, base_size=BASE, measurements=HOOK_MEASUREMENTS, groups=groups[:6])
    assert few.features_kind == "sweep" and few.meta["feature_selection"]["scores"] == {}
