"""Consequence estimation for real jobs: chunked, parallel, resumable, and honest about noise.

:func:`affordance.estimate_consequences` runs here when it is given ``workers``, ``backend``
or ``store``. The rows are cut into chunks of ``chunk_rows``; each chunk's rollouts run on the
executor (:mod:`affordance.execution`: in this process, a local process pool, or Ray), and the
parent alone writes each finished chunk to the store (:class:`affordance.store.ChunkStore`) the
moment it arrives. A job killed at any moment, even by SIGKILL, loses only the chunks it was
computing: run it again with the same arguments and it computes just the missing ones.

Why results do not depend on the worker count, the backend or the chunking: rollout r of the
row with id i draws from ``SeedSequence(seed, spawn_key=(i, r))`` alone, each row's sums run
over r = 0..R-1 in order inside one worker, and the chunks are merged in row order. The
archive the store writes has fixed member timestamps, so the bytes are equal too.

Label noise (:func:`label_noise`). A label is the mean of R rollouts, so it carries sampling
noise: the per-row variance of the mean is ``s_i^2 / R_i`` with ``s_i^2`` the unbiased
variance over the row's rollouts (``Y_std^2 * R / (R - 1)``, i.e. ``Y_std^2 / (R - 1)`` for the
mean). The *reliability* of measurement j is the share of the labels' spread that is not noise,

    rho_j = 1 - mean_i(s_ij^2 / R_i) / var_i(y_ij),

(classical test theory's reliability; 1: noise-free labels, 0: the labels' spread is all
noise). A predictor fitted to labels of low reliability ranks candidates by their noise, and a
best-of-k rule built on it can do worse than no filter. :func:`estimate_consequences` warns
(:class:`LabelNoiseWarning`) when a measurement's reliability is below
:data:`RELIABILITY_WARNING` and says how many rollouts per row would reach 0.8 (noise
variance falls as 1/R). With one rollout per row the noise cannot be told from the signal; the
warning says so unless the policy declares itself deterministic.
"""

from __future__ import annotations

import hashlib
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from affordance.data import AffordanceDataset
from affordance.errors import InvalidInputError
from affordance.measurements import Measurement

__all__ = ["RELIABILITY_WARNING", "LabelNoise", "LabelNoiseWarning", "RolloutChunkTask", "add_rollouts", "allocate_rollouts",
           "label_noise"]

RELIABILITY_WARNING = 0.5
"""Below this reliability :func:`estimate_consequences` warns that the labels are mostly noise."""

DEFAULT_CHUNK_ROWS = 64
"""Rows per chunk when a store or several workers are used and ``chunk_rows`` is not given."""


class LabelNoiseWarning(UserWarning):
    """The labels of a measurement are mostly rollout noise: too few rollouts per row."""


@dataclass(frozen=True)
class LabelNoise:
    """The label noise of one measurement (module docstring).

    ``standard_error``: root mean squared standard error of a row's label; ``spread``: the
    standard deviation of the labels over rows; ``reliability``: 1 - noise variance / label
    variance, clipped to [0, 1] (None when it cannot be estimated: one rollout per row, or
    labels without spread); ``rollouts_for_08``: rollouts per row that would bring the
    reliability to 0.8 (None when it is already there or cannot be estimated)."""

    measurement: str
    standard_error: float | None
    spread: float
    reliability: float | None
    rollouts_for_08: int | None


