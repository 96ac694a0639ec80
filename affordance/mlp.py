"""MLPAffordancePredictor: the paper's MAP network, for any list of measurements.

Network (docs/reference.md, *MAP*): input BatchNorm, then an MLP with ReLU (512-512-256 by
default), then one linear output unit per measurement (the "heads", sharing the trunk):

    z = W_out * relu(... relu(W_1 * BN(x) + b_1) ...) + b_out          # (m,)
    y_hat_j = sigmoid(z_j)                 for a probability measurement j
    y_hat_j = mu_j + sigma_j * z_j         for a value measurement j

Loss, summed over heads, each averaged over the batch:
- probability head: binary cross-entropy on the logits, BCE(z, y) = softplus(z) - y * z
  (targets may be rates in [0, 1], e.g. averages of several rollouts);
- value head: smooth L1 (Huber with ``value_loss_beta``) on the standardised target
  (y - mu_j) / sigma_j, where mu_j, sigma_j are the training mean and std (if
  ``standardize_values``; otherwise mu = 0, sigma = 1).

Training: Adam, minibatches drawn by a ``torch.Generator`` seeded from ``random_state`` (no
global seeding). The budget is counted in epochs by default, as scikit-learn's MLP counts it
(one epoch = ``n_train // batch`` steps, the short tail dropped): at most ``max_epochs`` (200
when neither ``max_epochs`` nor ``max_steps`` is given), with ``early_stopping`` a validation
split (``validation_fraction``, grouped when ``groups`` are given) scored once per epoch, and
training stopped after ``patience`` epochs without improvement, the best weights restored. So
a small problem costs a few hundred steps and a large one is bounded by its epochs.
``max_steps`` caps the steps instead (or as well); given alone it is the earlier step budget,
evaluated every ``eval_every`` (default 200) steps, which fits exactly as before (the paper's
scale: ``max_steps=10_000`` at ``batch_size=1024``).

Persistence: :meth:`save` writes a pickle-free archive (``.npy`` tensors + JSON manifest with
parameters, normalisation, SHA-256 checksums and the manifest's digest, see
:mod:`affordance.archive`); :meth:`load` also checks the recorded class and that each head's
stored normalisation fits its measurement's kind.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from sklearn.base import BaseEstimator
from torch import nn

from affordance._fit_inputs import check_features, check_targets, split_validation
from affordance._persist import (
    json_dict,
    json_int,
    json_list,
    measurements_from_json,
    measurements_to_json,
    read_archive,
    write_archive,
)
from affordance._validation import is_real
from affordance.data import AffordanceDataset
from affordance.errors import (
    DatasetIntegrityError,
    InvalidInputError,
    MeasurementMismatchError,
    NotFittedError,
    ShapeError,
)
from affordance.losses import ScoreByKind
from affordance.measurements import Measurement, check_measurement_names

__all__ = ["PREDICTOR_FORMAT", "MAPNetwork", "MLPAffordancePredictor", "check_device", "check_features"]

PREDICTOR_FORMAT = "gam.mlp_affordance_predictor"
PREDICTOR_FORMAT_VERSION = 1
DEFAULT_MAX_EPOCHS = 200
"""The epoch budget when neither ``max_epochs`` nor ``max_steps`` is given (scikit-learn's MLP
default ``max_iter``)."""
_SMALL_BATCH = 64
"""Inputs of at most this many rows (one filtering decision) are predicted on one torch thread:
at that size intra-op threads cost more in synchronisation than they save."""
_PREDICT_CHUNK = 4096
"""Rows per forward pass in ``predict``: the layer activations of a 4096-row chunk stay in the
CPU's caches, where one pass over tens of thousands of rows does not (``gam bench map`` measures
scoring against the matmul rate; figures in docs/results/benchmarks.md)."""


def check_device(device: Any) -> torch.device:
    """``device`` as a ``torch.device`` if it is a device string torch can use here.

    Valid forms: ``"cpu"``, ``"cuda"``, ``"cuda:<index>"`` (when CUDA is available and the index
    exists), ``"mps"`` (when available). Raises InvalidInputError naming the value otherwise.
    """
    forms = "'cpu', 'cuda', 'cuda:<index>' or 'mps'"
    if not isinstance(device, str):
        raise InvalidInputError(f"device must be a device string ({forms}), got {device!r}")
    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError, TypeError):
        raise InvalidInputError(f"device must be a device string ({forms}), got {device!r}") from None
    if dev.type == "cpu":
        return dev
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise InvalidInputError(f"device {device!r} needs CUDA, which this torch build or machine lacks; use 'cpu'")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise InvalidInputError(
                f"device {device!r}: there are {torch.cuda.device_count()} CUDA devices (indices from 0)"
            )
        return dev
    if dev.type == "mps" and torch.backends.mps.is_available():
        return dev
    raise InvalidInputError(f"device {device!r} is not available here; valid forms: {forms}")


class MAPNetwork(nn.Module):
    """BatchNorm1d(d) -> [Linear -> ReLU] * len(hidden) -> Linear(m): raw head outputs ``(n, m)``."""

    def __init__(self, n_features: int, hidden_sizes: Sequence[int], n_outputs: int) -> None:
        super().__init__()
        self.input_norm = nn.BatchNorm1d(n_features)
        layers: list[nn.Module] = []
        width = n_features
        for h in hidden_sizes:
            layers += [nn.utils.skip_init(nn.Linear, width, int(h)), nn.ReLU()]
            width = int(h)
        self.trunk = nn.Sequential(*layers)
        self.heads = nn.utils.skip_init(nn.Linear, width, n_outputs)

    def reset_parameters(self, generator: torch.Generator) -> None:
        """PyTorch's default Linear init, U(-1/sqrt(fan_in), 1/sqrt(fan_in)), from ``generator``."""
        for module in [*self.trunk, self.heads]:
            if isinstance(module, nn.Linear):
                bound = 1.0 / math.sqrt(module.in_features)
                with torch.no_grad():
                    module.weight.uniform_(-bound, bound, generator=generator)
                    module.bias.uniform_(-bound, bound, generator=generator)
        self.input_norm.reset_parameters()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.heads(self.trunk(self.input_norm(x)))


