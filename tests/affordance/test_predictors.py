"""MLPAffordancePredictor and EnsembleAffordancePredictor: learning, conventions, persistence."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from sklearn.base import clone

from affordance.archive import manifest_digest
from affordance.data import AffordanceDataset
from affordance.errors import (
    DatasetIntegrityError,
    InvalidInputError,
    MeasurementMismatchError,
    NonFiniteError,
    NotFittedError,
    ShapeError,
)
from affordance.measurements import Measurement
from affordance.predictors import (
    AffordancePredictor,
    DistributionalPredictor,
    EnsembleAffordancePredictor,
    MLPAffordancePredictor,
)

MS = [Measurement("success", kind="probability"), Measurement("ngom", kind="value", unit="m")]
FAST = dict(hidden_sizes=(32, 32), batch_size=128, max_steps=300, eval_every=50, patience=4)


def synthetic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """X (n, 4); true P(success) = sigmoid(3 x0 - 2 x1); ngom = 0.3 + 0.2 x2^2 + noise."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 4))
    p = 1.0 / (1.0 + np.exp(-(3 * X[:, 0] - 2 * X[:, 1])))
    ngom = 0.3 + 0.2 * X[:, 2] ** 2 + 0.01 * rng.normal(size=n)
    Y = np.stack([(rng.random(n) < p).astype(float), ngom], axis=1)
    groups = rng.integers(0, 30, size=n)
    return X, Y, p, groups


@pytest.fixture(scope="module")
def fitted() -> tuple[MLPAffordancePredictor, np.ndarray]:
    X, Y, _, groups = synthetic(2000, 0)
    est = MLPAffordancePredictor(MS, random_state=0, **FAST).fit(X, Y, groups=groups)
    return est, X


def test_learns_synthetic_function() -> None:
    X, Y, _, groups = synthetic(2000, 0)
    Xt, Yt, pt, _ = synthetic(1000, 1)
    est = MLPAffordancePredictor(MS, random_state=0, **FAST).fit(X, Y, groups=groups)
    P = est.predict(Xt)
    assert P.shape == (1000, 2)
    assert np.corrcoef(P[:, 0], pt)[0, 1] > 0.9  # the predicted probability tracks the true one
    eps = 1e-6
    bce = -np.mean(Yt[:, 0] * np.log(P[:, 0] + eps) + (1 - Yt[:, 0]) * np.log(1 - P[:, 0] + eps))
    base = Y[:, 0].mean()
    bce_const = -np.mean(Yt[:, 0] * np.log(base) + (1 - Yt[:, 0]) * np.log(1 - base))
    assert bce < 0.75 * bce_const
    assert np.mean(np.abs(P[:, 0] - pt)) < 0.1
    mae = np.mean(np.abs(P[:, 1] - Yt[:, 1]))
    mae_const = np.mean(np.abs(Yt[:, 1] - np.median(Y[:, 1])))
    assert mae < 0.5 * mae_const
    assert set(est.history_) == {"step", "train_loss", "val_loss"}
    assert est.history_["train_loss"][-1] < est.history_["train_loss"][0]


def test_protocol_and_fitted_attributes(fitted: tuple[MLPAffordancePredictor, np.ndarray]) -> None:
    est, _ = fitted
    assert isinstance(est, AffordancePredictor)
    assert [m.name for m in est.measurements] == ["success", "ngom"]
    assert est.n_features_in_ == 4 and 1 <= est.best_step_ <= est.n_steps_ <= 300
    assert est.random_state_ == 0


def test_sklearn_conventions() -> None:
    est = MLPAffordancePredictor(MS, hidden_sizes=(8,), random_state=3)
    params = est.get_params()
    assert params["hidden_sizes"] == (8,) and params["random_state"] == 3 and params["max_steps"] is None \
        and params["max_epochs"] is None
    c = clone(est)
    assert c.get_params()["hidden_sizes"] == (8,) and not hasattr(c, "model_")
    c.set_params(learning_rate=0.01)
    assert c.learning_rate == 0.01 and est.learning_rate == 1e-3


def test_not_fitted() -> None:
    with pytest.raises(NotFittedError, match="not fitted"):
        MLPAffordancePredictor(MS).predict(np.zeros((2, 4)))