def label_noise(dataset: AffordanceDataset) -> dict[str, LabelNoise]:
    """Each measurement's :class:`LabelNoise`, from ``extras["Y_std"]`` (ddof 0 over a row's
    rollouts) and ``extras["n_rollouts"]``, as :func:`estimate_consequences` records them."""
    if "Y_std" not in dataset.extras or "n_rollouts" not in dataset.extras:
        raise InvalidInputError("label_noise needs extras 'Y_std' and 'n_rollouts' (estimate_consequences records both)")
    R = np.asarray(dataset.extras["n_rollouts"], dtype=np.float64).reshape(-1)  # (n,)
    std = np.asarray(dataset.extras["Y_std"], dtype=np.float64)  # (n, m)
    out: dict[str, LabelNoise] = {}
    several = R > 1
    for j, m in enumerate(dataset.measurements):
        y = dataset.Y[:, j]
        spread = float(np.std(y)) if len(y) > 1 else 0.0
        if not several.any():
            out[m.name] = LabelNoise(m.name, None, spread, None, None)
            continue
        noise_var = float(np.mean(std[several, j] ** 2 / (R[several] - 1.0)))  # variance of a row's mean
        se = math.sqrt(noise_var)
        total = spread**2
        if total <= 0.0:
            out[m.name] = LabelNoise(m.name, se, spread, None, None)
            continue
        rho = min(1.0, max(0.0, 1.0 - noise_var / total))
        r_now = float(np.mean(R[several]))
        signal = total - noise_var
        need = None
        if rho < 0.8:
            need = None if signal <= 0.0 else math.ceil(4.0 * noise_var * r_now / signal)
        out[m.name] = LabelNoise(m.name, se, spread, rho, need)
    return out


def warn_label_noise(dataset: AffordanceDataset, deterministic: bool, stacklevel: int = 3) -> None:
    """Warn (:class:`LabelNoiseWarning`) for each measurement whose labels are mostly noise."""
    R = np.asarray(dataset.extras["n_rollouts"]).reshape(-1)
    if len(dataset) < 2 or deterministic:
        return
    if (R <= 1).all():
        warnings.warn(f"one rollout per row for {len(dataset)} rows: each label is a single draw, and its noise "
                      "cannot be told from the signal; use n_rollouts >= 2 to measure it (label_noise), or declare "
                      "the policy deterministic if the simulator is too", LabelNoiseWarning, stacklevel=stacklevel)
        return
    for noise in label_noise(dataset).values():
        if noise.reliability is not None and noise.reliability < RELIABILITY_WARNING:
            more = (f"; about {noise.rollouts_for_08} rollouts per row would reach 0.8"
                    if noise.rollouts_for_08 is not None else "")
            warnings.warn(
                f"the labels of {noise.measurement!r} are mostly rollout noise: reliability {noise.reliability:.2f} "
                f"(standard error {noise.standard_error:.3g} per row against a spread of {noise.spread:.3g}){more}. "
                "A predictor fitted to them ranks candidates by noise", LabelNoiseWarning, stacklevel=stacklevel)


# ----------------------------------------------------------------------------- the work item


ChunkResult = tuple[np.ndarray, np.ndarray, np.ndarray]  # sums (k, m), sums of squares (k, m), extras sums (k, e)