_HISTORY_KEYS = ("step", "train_loss", "val_loss")


def _history_from_json(history: Any) -> dict[str, list[float]]:
    """``fitted.history`` of a saved predictor: three equally long lists of numbers (null = NaN)."""
    h = json_dict(history, "fitted.history")
    if sorted(h) != sorted(_HISTORY_KEYS):
        raise InvalidInputError(f"fitted.history must have keys {list(_HISTORY_KEYS)}, got {sorted(h)}")
    out: dict[str, list[float]] = {}
    for key in _HISTORY_KEYS:
        values = json_list(h[key], f"fitted.history.{key}")
        if not all(v is None or is_real(v) for v in values):
            raise InvalidInputError(f"fitted.history.{key} must hold numbers or null, got {values!r}")
        out[key] = [math.nan if v is None else float(v) for v in values]
    if len({len(v) for v in out.values()}) != 1:
        raise InvalidInputError(f"fitted.history lists differ in length: {[len(v) for v in out.values()]}")
    return out


def _keys(ms: Sequence[Measurement]) -> list[tuple[str, str, tuple[float, float]]]:
    """What a head's meaning depends on: each measurement's (name, kind, bounds)."""
    return [(m.name, m.kind, m.resolved_bounds) for m in ms]


def _check_normalisation(ms: Sequence[Measurement], mean: np.ndarray, scale: np.ndarray,
                         standardized: bool, where: str) -> None:
    """The stored value normalisation must be what fitting these measurements writes: mean 0,
    scale 1 for a probability head (and for every head without ``standardize_values``), a
    finite mean and a positive finite scale for a value head. Catches a head whose kind was
    changed after the fit (DatasetIntegrityError)."""
    for j, m in enumerate(ms):
        mu, sd = float(mean[j]), float(scale[j])
        if m.is_probability or not standardized:
            if mu != 0.0 or sd != 1.0:
                why = "a probability head" if m.is_probability else "a head fitted without standardize_values"
                raise DatasetIntegrityError(
                    f"{where}value normalisation of {m.name!r} is (mean {mu}, scale {sd}), but {why} "
                    "stores (0, 1): the measurement's kind does not match the fitted head"
                )
        elif not (math.isfinite(mu) and math.isfinite(sd) and sd > 0):
            raise DatasetIntegrityError(
                f"{where}value normalisation of {m.name!r} is (mean {mu}, scale {sd}); a value head "
                "needs a finite mean and a positive finite scale"
            )