def test_input_validation(fitted: tuple[MLPAffordancePredictor, np.ndarray]) -> None:
    est, _ = fitted
    with pytest.raises(ShapeError, match="fitted with 4"):
        est.predict(np.zeros((2, 5)))
    with pytest.raises(NonFiniteError, match="NaN or infinite"):
        est.predict(np.array([[0.0, np.nan, 0, 0]]))
    with pytest.raises(NonFiniteError):
        est.predict(np.array([[0.0, np.inf, 0, 0]]))
    new = MLPAffordancePredictor(MS, **FAST)
    X = np.zeros((10, 4))
    with pytest.raises(NonFiniteError):
        new.fit(np.full((10, 4), np.inf), np.zeros((10, 2)))
    with pytest.raises(ShapeError, match=r"\(10, 2\)"):
        new.fit(X, np.zeros((10, 3)))
    with pytest.raises(ShapeError, match="2-D"):
        new.fit(np.zeros(10), np.zeros((10, 2)))
    with pytest.raises(InvalidInputError, match="'success'"):
        new.fit(X, np.tile([1.5, 0.0], (10, 1)))
    with pytest.raises(InvalidInputError, match="hidden_sizes"):
        MLPAffordancePredictor(MS, hidden_sizes=()).fit(X, np.zeros((10, 2)))
    with pytest.raises(InvalidInputError, match="validation_fraction > 0"):
        MLPAffordancePredictor(MS, validation_fraction=0.0).fit(X, np.zeros((10, 2)))


def test_determinism_same_seed_identical() -> None:
    X, Y, _, _ = synthetic(500, 2)
    kw = dict(FAST, max_steps=60, early_stopping=False)
    a = MLPAffordancePredictor(MS, random_state=5, **kw).fit(X, Y).predict(X)
    b = MLPAffordancePredictor(MS, random_state=5, **kw).fit(X, Y).predict(X)
    c = MLPAffordancePredictor(MS, random_state=6, **kw).fit(X, Y).predict(X)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_fit_accepts_dataset() -> None:
    X, Y, _, groups = synthetic(400, 3)
    ds = AffordanceDataset(X, Y, MS, groups=groups)
    kw = dict(FAST, max_steps=40)
    a = MLPAffordancePredictor(MS, random_state=1, **kw).fit(ds).predict(X)
    b = MLPAffordancePredictor(MS, random_state=1, **kw).fit(X, Y, groups=groups).predict(X)
    np.testing.assert_array_equal(a, b)
    other = [Measurement("success", kind="probability"), Measurement("drop", kind="probability")]
    with pytest.raises(MeasurementMismatchError, match="differ"):
        MLPAffordancePredictor(other, **kw).fit(ds)


def test_save_load_round_trip(tmp_path: Path, fitted: tuple[MLPAffordancePredictor, np.ndarray]) -> None:
    est, X = fitted
    path = est.save(tmp_path / "map.gam")
    back = MLPAffordancePredictor.load(path)
    np.testing.assert_array_equal(back.predict(X), est.predict(X))
    assert back.get_params()["hidden_sizes"] == (32, 32)
    assert back.history_["train_loss"] == est.history_["train_loss"]
    with np.load(path, allow_pickle=False) as npz:
        assert "state.heads.weight" in npz.files


def test_load_detects_tampering(tmp_path: Path, fitted: tuple[MLPAffordancePredictor, np.ndarray]) -> None:
    est, _ = fitted
    path = est.save(tmp_path / "map.gam")
    with zipfile.ZipFile(path) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    manifest = json.loads(entries["manifest.json"])
    manifest["arrays"]["state.heads.bias"]["sha256"] = "0" * 64
    manifest["manifest_sha256"] = manifest_digest(manifest)  # an editor who restates the digest
    entries["manifest.json"] = json.dumps(manifest).encode()
    with zipfile.ZipFile(path, "w") as zf:
        for n, b in entries.items():
            zf.writestr(n, b)
    with pytest.raises(DatasetIntegrityError, match=r"checksum mismatch for 'state\.heads\.bias\.npy'"):
        MLPAffordancePredictor.load(path)