@dataclass(frozen=True)
class RolloutChunkTask:
    """The executor's task for rollouts (:class:`affordance.execution.WorkerTask`).

    ``simulator`` is a :class:`~affordance.consequences.RolloutSimulator` or a zero-argument
    factory of one (``setup`` calls it once per worker; with process or Ray workers it must be
    picklable, e.g. a module-level function or a ``functools.partial`` of one). ``run`` rolls a
    chunk ``(row_ids, states, actions)`` out and returns the per-row sums."""

    simulator: Any
    policy: Any
    measurements: tuple[Measurement, ...]
    n_rollouts: int
    root: int
    max_policy_steps: int
    extras: tuple[str, ...]

    def setup(self) -> Any:
        from affordance.rollouts import RolloutSimulator

        sim = self.simulator
        if not isinstance(sim, RolloutSimulator):
            sim = sim()
            if not isinstance(sim, RolloutSimulator):
                raise InvalidInputError(f"the simulator factory returned {type(sim).__name__}, which lacks "
                                        "reset_to(state, rng), step(action) and measure()")
        return sim

    def run(self, simulator: Any, item: tuple[Any, ...]) -> ChunkResult:
        """``item`` = (row ids, states, actions) runs rollouts 0..R-1 of each row; a fourth and
        fifth entry (first rollout, count) per row run rollouts first..first+count-1 instead
        (:func:`add_rollouts`)."""
        from affordance.rollouts import check_extras, check_outcome, run_episode

        ids, states, actions = item[:3]
        k, m, e = len(ids), len(self.measurements), len(self.extras)
        first = item[3] if len(item) > 3 else [0] * k
        count = item[4] if len(item) > 4 else [self.n_rollouts] * k
        total, total_sq, total_extra = np.zeros((k, m)), np.zeros((k, m)), np.zeros((k, e))
        for i in range(k):
            for r in range(int(first[i]), int(first[i]) + int(count[i])):
                rng = np.random.default_rng(np.random.SeedSequence(self.root, spawn_key=(int(ids[i]), r)))
                where = f"row {int(ids[i])}, rollout {r}"
                outcome = run_episode(simulator, self.policy, states[i], actions[i], rng, self.max_policy_steps,
                                       where)
                o = check_outcome(outcome, self.measurements, where)
                total_extra[i] += check_extras(outcome, list(self.extras), where)
                total[i] += o
                total_sq[i] += o * o
        return total, total_sq, total_extra


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def chunk_dataset(X: np.ndarray, sums: ChunkResult, measurements: Sequence[Measurement], n_rollouts: int,
                  extra_names: Sequence[str], groups: np.ndarray | None, metadata: Mapping[str, Any]) -> AffordanceDataset:
    """The dataset of one chunk from its rows' features and rollout sums."""
    total, total_sq, total_extra = sums
    mean = total / n_rollouts
    var = np.maximum(total_sq / n_rollouts - mean * mean, 0.0)
    for j, mm in enumerate(measurements):  # rounding may step an average a hair outside the bounds
        lo, hi = mm.resolved_bounds
        mean[:, j] = np.clip(mean[:, j], lo, hi)
    return AffordanceDataset(
        X, mean, measurements, groups=groups, metadata=dict(metadata),
        extras={"Y_std": np.sqrt(var), "n_rollouts": np.full(X.shape[0], n_rollouts, dtype=np.int64),
                **{name: total_extra[:, k] / n_rollouts for k, name in enumerate(extra_names)}},
    )


def run_chunked(task: RolloutChunkTask, X: np.ndarray, states: Sequence[Any], actions: Sequence[Any],
                ids: Sequence[int], groups: np.ndarray | None, metadata: Mapping[str, Any], options: Any,
                store: Any, chunk_rows: int | None, progress: bool, desc: str) -> AffordanceDataset:
    """Every chunk of rows, from the store when finished there, else on the executor; merged."""
    from affordance.execution import executor_for, imap
    from affordance.store import ChunkStore

    n = X.shape[0]
    opts = executor_for(options)
    size = chunk_rows if chunk_rows is not None else (n if store is None and opts.workers == 1 else DEFAULT_CHUNK_ROWS)
    chunks = [np.arange(s, min(s + size, n)) for s in range(0, n, size)]
    ids_arr = np.asarray(ids, dtype=np.int64)
    chunk_store = None
    done: dict[int, AffordanceDataset] = {}
    if store is not None:
        key = {"kind": "affordance.estimate_consequences", "policy": metadata.get("policy"), "seed": task.root,
               "n_rollouts": task.n_rollouts, "max_policy_steps": task.max_policy_steps,
               "measurements": [mm.model_dump(mode="json") for mm in task.measurements],
               "extras": list(task.extras), "inputs": _digest(X, ids_arr),
               "groups": None if groups is None else _digest(np.asarray(groups).astype(str)),
               "metadata": dict(metadata)}
        chunk_store = ChunkStore(store, key)
        done = {k: part for k, part in chunk_store.finished([ids_arr[c] for c in chunks]).items()}
    todo = [k for k in range(len(chunks)) if k not in done]

    def part_of(k: int, sums: ChunkResult) -> AffordanceDataset:
        rows = chunks[k]
        return chunk_dataset(X[rows], sums, task.measurements, task.n_rollouts, task.extras,
                             None if groups is None else groups[rows], metadata)

    items = [([int(i) for i in ids_arr[chunks[k]]], [states[int(i)] for i in chunks[k]], [actions[int(i)] for i in chunks[k]])
             for k in todo]
    if items:
        for pos, sums in imap(task, items, opts, weight=lambda it: len(it[0]) * task.n_rollouts,
                              progress=progress, desc=desc, unit="rollout"):
            k = todo[pos]
            part = part_of(k, sums)
            if chunk_store is not None:
                chunk_store.save(ids_arr[chunks[k]], part)
            done[k] = part
    parts = [done[k] for k in range(len(chunks))]
    if len(parts) == 1 and chunk_store is None:
        return parts[0]
    return ChunkStore.merge(parts, metadata=metadata)