class MLPAffordancePredictor(ScoreByKind, BaseEstimator):
    """The MAP network as a scikit-learn style estimator with one head per measurement.

    Args:
        measurements: the m measurements, in the order of Y's columns and of ``predict``'s output.
        hidden_sizes: widths of the ReLU layers.
        learning_rate: Adam step size.
        batch_size: minibatch size (capped at the number of training rows).
        max_steps: at most this many Adam steps, or None (the paper: 10_000 at batch 1024).
            Given without ``max_epochs``, it alone is the budget (the earlier behaviour).
        max_epochs: at most this many epochs (passes over the training rows), or None. When
            both are None the budget is 200 epochs (:data:`DEFAULT_MAX_EPOCHS`); when both are
            given, whichever ends first.
        weight_decay: Adam L2 weight decay.
        validation_fraction: fraction of rows held out to score early stopping (0 disables).
        early_stopping: stop after ``patience`` evaluations without a better validation loss
            and restore the best weights. Needs ``validation_fraction > 0``.
        patience: evaluations without improvement before stopping (epochs, by default).
        eval_every: steps between evaluations (history entries), or None: once per epoch, or
            every 200 steps when only ``max_steps`` is given (the earlier default).
        value_loss_beta: the smooth-L1 beta (transition from quadratic to linear), in
            standardised units when ``standardize_values``.
        standardize_values: fit value heads on (y - mean) / std of the training targets.
        n_threads: torch intra-op threads during fit/predict (restored afterwards); None keeps
            the current setting, except that ``predict`` on at most 64 rows (a filtering
            decision) runs on one thread, which is faster than several for so little work.
        random_state: int seed for the weights, minibatches and the validation split; None
            draws one (recorded in ``random_state_``).
        device: torch device string: "cpu", "cuda", "cuda:<index>" or "mps" (checked at fit).
        verbose: print the losses at each evaluation.

    Fitted attributes: ``n_features_in_``, ``measurements_`` (the measurements fitted; a
    ``set_params`` that changes their names, kinds or bounds makes ``predict`` ask for a new
    fit), ``model_``, ``history_`` (dict of lists ``step``,
    ``train_loss``, ``val_loss``), ``best_step_``, ``n_steps_``, ``value_mean_``,
    ``value_scale_`` (m,), ``random_state_``, ``fit_seconds_`` (whole fit) and
    ``train_seconds_`` (the optimisation loop alone).
    """

    _FORMAT = PREDICTOR_FORMAT  # the archive format save() writes and load() reads
    _STEP_MODE_EVAL_EVERY = 200  # eval_every when it is None and only max_steps is given (the earlier default)

    def __init__(
        self,
        measurements: Sequence[Measurement],
        hidden_sizes: Sequence[int] = (512, 512, 256),
        learning_rate: float = 1e-3,
        batch_size: int = 1024,
        max_steps: int | None = None,
        max_epochs: int | None = None,
        weight_decay: float = 0.0,
        validation_fraction: float = 0.1,
        early_stopping: bool = True,
        patience: int = 10,
        eval_every: int | None = None,
        value_loss_beta: float = 1.0,
        standardize_values: bool = True,
        n_threads: int | None = None,
        random_state: int | None = None,
        device: str = "cpu",
        verbose: bool = False,
    ) -> None:
        self.measurements = measurements
        self.hidden_sizes = hidden_sizes
        self.learning_rate = learning_rate
        self.batch_size = batch_size
        self.max_steps = max_steps
        self.max_epochs = max_epochs
        self.weight_decay = weight_decay
        self.validation_fraction = validation_fraction
        self.early_stopping = early_stopping
        self.patience = patience
        self.eval_every = eval_every
        self.value_loss_beta = value_loss_beta
        self.standardize_values = standardize_values
        self.n_threads = n_threads
        self.random_state = random_state
        self.device = device
        self.verbose = verbose

    # ------------------------------------------------------------------ validation
    def _validate_params(self) -> tuple[Measurement, ...]:
        ms = check_measurement_names(self.measurements)

        def positive_int(name: str, minimum: int = 1) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < minimum:
                raise InvalidInputError(f"{name} must be an integer >= {minimum}, got {v!r}")

        for name in ("batch_size", "patience"):
            positive_int(name)
        for name in ("max_steps", "max_epochs", "eval_every"):
            if getattr(self, name) is not None:
                if isinstance(getattr(self, name), bool) or not isinstance(getattr(self, name), int | np.integer) \
                        or getattr(self, name) < 1:
                    raise InvalidInputError(f"{name} must be an integer >= 1 or None, got {getattr(self, name)!r}")
        if not self.hidden_sizes or any(
            isinstance(h, bool) or not isinstance(h, int | np.integer) or h < 1 for h in self.hidden_sizes
        ):
            raise InvalidInputError(f"hidden_sizes must be a non-empty sequence of positive ints, got {self.hidden_sizes!r}")
        for name, lo_open in (("learning_rate", True), ("value_loss_beta", True), ("weight_decay", False)):
            v = getattr(self, name)
            if not is_real(v) or not math.isfinite(v) or (v <= 0 if lo_open else v < 0):
                bound = "> 0" if lo_open else ">= 0"
                raise InvalidInputError(f"{name} must be a finite number {bound}, got {v!r}")
        if not is_real(self.validation_fraction) or not 0.0 <= self.validation_fraction < 1.0:
            raise InvalidInputError(f"validation_fraction must be in [0, 1), got {self.validation_fraction!r}")
        for name in ("early_stopping", "standardize_values", "verbose"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise InvalidInputError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.early_stopping and self.validation_fraction == 0:
            raise InvalidInputError("early_stopping=True needs validation_fraction > 0")
        if self.random_state is not None and (
            isinstance(self.random_state, bool) or not isinstance(self.random_state, int | np.integer)
            or self.random_state < 0
        ):
            raise InvalidInputError(f"random_state must be a non-negative int or None, got {self.random_state!r}")
        check_device(self.device)
        if self.n_threads is not None:
            positive_int("n_threads")
        return ms

    def _targets(self, Y: Any, ms: Sequence[Measurement], n: int) -> np.ndarray:
        return check_targets(Y, ms, n)

    # ------------------------------------------------------------------ fit / predict
    def fit(self, X: Any, Y: Any = None, groups: Any = None) -> MLPAffordancePredictor:
        """Fit on features ``X`` (n, d) and targets ``Y`` (n, m), or on an AffordanceDataset.

        ``groups`` (n,) makes the validation split grouped. Returns ``self``.
        """
        ms = self._validate_params()
        if isinstance(X, AffordanceDataset):
            if Y is not None:
                raise InvalidInputError("fit(dataset) takes Y from the dataset; do not pass Y as well")
            def key(mm: Measurement) -> tuple[str, str, tuple[float, float]]:
                return (mm.name, mm.kind, mm.resolved_bounds)  # units/descriptions may differ

            if [key(mm) for mm in X.measurements] != [key(mm) for mm in ms]:
                raise MeasurementMismatchError(
                    f"dataset measurements {[key(mm) for mm in X.measurements]} differ from the "
                    f"predictor's {[key(mm) for mm in ms]} (name, kind, bounds)"
                )
            groups = X.groups if groups is None else groups
            X, Y = X.X, X.Y
        Xa = check_features(X)
        Ya = self._targets(Y, ms, Xa.shape[0])
        n = Xa.shape[0]
        g = None
        if groups is not None:
            g = np.asarray(groups)
            if g.shape != (n,):
                raise ShapeError(f"groups must have shape ({n},), got {g.shape}")
        seed = (int(np.random.SeedSequence().generate_state(1)[0]) if self.random_state is None
                else int(self.random_state))
        old_threads = torch.get_num_threads()
        if self.n_threads is not None:
            torch.set_num_threads(int(self.n_threads))
        try:
            self._fit(Xa, Ya, g, ms, seed)
        finally:
            if self.n_threads is not None:
                torch.set_num_threads(old_threads)
        return self

    def _fit(self, X: np.ndarray, Y: np.ndarray, groups: np.ndarray | None,
             ms: tuple[Measurement, ...], seed: int) -> None:
        t0 = time.perf_counter()
        rng = np.random.default_rng(seed)
        n, m = X.shape[0], len(ms)
        use_val = self.validation_fraction > 0
        if use_val:
            tr, va = split_validation(n, float(self.validation_fraction), groups, rng)
        else:
            tr, va = np.arange(n), np.arange(0)
        if tr.shape[0] < 2:
            raise InvalidInputError(f"need at least 2 training rows after the validation split, got {tr.shape[0]}")
        is_prob = np.array([mm.is_probability for mm in ms])  # (m,)
        mean = np.zeros(m)
        scale = np.ones(m)
        if self.standardize_values and (~is_prob).any():
            vals = Y[tr][:, ~is_prob]
            mean[~is_prob] = vals.mean(axis=0)
            sd = vals.std(axis=0)
            scale[~is_prob] = np.where(sd > 1e-12, sd, 1.0)
        Yt = (Y - mean) / scale  # (n, m): probabilities unchanged, values standardised

        dev = check_device(self.device)
        gen = torch.Generator(device="cpu").manual_seed(seed)
        net = self._network(X.shape[1], m).to(dev)
        net.reset_parameters(gen)
        opt = torch.optim.Adam(net.parameters(), lr=float(self.learning_rate),
                               weight_decay=float(self.weight_decay), foreach=True)
        x_tr = torch.as_tensor(X[tr], dtype=torch.float32, device=dev)  # (n_tr, d)
        y_tr = torch.as_tensor(Yt[tr], dtype=torch.float32, device=dev)  # (n_tr, m)
        x_va = torch.as_tensor(X[va], dtype=torch.float32, device=dev)
        y_va = torch.as_tensor(Yt[va], dtype=torch.float32, device=dev)
        prob_cols = torch.as_tensor(np.flatnonzero(is_prob), device=dev)
        val_cols = torch.as_tensor(np.flatnonzero(~is_prob), device=dev)
        beta = float(self.value_loss_beta)

        def loss_fn(z: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
            loss = z.new_zeros(())
            if prob_cols.numel():
                per_head = nn.functional.binary_cross_entropy_with_logits(
                    z[:, prob_cols], y[:, prob_cols], reduction="none").mean(dim=0)
                loss = loss + per_head.sum()
            if val_cols.numel():
                per_head = nn.functional.smooth_l1_loss(
                    z[:, val_cols], y[:, val_cols], reduction="none", beta=beta).mean(dim=0)
                loss = loss + per_head.sum()
            return loss

        n_tr = x_tr.shape[0]
        bs = min(int(self.batch_size), n_tr)
        total, every = self._budget(n_tr // bs)
        history: dict[str, list[float]] = {"step": [], "train_loss": [], "val_loss": []}
        best_val, best_step, best_state, bad_evals = math.inf, 0, None, 0
        running = torch.zeros((), device=dev)  # summed train loss since the last evaluation (no sync)
        count = 0
        perm = torch.randperm(n_tr, generator=gen).to(dev)
        pos = 0
        step = 0
        t_loop = time.perf_counter()
        for step in range(1, total + 1):
            if pos + bs > n_tr:  # new epoch; the short tail is dropped (BatchNorm needs > 1 row)
                perm = torch.randperm(n_tr, generator=gen).to(dev)
                pos = 0
            idx = perm[pos:pos + bs]
            pos += bs
            net.train()
            loss = loss_fn(net(x_tr[idx]), y_tr[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            running += loss.detach()
            count += 1
            if step % every == 0 or step == total:
                train_loss = float(running) / count
                running.zero_()
                count = 0
                val_loss = math.nan
                if use_val:
                    net.eval()
                    with torch.no_grad():
                        val_loss = float(loss_fn(net(x_va), y_va))
                history["step"].append(float(step))
                history["train_loss"].append(train_loss)
                history["val_loss"].append(val_loss)
                if self.verbose:
                    print(f"step {step:6d}  train {train_loss:.5f}  val {val_loss:.5f}")
                if self.early_stopping:
                    if val_loss < best_val:
                        best_val, best_step, bad_evals = val_loss, step, 0
                        best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
                    else:
                        bad_evals += 1
                        if bad_evals >= int(self.patience):
                            break
        train_seconds = time.perf_counter() - t_loop
        if self.early_stopping and best_state is not None:
            net.load_state_dict(best_state)
        else:
            best_step = step
        net.eval()
        self.model_ = net
        self.measurements_ = ms
        self.n_features_in_ = int(X.shape[1])
        self.history_ = history
        self.best_step_ = int(best_step)
        self.n_steps_ = int(step)
        self.value_mean_ = mean
        self.value_scale_ = scale
        self.random_state_ = seed
        self.fit_seconds_ = time.perf_counter() - t0
        self.train_seconds_ = train_seconds

    def _budget(self, steps_per_epoch: int) -> tuple[int, int]:
        """(total steps, steps between evaluations) for epochs of ``steps_per_epoch`` steps."""
        per_epoch = max(1, int(steps_per_epoch))
        caps = []
        if self.max_steps is not None:
            caps.append(int(self.max_steps))
        if self.max_epochs is not None or self.max_steps is None:
            epochs = DEFAULT_MAX_EPOCHS if self.max_epochs is None else int(self.max_epochs)
            caps.append(epochs * per_epoch)
        step_mode = self.max_steps is not None and self.max_epochs is None
        if self.eval_every is not None:
            every = int(self.eval_every)
        else:
            every = int(type(self)._STEP_MODE_EVAL_EVERY) if step_mode else per_epoch
        return min(caps), every

    def _network(self, n_features: int, n_outputs: int) -> Any:
        """The untrained network for ``n_features`` inputs and ``n_outputs`` heads (subclasses
        with another architecture override this, ``_cpu_forward`` and ``_FORMAT``)."""
        return MAPNetwork(n_features, list(self.hidden_sizes), n_outputs)

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "model_")

    def _check_fitted(self) -> None:
        if not hasattr(self, "model_"):
            raise NotFittedError(
                f"this {type(self).__name__} is not fitted yet; call fit(X, Y) before predict"
            )

    def _fitted_measurements(self) -> tuple[Measurement, ...]:
        """The measurements, once checked to be those the model was fitted for (by name, kind
        and bounds; units and descriptions may change). NotFittedError if a ``set_params``
        changed them since: the heads would be read under the wrong names."""
        self._check_fitted()
        ms = tuple(self.measurements)
        checked = getattr(self, "_checked_measurements", None)  # (fitted, current): checked before
        if checked is not None and checked[0] is self.measurements_ and checked[1] == ms:
            return ms  # Measurements are frozen: the same ones pass the same checks
        ms = check_measurement_names(ms)
        if ms != self.measurements_ and _keys(ms) != _keys(self.measurements_):
            raise NotFittedError(
                f"this {type(self).__name__} was fitted for measurements {_keys(self.measurements_)} "
                f"but its measurements are now {_keys(ms)} (changed by set_params?); call fit again"
            )
        self._checked_measurements = (self.measurements_, ms)
        return ms

    def predict(self, X: Any) -> np.ndarray:
        """Predicted consequences ``(n, m)`` float64: probabilities for probability heads,
        values in the measurement's units for value heads."""
        ms = self._fitted_measurements()
        if (type(X) is np.ndarray and X.dtype == np.float32 and X.ndim == 2 and X.shape[1] == self.n_features_in_
                and np.isfinite(X).all()):
            Xa = X  # what check_features returns for it, without its conversion steps
        else:
            Xa = check_features(X, self.n_features_in_, dtype=np.float32)
        device = getattr(self, "_checked_device", None)  # (string, torch.device): one check per device string
        if device is None or device[0] != self.device:
            device = self._checked_device = (self.device, check_device(self.device))
        if device[1].type == "cpu":
            z = self._cpu_forward(Xa)
        else:
            z = self._torch_forward(Xa, len(ms))
        return self._consequences(z)

    # predict reads X as float32 (check_features): a caller holding a C-contiguous float32 X may
    # pass it as is, with the same result (IntentFilter does); a subclass's override drops the mark
    predict._float32_features = True  # type: ignore[attr-defined]

    def _consequences(self, z: np.ndarray) -> np.ndarray:
        """The heads' raw outputs ``z`` (n, m) float64 (overwritten) as consequences:
        ``z * value_scale_ + value_mean_`` clipped to a value measurement's finite bounds, and
        ``1 / (1 + exp(-z))`` for a probability head, computed in place over the probability
        columns (a clip to infinite bounds is the identity, so it is skipped)."""
        ms = self.measurements_  # what the heads mean: predict checked the current ones match
        layout = getattr(self, "_consequence_layout", None)
        if layout is None or layout[0] is not ms:
            prob = [j for j, mm in enumerate(ms) if mm.is_probability]
            clips = [(j, *mm.resolved_bounds) for j, mm in enumerate(ms) if not mm.is_probability
                     and not (mm.resolved_bounds[0] == -math.inf and mm.resolved_bounds[1] == math.inf)]
            cols: slice | np.ndarray = (slice(prob[0], prob[-1] + 1) if prob == list(range(prob[0], prob[-1] + 1))
                                        else np.array(prob, dtype=np.intp)) if prob else np.array([], dtype=np.intp)
            layout = self._consequence_layout = (ms, cols, clips)
        _, cols, clips = layout
        out = z * self.value_scale_ + self.value_mean_
        p = z[:, cols]  # a view when the probability heads are adjacent
        np.negative(p, out=p)
        np.exp(p, out=p)
        p += 1.0
        if isinstance(cols, slice):
            np.divide(1.0, p, out=out[:, cols])
        else:
            out[:, cols] = 1.0 / p
        for j, lo, hi in clips:
            out[:, j] = np.clip(out[:, j], lo, hi)
        return out

    def _torch_forward(self, Xa: np.ndarray, n_outputs: int) -> np.ndarray:
        net = self.model_
        net.eval()
        dev = check_device(self.device)
        old_threads = torch.get_num_threads()
        threads = self.n_threads
        if threads is not None:
            torch.set_num_threads(int(threads))
        try:
            outs = []
            with torch.no_grad():
                for start in range(0, Xa.shape[0], _PREDICT_CHUNK):
                    # torch.tensor copies, so read-only inputs (AffordanceDataset.X) need no copy by the caller
                    xb = torch.tensor(Xa[start:start + _PREDICT_CHUNK], dtype=torch.float32, device=dev)
                    outs.append(net(xb).cpu().numpy().astype(np.float64))
        finally:
            if threads is not None:
                torch.set_num_threads(old_threads)
        return np.concatenate(outs) if outs else np.zeros((0, n_outputs))  # (n, m)

    def _cpu_weights(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The eval-mode network as contiguous float32 ``(W^T, b)`` pairs, BatchNorm first as a
        per-feature (scale, shift). Cached, and rebuilt whenever a parameter or buffer of
        ``model_`` changed (torch bumps a tensor's version on every in-place write)."""
        net = self.model_
        cache = getattr(self, "_cpu_weights_cache", None)
        if cache is not None and cache[0] is net and cache[1] == tuple(t._version for t in cache[2]):
            return cache[3]
        tensors = (*net.parameters(), *net.buffers())
        with torch.no_grad():
            bn = net.input_norm
            assert bn.running_var is not None and bn.running_mean is not None  # track_running_stats
            scale = bn.weight / torch.sqrt(bn.running_var + float(bn.eps))
            layers = [(scale.float().contiguous(), (bn.bias - bn.running_mean * scale).float().contiguous())]
            for module in [*net.trunk, net.heads]:
                if isinstance(module, nn.Linear):
                    layers.append((module.weight.T.float().contiguous(), module.bias.float().contiguous()))
        self._cpu_weights_cache = (net, tuple(t._version for t in tensors), tensors, layers)
        return layers

    def _cpu_forward(self, Xa: np.ndarray) -> np.ndarray:
        """The network's raw outputs ``(n, m)`` float64 on the CPU, as bare ``addmm`` calls on
        cached weights, ``_PREDICT_CHUNK`` rows at a time.

        Same operations as ``MAPNetwork.forward`` in eval mode, without the module calls
        (hooks, ``eval()`` bookkeeping) that dominate one filtering decision over a few rows,
        and in chunks whose activations stay in cache for large batches. The outputs agree
        with the module path to float32 rounding (BatchNorm is one multiply-add here)."""
        (scale, shift), *linear = self._cpu_weights()
        old_threads = torch.get_num_threads()
        threads = self.n_threads if self.n_threads is not None else (1 if Xa.shape[0] <= _SMALL_BATCH else None)
        if threads is not None and threads != old_threads:
            torch.set_num_threads(int(threads))
        try:
            out = np.empty((Xa.shape[0], linear[-1][1].shape[0]), dtype=np.float64)
            with torch.inference_mode():
                x = torch.from_numpy(np.require(Xa, np.float32, ["C", "W"]) if not Xa.flags.writeable else Xa)
                whole = Xa.shape[0] <= _PREDICT_CHUNK  # one chunk: no slicing
                for start in range(0, Xa.shape[0], _PREDICT_CHUNK):
                    h = torch.addcmul(shift, x if whole else x[start:start + _PREDICT_CHUNK], scale)
                    for k, (wt, b) in enumerate(linear):
                        h = torch.addmm(b, h, wt)
                        if k < len(linear) - 1:
                            h.relu_()
                    out[start:start + h.shape[0]] = h.numpy()
            return out
        finally:
            if threads is not None and threads != old_threads:
                torch.set_num_threads(old_threads)

    # ------------------------------------------------------------------ persistence
    def _params_json(self) -> dict[str, Any]:
        # numpy scalars (np.float32(1e-3) is a valid learning rate) as the Python numbers JSON holds
        params = {k: v.item() if isinstance(v, np.generic) else v for k, v in self.get_params(deep=False).items()}
        fitted = hasattr(self, "model_")  # an ensemble's base is unfitted
        ms = self._fitted_measurements() if fitted else check_measurement_names(self.measurements)
        params["measurements"] = measurements_to_json(ms)
        params["hidden_sizes"] = [int(h) for h in self.hidden_sizes]
        return params

    def _state_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        self._check_fitted()
        arrays = {f"{prefix}state.{k}": v.detach().cpu().numpy() for k, v in self.model_.state_dict().items()}
        arrays[f"{prefix}value_mean"] = np.asarray(self.value_mean_, dtype=np.float64)
        arrays[f"{prefix}value_scale"] = np.asarray(self.value_scale_, dtype=np.float64)
        return arrays

    def _fitted_json(self) -> dict[str, Any]:
        return {
            "n_features_in": self.n_features_in_,
            "best_step": self.best_step_,
            "n_steps": self.n_steps_,
            "random_state_used": self.random_state_,
            "history": {k: [None if math.isnan(v) else v for v in vs] for k, vs in self.history_.items()},
        }

    @classmethod
    def _from_params_json(cls, params: Any) -> MLPAffordancePredictor:
        """An unfitted estimator from :meth:`_params_json`'s output (validated)."""
        p = dict(json_dict(params, "params"))
        p.setdefault("max_epochs", None)  # files written before it existed: None is what they meant
        if sorted(p) != sorted(cls._get_param_names()):  # a missing one would load a default silently
            raise InvalidInputError(f"params must name exactly {cls._get_param_names()}, got {sorted(p)}")
        p["measurements"] = list(measurements_from_json(p.get("measurements")))
        p["hidden_sizes"] = tuple(json_list(p.get("hidden_sizes"), "hidden_sizes"))
        est = cls(**p)
        est._validate_params()
        return est

    @classmethod
    def _from_parts(cls, params: Any, fitted: Any,
                    arrays: dict[str, np.ndarray], prefix: str, where: str) -> MLPAffordancePredictor:
        """A fitted estimator from its manifest entries and arrays; InvalidInputError (or
        DatasetIntegrityError) for anything malformed."""
        est = cls._from_params_json(json_dict(params, "params"))
        ms = check_measurement_names(est.measurements)
        fitted = json_dict(fitted, "fitted")
        n_features = json_int(fitted.get("n_features_in"), "fitted.n_features_in", minimum=1)
        net = est._network(n_features, len(ms))
        state = {k.removeprefix(f"{prefix}state."): torch.from_numpy(np.array(v))
                 for k, v in arrays.items() if k.startswith(f"{prefix}state.")}
        expected = net.state_dict()
        for k, v in state.items():
            if k in expected and v.dtype != expected[k].dtype:
                raise DatasetIntegrityError(f"{where}: stored weight {k!r} has dtype {v.dtype}, expected {expected[k].dtype}")
        try:
            net.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            raise DatasetIntegrityError(f"{where}: stored weights do not fit the network: {exc}") from None
        net.to(check_device(est.device)).eval()
        est.model_ = net
        est.measurements_ = ms
        est.n_features_in_ = n_features
        est.best_step_ = json_int(fitted.get("best_step"), "fitted.best_step", minimum=0)
        est.n_steps_ = json_int(fitted.get("n_steps"), "fitted.n_steps", minimum=0)
        est.random_state_ = json_int(fitted.get("random_state_used"), "fitted.random_state_used", minimum=0)
        est.history_ = _history_from_json(fitted.get("history"))
        mean, scale = arrays.get(f"{prefix}value_mean"), arrays.get(f"{prefix}value_scale")
        for name, a in (("value_mean", mean), ("value_scale", scale)):
            if a is None or a.dtype != np.float64 or a.shape != (len(ms),):
                raise DatasetIntegrityError(f"{where}: {prefix}{name} must be float64 of shape ({len(ms)},)")
        assert mean is not None and scale is not None  # checked just above
        _check_normalisation(ms, mean, scale, bool(est.standardize_values), f"{where}: {prefix}")
        est.value_mean_ = np.array(mean)
        est.value_scale_ = np.array(scale)
        return est

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the fitted predictor to one pickle-free archive at ``path`` (atomic)."""
        self._check_fitted()
        manifest = {"format": type(self)._FORMAT, "format_version": PREDICTOR_FORMAT_VERSION,
                    "class": type(self).__name__, "params": self._params_json(),
                    "fitted": self._fitted_json()}
        return write_archive(path, manifest, self._state_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MLPAffordancePredictor:
        """Read a predictor written by :meth:`save`, verifying checksums and shapes."""
        manifest, arrays = read_archive(path, expected_format=cls._FORMAT,
                                        supported_versions=[PREDICTOR_FORMAT_VERSION])
        where = repr(str(path))
        if manifest.get("class") != cls.__name__:
            raise DatasetIntegrityError(
                f"{where}: the manifest's class is {manifest.get('class')!r}, expected {cls.__name__!r} "
                f"(the class of format {cls._FORMAT!r})"
            )
        try:
            return cls._from_parts(manifest["params"], manifest["fitted"], arrays, "", where)
        except (KeyError, TypeError, InvalidInputError, MeasurementMismatchError) as exc:
            raise DatasetIntegrityError(f"{where}: contents are inconsistent: {exc}") from None