def test_probability_only_and_value_only_heads() -> None:
    X, Y, _, _ = synthetic(300, 4)
    p = MLPAffordancePredictor([MS[0]], **dict(FAST, max_steps=30)).fit(X, Y[:, :1]).predict(X)
    v = MLPAffordancePredictor([MS[1]], **dict(FAST, max_steps=30)).fit(X, Y[:, 1]).predict(X)
    assert p.shape == (300, 1) and v.shape == (300, 1)


def test_ensemble_is_distributional_and_round_trips(tmp_path: Path) -> None:
    X, Y, _, groups = synthetic(600, 5)
    base = MLPAffordancePredictor(MS, **dict(FAST, max_steps=60))
    ens = EnsembleAffordancePredictor(base, n_members=3, bootstrap=True, random_state=0).fit(X, Y, groups=groups)
    assert isinstance(ens, DistributionalPredictor)
    S = ens.predict_samples(X[:50])
    assert S.shape == (3, 50, 2)
    np.testing.assert_allclose(ens.predict(X[:50]), S.mean(axis=0))
    assert np.abs(S[0] - S[1]).max() > 1e-3 and np.abs(S[1] - S[2]).max() > 1e-3  # members differ
    back = EnsembleAffordancePredictor.load(ens.save(tmp_path / "ens.gam"))
    np.testing.assert_array_equal(back.predict_samples(X[:50]), S)
    assert back.member_seeds_ == ens.member_seeds_
    with pytest.raises(NotFittedError):
        EnsembleAffordancePredictor(base, n_members=2).predict(X)
    with pytest.raises(InvalidInputError, match="n_members"):
        EnsembleAffordancePredictor(base, n_members=1).fit(X, Y)


def test_passes_the_library_conformance_checks() -> None:
    from affordance.checks import check_predictor

    X, Y, _, _ = synthetic(200, 6)
    base = MLPAffordancePredictor(MS, hidden_sizes=(16,), max_steps=20, batch_size=64, eval_every=10, random_state=0)
    assert "save_load_round_trip" in check_predictor(base, X, Y)
    ens = EnsembleAffordancePredictor(base, n_members=2, random_state=0)
    assert "predict_samples_shape" in check_predictor(ens, X, Y)


def test_predict_accepts_read_only_arrays_without_warning() -> None:
    import warnings

    from affordance import Measurement, MLPAffordancePredictor

    rng = np.random.default_rng(0)
    X = rng.normal(size=(64, 3)).astype(np.float32)
    Y = (X[:, :1] > 0).astype(float)
    p = MLPAffordancePredictor(measurements=[Measurement(name="s", kind="probability")],
                               hidden_sizes=(8,), max_steps=5, random_state=0).fit(X, Y)
    X.setflags(write=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = p.predict(X)
    assert out.shape == (64, 1)


@pytest.mark.parametrize("device", ["bogus", "cuda:99", "", 0, None])
def test_device_is_validated_at_fit_not_in_the_constructor(device: object) -> None:
    est = MLPAffordancePredictor(MS, device=device, **dict(FAST, max_steps=2))  # type: ignore[arg-type]
    assert est.device == device  # the constructor only stores (scikit-learn convention)
    X, Y, _, _ = synthetic(40, 0)
    with pytest.raises(InvalidInputError, match=r"device") as info:
        est.fit(X, Y)
    assert repr(device) in str(info.value)
    if device == "bogus":
        assert "'cpu', 'cuda', 'cuda:<index>'" in str(info.value)


def test_numpy_scalar_parameters_fit_and_save(tmp_path: Path) -> None:
    X, Y, _, _ = synthetic(80, 0)
    est = MLPAffordancePredictor(MS, hidden_sizes=(np.int64(8),), learning_rate=np.float32(1e-2),
                                 max_steps=np.int64(5), batch_size=32, eval_every=5, random_state=np.int64(1)).fit(X, Y)
    back = MLPAffordancePredictor.load(est.save(tmp_path / "m"))
    np.testing.assert_array_equal(back.predict(X), est.predict(X))
    assert back.learning_rate == pytest.approx(1e-2) and back.max_steps == 5
    with pytest.raises(InvalidInputError, match="early_stopping must be True or False"):
        MLPAffordancePredictor(MS, early_stopping="yes").fit(X, Y)  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="learning_rate"):
        MLPAffordancePredictor(MS, learning_rate=True).fit(X, Y)