def resolve_simulator(simulator: Any) -> Callable[[], Any] | Any:
    """``simulator`` as the task takes it (an instance or a zero-argument factory)."""
    from affordance.rollouts import RolloutSimulator

    if isinstance(simulator, RolloutSimulator) or callable(simulator):
        return simulator
    raise InvalidInputError(f"simulator must be a RolloutSimulator (reset_to, step, measure) or a zero-argument "
                            f"factory of one, got {type(simulator).__name__}")


# ----------------------------------------------------------------------------- more rollouts where they tell most


def _mean_variance(dataset: AffordanceDataset, j: int) -> np.ndarray:
    """(n,) estimated variance of a single rollout's outcome of measurement j per row. For a
    probability the smoothed Bernoulli variance p'(1 - p') with p' = (k + 1/2) / (R + 1), so a row
    whose rollouts all agree still counts as uncertain; for a value the unbiased sample variance
    (the mean over rows where a row has one rollout)."""
    R = np.asarray(dataset.extras["n_rollouts"], dtype=np.float64)
    y = dataset.Y[:, j]
    if dataset.measurements[j].kind == "probability":
        p = (y * R + 0.5) / (R + 1.0)
        return p * (1.0 - p)
    std = np.asarray(dataset.extras["Y_std"], dtype=np.float64)[:, j]
    var = np.where(R > 1, std**2 * R / np.maximum(R - 1.0, 1.0), np.nan)
    fill = float(np.nanmean(var)) if np.isfinite(var).any() else 1.0
    return np.where(np.isfinite(var), var, fill)


def allocate_rollouts(dataset: AffordanceDataset, budget: int, measurement: str | None = None) -> np.ndarray:
    """(n,) extra rollouts per row, ``budget`` in all, each given where it shrinks the standard
    error of a row's label most: one at a time to the row with the largest drop of
    ``var_i / R_i - var_i / (R_i + 1)`` (:func:`_mean_variance` of ``measurement``, default the
    first probability measurement, else the first)."""
    import heapq

    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 0:
        raise InvalidInputError(f"budget must be an integer >= 0, got {budget!r}")
    names = dataset.measurement_names
    if measurement is None:
        probs = [m.name for m in dataset.measurements if m.kind == "probability"]
        measurement = probs[0] if probs else names[0]
    if measurement not in names:
        raise InvalidInputError(f"unknown measurement {measurement!r}; expected one of {names}")
    var = _mean_variance(dataset, names.index(measurement))
    R = np.asarray(dataset.extras["n_rollouts"], dtype=np.int64).copy()
    extra = np.zeros(len(dataset), dtype=np.int64)
    heap = [(-(v / r - v / (r + 1)), i) for i, (v, r) in enumerate(zip(var, R, strict=True))]
    heapq.heapify(heap)
    for _ in range(budget):
        _, i = heapq.heappop(heap)
        extra[i] += 1
        r = R[i] + extra[i]
        heapq.heappush(heap, (-(var[i] / r - var[i] / (r + 1)), i))
    return extra