def _module_outputs(est: MLPAffordancePredictor, X: np.ndarray) -> np.ndarray:
    """predict() computed through the torch module itself (eval mode), as a reference."""
    import torch

    est.model_.eval()
    with torch.no_grad():
        z = est.model_(torch.tensor(X, dtype=torch.float32)).numpy().astype(np.float64)
    out = z * est.value_scale_ + est.value_mean_
    out[:, 0] = 1.0 / (1.0 + np.exp(-z[:, 0]))
    lo, hi = MS[1].resolved_bounds
    out[:, 1] = np.clip(out[:, 1], lo, hi)
    return out


@pytest.mark.parametrize("rows", [1, 10, 64, 65, 9000])  # one decision, the small-batch edge, several chunks
def test_predict_matches_the_torch_module_at_every_batch_size(
        fitted: tuple[MLPAffordancePredictor, np.ndarray], rows: int) -> None:
    est, _ = fitted
    X = np.random.default_rng(rows).normal(size=(rows, 4))
    np.testing.assert_allclose(est.predict(X), _module_outputs(est, X), rtol=0, atol=2e-6)
    # a row's prediction does not depend on the rows scored with it
    np.testing.assert_allclose(est.predict(X[:1]), est.predict(X)[:1], rtol=0, atol=2e-6)


def test_predict_sees_weights_changed_in_place(fitted: tuple[MLPAffordancePredictor, np.ndarray]) -> None:
    import copy

    import torch

    est = copy.deepcopy(fitted[0])
    X = np.random.default_rng(5).normal(size=(10, 4))
    before = est.predict(X)
    with torch.no_grad():
        est.model_.heads.bias.add_(1.0)  # the cached weights must follow
    after = est.predict(X)
    assert np.all(np.abs(after[:, 0] - before[:, 0]) > 1e-3)
    np.testing.assert_allclose(after, _module_outputs(est, X), rtol=0, atol=2e-6)


def test_predict_names_a_value_beyond_float32() -> None:
    X, Y, _, _ = synthetic(200, 3)
    est = MLPAffordancePredictor(MS, random_state=0, hidden_sizes=(8,), max_steps=5).fit(X, Y)
    with pytest.raises(NonFiniteError, match="beyond the float32 range"):
        est.predict(np.array([[0.0, 1e39, 0.0, 0.0]]))


def test_load_predictor_reads_every_predictor_format(tmp_path: Path) -> None:
    from affordance import GradientBoostingAffordancePredictor, load_predictor
    from affordance.errors import DatasetError

    X, Y, _, _ = synthetic(300, 4)
    fitted = [MLPAffordancePredictor(MS, random_state=0, hidden_sizes=(8,), max_steps=20).fit(X, Y),
              GradientBoostingAffordancePredictor(MS, random_state=0, max_iter=5, n_threads=1).fit(X, Y),
              EnsembleAffordancePredictor(MLPAffordancePredictor(MS, hidden_sizes=(8,), max_steps=20), n_members=2,
                                          random_state=0).fit(X, Y)]
    for k, est in enumerate(fitted):
        back = load_predictor(est.save(tmp_path / f"p{k}"))
        assert type(back) is type(est)
        np.testing.assert_array_equal(back.predict(X), est.predict(X))
    data = AffordanceDataset(X, Y, MS).save(tmp_path / "rows")
    with pytest.raises(DatasetError, match="no predictor's"):
        load_predictor(data)
    with pytest.raises(DatasetError, match="no such file"):
        load_predictor(tmp_path / "missing.npz")


# ---------------------------------------------------------------------------- ensembles of any member


@pytest.mark.parametrize("member", ["mlp", "conv", "boosting"])
def test_ensemble_of_any_predictor_round_trips(member: str, tmp_path: Path) -> None:
    """Issue 23 item 4: an ensemble of ConvAffordancePredictor saved but did not load ("params
    must name exactly"); every member class now round-trips, predictions bit for bit."""
    from affordance import (
        ConvAffordancePredictor,
        GradientBoostingAffordancePredictor,
        load_predictor,
    )

    X, Y, _, _ = synthetic(120, 8)
    base = {"mlp": lambda: MLPAffordancePredictor(MS, hidden_sizes=(4,), max_steps=6, batch_size=32, eval_every=3),
            "conv": lambda: ConvAffordancePredictor(MS, image_shape=(2, 2), channels=(2,), hidden_sizes=(4,),
                                                    max_steps=6, batch_size=32, eval_every=3),
            "boosting": lambda: GradientBoostingAffordancePredictor(MS, max_iter=4, min_samples_leaf=5,
                                                                    n_threads=1)}[member]()
    ens = EnsembleAffordancePredictor(base, n_members=2, bootstrap=True, random_state=1).fit(X, Y)
    path = ens.save(tmp_path / "ens")
    for back in (EnsembleAffordancePredictor.load(path), load_predictor(path)):
        assert isinstance(back, EnsembleAffordancePredictor) and type(back.base) is type(base)
        assert all(type(m) is type(base) for m in back.members_)
        np.testing.assert_array_equal(back.predict_samples(X), ens.predict_samples(X))
        assert back.member_seeds_ == ens.member_seeds_


def test_ensemble_refuses_a_member_class_it_could_not_load(tmp_path: Path) -> None:
    class MyMLP(MLPAffordancePredictor):
        pass

    X, Y, _, _ = synthetic(60, 9)
    ens = EnsembleAffordancePredictor(MyMLP(MS, hidden_sizes=(2,), max_steps=2, batch_size=16), n_members=2,
                                      random_state=0).fit(X, Y)  # fitting a subclass is fine
    with pytest.raises(InvalidInputError, match="cannot save an ensemble of MyMLP"):
        ens.save(tmp_path / "ens")
    with pytest.raises(InvalidInputError, match="base must be one of"):
        EnsembleAffordancePredictor(object(), n_members=2).fit(X, Y)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- the training budget

# Predictions of fits with explicit step budgets, recorded with the code before the epoch budget
# (commit d1398e0) on this data: the hook domain's construction (map_training.fit_map: explicit
# max_steps, no early stopping, eval_every = steps) and an explicit step budget with early
# stopping. The same arguments must give the same model (bitwise here; a tolerance far below the
# effect of one Adam step leaves room for another CPU's float rounding).
_GOLDEN_DOMAIN = [[0.5102222518687132, 0.7049493100440342], [0.4770033336385828, 0.8376589271243461],
                  [0.5285561223059525, 0.7377155956193625], [0.49209379836165906, 0.7691522717884491],
                  [0.495792098504319, 0.7360547401586218]]
_GOLDEN_EARLY_STOPPING = [[0.7060029035683125, 0.782883357713302], [0.28720286866733824, 1.1456596428400903],
                          [0.8206046123884018, 0.8388156807734762], [0.5723218268179692, 0.9515044296274828],
                          [0.42075232588436373, 0.7204577464184341]]

_GOLDEN_STEPS_ONLY = [[0.7034373571252449, 0.7873648130817932], [0.22961554552827917, 1.2889336144795425],
                      [0.9021365572422835, 0.4806826639893028], [0.6596497697185987, 1.2152560072519059],
                      [0.2979221038748155, 0.21379812130601883]]  # max_steps alone: evaluated every 200 steps


def _golden_data() -> tuple[list[Measurement], np.ndarray, np.ndarray, np.ndarray]:
    ms = [Measurement("success", kind="probability"), Measurement("cost", kind="value", bounds=(0.0, 5.0))]
    rng = np.random.default_rng(7)
    X = rng.normal(size=(200, 6))
    Y = np.column_stack([rng.random(200) < 1 / (1 + np.exp(-X[:, 0])), np.clip(np.abs(X[:, 1]), 0, 5)])
    return ms, X, Y, rng.normal(size=(5, 6))