def add_rollouts(dataset: AffordanceDataset, simulator: Any, policy: Any, states: Sequence[Any],
                 actions: Sequence[Any], budget: int, measurement: str | None = None, *,
                 row_ids: Sequence[int] | None = None, workers: int | Any = 1, progress: bool = False,
                 max_policy_steps: int = 10_000) -> AffordanceDataset:
    """``dataset`` (made by :func:`~affordance.estimate_consequences` from ``states`` and
    ``actions``) with ``budget`` more rollouts, placed by :func:`allocate_rollouts`. Row i's new
    rollouts continue its streams (``SeedSequence(seed, spawn_key=(i, r))`` for r = R_i, R_i + 1,
    ...), so a row brought from 4 to 8 rollouts holds what 8 rollouts from the start would give
    (up to rounding in the sums). ``extras["n_rollouts"]`` records each row's count."""
    from affordance.execution import executor_for, imap
    from affordance.rollouts import as_policy

    pol = as_policy(policy)
    if len(states) != len(dataset) or len(actions) != len(dataset):
        raise InvalidInputError(f"states and actions must be the dataset's {len(dataset)} rows, "
                                f"got {len(states)} and {len(actions)}")
    meta = dataset.metadata
    if meta.get("estimator") != "monte_carlo_mean" or not isinstance(meta.get("seed"), int):
        raise InvalidInputError("add_rollouts extends a dataset made by estimate_consequences (its metadata "
                                "records the estimator and the seed)")
    if meta.get("policy") != pol.name:
        raise InvalidInputError(f"the dataset was labelled with policy {meta.get('policy')!r}, not {pol.name!r}")
    extra = allocate_rollouts(dataset, budget, measurement)
    ids = list(range(len(dataset))) if row_ids is None else [int(i) for i in row_ids]
    reserved = {"Y_std", "n_rollouts", *dataset.measurement_names}
    extra_names = tuple(k for k in dataset.extras if k not in reserved and np.asarray(dataset.extras[k]).ndim == 1
                        and np.asarray(dataset.extras[k]).dtype.kind == "f")
    R = np.asarray(dataset.extras["n_rollouts"], dtype=np.int64)
    task = RolloutChunkTask(resolve_simulator(simulator), pol, dataset.measurements, 0, int(meta["seed"]),
                            max_policy_steps, extra_names)
    rows = np.flatnonzero(extra > 0)
    size = DEFAULT_CHUNK_ROWS
    chunks = [rows[s:s + size] for s in range(0, rows.size, size)]
    items = [([ids[i] for i in c], [states[int(i)] for i in c], [actions[int(i)] for i in c],
              [int(R[i]) for i in c], [int(extra[i]) for i in c]) for c in chunks]
    Y = np.array(dataset.Y, dtype=np.float64)
    std = np.array(dataset.extras["Y_std"], dtype=np.float64)
    total = Y * R[:, None]
    total_sq = (std**2 + Y**2) * R[:, None]
    ex_total = {k: np.asarray(dataset.extras[k], dtype=np.float64) * R for k in extra_names}
    for pos, (s, sq, se) in imap(task, items, executor_for(workers), progress=progress, desc="more rollouts",
                                 unit="row"):
        c = chunks[pos]
        total[c] += s
        total_sq[c] += sq
        for q, k in enumerate(extra_names):
            ex_total[k][c] += se[:, q]
    n_new = R + extra
    mean = total / n_new[:, None]
    var = np.maximum(total_sq / n_new[:, None] - mean * mean, 0.0)
    for j, mm in enumerate(dataset.measurements):
        lo, hi = mm.resolved_bounds
        mean[:, j] = np.clip(mean[:, j], lo, hi)
    extras = dict(dataset.extras)
    extras.update({"Y_std": np.sqrt(var), "n_rollouts": n_new, **{k: ex_total[k] / n_new for k in extra_names}})
    return AffordanceDataset(dataset.X, mean, dataset.measurements, groups=dataset.groups,
                             metadata={**meta, "n_rollouts": "varies" if len(set(n_new.tolist())) > 1 else int(n_new[0]),
                                       "added_rollouts": int(budget) + int(meta.get("added_rollouts", 0))},
                             extras=extras)