@pytest.mark.slow
def test_explicit_step_budgets_fit_as_before() -> None:
    ms, X, Y, Xq = _golden_data()
    domain = MLPAffordancePredictor(
        measurements=ms, hidden_sizes=(16, 16), learning_rate=1e-3, batch_size=32, max_steps=40, weight_decay=0.0,
        validation_fraction=0.0, early_stopping=False, eval_every=40, n_threads=1, random_state=3).fit(X, Y)
    assert domain.n_steps_ == 40
    np.testing.assert_allclose(domain.predict(Xq), _GOLDEN_DOMAIN, rtol=1e-6, atol=1e-7)
    es = MLPAffordancePredictor(ms, hidden_sizes=(16,), batch_size=16, max_steps=300, eval_every=5, patience=3,
                                validation_fraction=0.2, n_threads=1, random_state=4).fit(X, Y)
    assert (es.n_steps_, es.best_step_) == (300, 295)
    np.testing.assert_allclose(es.predict(Xq), _GOLDEN_EARLY_STOPPING, rtol=1e-6, atol=1e-7)
    steps_only = MLPAffordancePredictor(ms, hidden_sizes=(16,), batch_size=16, max_steps=650, patience=2,
                                        n_threads=1, random_state=5).fit(X, Y)
    assert steps_only.history_["step"] == [200.0, 400.0, 600.0, 650.0]
    np.testing.assert_allclose(steps_only.predict(Xq), _GOLDEN_STEPS_ONLY, rtol=1e-6, atol=1e-7)


def test_the_default_budget_is_in_epochs() -> None:
    """Issue 22 item 10: by default the budget is 200 epochs with early stopping evaluated once
    per epoch (patience 10 epochs), not 10,000 steps whatever the data size."""
    ms, X, Y, _ = _golden_data()
    est = MLPAffordancePredictor(ms, hidden_sizes=(8,), batch_size=60, n_threads=1, random_state=0).fit(X, Y)
    per_epoch = 180 // 60  # 180 training rows after the 10 % validation split
    steps = est.history_["step"]
    assert steps[:3] == [3.0, 6.0, 9.0] and all(s % per_epoch == 0 for s in steps)
    assert est.n_steps_ <= 200 * per_epoch
    if est.n_steps_ < 200 * per_epoch:  # stopped early: 10 epochs without a better validation loss
        assert est.n_steps_ - est.best_step_ == 10 * per_epoch
    capped = MLPAffordancePredictor(ms, hidden_sizes=(8,), batch_size=60, max_epochs=4, early_stopping=False,
                                    n_threads=1, random_state=0).fit(X, Y)
    assert capped.n_steps_ == 4 * per_epoch and capped.history_["step"] == [3.0, 6.0, 9.0, 12.0]
    both = MLPAffordancePredictor(ms, hidden_sizes=(8,), batch_size=60, max_epochs=4, max_steps=5,
                                  early_stopping=False, n_threads=1, random_state=0).fit(X, Y)
    assert both.n_steps_ == 5  # whichever ends first
    with pytest.raises(InvalidInputError, match="max_epochs must be an integer >= 1 or None, got 0"):
        MLPAffordancePredictor(ms, max_epochs=0).fit(X, Y)


def test_a_file_without_max_epochs_loads_as_a_step_budget(tmp_path: Path) -> None:
    """Predictors saved before ``max_epochs`` existed had a step budget: they load with None."""
    ms, X, Y, Xq = _golden_data()
    est = MLPAffordancePredictor(ms, hidden_sizes=(4,), max_steps=5, n_threads=1, random_state=0).fit(X, Y)
    path = est.save(tmp_path / "p")
    with zipfile.ZipFile(path) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    manifest = json.loads(entries["manifest.json"])
    del manifest["params"]["max_epochs"], manifest["archive_version"], manifest["manifest_sha256"]
    entries["manifest.json"] = json.dumps(manifest).encode()
    with zipfile.ZipFile(path, "w") as zf:
        for n, b in entries.items():
            zf.writestr(n, b)
    from affordance.errors import LegacyArchiveWarning

    with pytest.warns(LegacyArchiveWarning):
        back = MLPAffordancePredictor.load(path)
    assert back.max_epochs is None and back.max_steps == 5
    np.testing.assert_array_equal(back.predict(Xq), est.predict(Xq))
