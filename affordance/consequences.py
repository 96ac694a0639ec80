"""Monte-Carlo estimation of the consequences y^pi_hat(s, a) by rollouts.

For each state-action pair (s_i, a_i) and rollout r = 1..R:
restore s_i, apply a_i, follow the baseline policy pi_hat until the simulator says the episode
is over, and read the measurements. The estimate is the mean over rollouts,

    y_hat_j(s_i, a_i) = (1 / R) * sum_r o_j^(r),

where o_j^(r) is rollout r's outcome for measurement j. For a probability measurement the
outcome is 0/1 (the event happened or not) or a probability, and y_hat_j is the estimated
probability; for a value measurement y_hat_j is the sample mean. The per-row sample standard
deviation over rollouts is kept as ``extras["Y_std"]``.

Per-episode extras: a simulator's ``measure()`` may return more entries than the measurements
(e.g. a domain's "the physics went unstable" or "the gripper left the workspace" flags).
``estimate_consequences(..., extras=("unstable",))`` averages each named entry over the rollouts
of a row, like a measurement, into ``dataset.extras["unstable"]`` (n,); unnamed entries are
ignored.

Randomness: rollout r of the row with id i uses its own generator,
``SeedSequence(seed, spawn_key=(i, r))`` (the stream ``SeedSequence(seed).spawn`` hands out
per (row, rollout)). Row ids default to positions 0..n-1; passing ``row_ids`` lets a large job
be split into shards (or reordered) and still give each row exactly the values the single run
would. The root seed and the policy name are recorded in the dataset metadata.

Real jobs (:mod:`affordance.labelling`): ``workers=``, ``backend=`` and ``store=`` spread the
rows' chunks over processes or a Ray cluster and keep each finished chunk on disk, so a killed
job resumes; the result is byte-identical whatever the worker count. The labels' noise is
measured from the spread over each row's rollouts and a warning says when it dominates.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from affordance.data import AffordanceDataset
from affordance.errors import InvalidInputError, ShapeError
from affordance.labelling import RolloutChunkTask, resolve_simulator, run_chunked, warn_label_noise
from affordance.measurements import Measurement, check_measurement_names
from affordance.rollouts import (  # the episode layer; re-exported here, where users import it from
    PolicyLike,
    RolloutSimulator,
    as_policy,
    rollout_outcome,
)

__all__ = ["PolicyLike", "RolloutSimulator", "as_policy", "estimate_consequences", "rollout_outcome"]

def estimate_consequences(
    simulator: RolloutSimulator,
    policy: PolicyLike,
    states: Sequence[Any],
    actions: Sequence[Any],
    featurize: Callable[[Any, Any], Any],
    measurements: Sequence[Measurement],
    n_rollouts: int,
    seed: int | None,
    groups: Sequence[Any] | None = None,
    progress: bool = True,
    max_policy_steps: int = 10_000,
    metadata: Mapping[str, Any] | None = None,
    row_ids: Sequence[int] | None = None,
    extras: Sequence[str] = (),
    *,
    workers: int | Any = 1,
    backend: str | None = None,
    store: str | os.PathLike[str] | None = None,
    chunk_rows: int | None = None,
    warn_noise: bool = True,
) -> AffordanceDataset:
    """Estimate y^pi_hat(s_i, a_i) for every pair by ``n_rollouts`` rollouts each.

    Args:
        simulator: a :class:`RolloutSimulator`.
        policy: the baseline policy followed after the first action: a :class:`BaselinePolicy`
            or a bare callable (:func:`as_policy`).
        states, actions: equal-length sequences; row i is (states[i], actions[i]).
        featurize: ``featurize(state, action) -> (d,)`` feature vector, X's row i.
        measurements: the measurements to record (Y's columns).
        n_rollouts: R >= 1 rollouts per row.
        seed: root seed (an int); ``None`` draws fresh entropy, which is recorded.
        groups: optional ``(n,)`` group labels (e.g. scene ids) for grouped splits.
        progress: show a tqdm bar over rollouts.
        max_policy_steps: a rollout that is not done after this many policy actions is an error.
        metadata: extra JSON-able metadata merged into the dataset's.
        row_ids: ``(n,)`` distinct non-negative ints naming each row's random streams
            (default ``0..n-1``); a shard of rows 100..199 passes ``range(100, 200)``.
        extras: names of further entries of ``measure()``'s mapping (finite numbers, not
            measurements) to average over each row's rollouts into ``dataset.extras[name]`` (n,).
        workers: a count of workers (1: in this process) or
            :class:`~affordance.execution.ExecutorOptions` (backend, Ray address, retries, item
            timeout). With more than one worker, ``simulator`` is built in each worker: pass a
            zero-argument factory of it (picklable, e.g. a module-level function or a
            ``functools.partial``), and the policy, states and actions must pickle.
        backend: ``"local"`` or ``"ray"`` (shorthand for ``ExecutorOptions(workers, backend)``).
        store: a folder for finished chunks (:class:`affordance.store.ChunkStore`), locked while
            the job runs (:class:`affordance.locking.FolderLock`): a job killed at any moment
            and run again with the same arguments computes only the missing chunks. Needs an
            int ``seed``.
        chunk_rows: rows per chunk (default: all rows in one chunk with one worker and no
            store, else :data:`affordance.labelling.DEFAULT_CHUNK_ROWS`). Results do not depend
            on it, nor on ``workers`` or ``backend``: byte for byte.
        warn_noise: warn (:class:`affordance.labelling.LabelNoiseWarning`) when a measurement's
            labels are mostly rollout noise (:func:`affordance.labelling.label_noise`).

    Returns:
        An :class:`AffordanceDataset` with X (n, d), Y (n, m) = mean outcomes,
        ``extras["Y_std"]`` (n, m) = per-row standard deviation over rollouts (ddof=0),
        ``extras["n_rollouts"]`` (n,) and one (n,) mean per name in ``extras``, metadata
        ``{"policy", "seed", "n_rollouts", ...}``.

    Raises:
        UnknownMeasurementError: ``measure()`` lacks a measurement or a requested extra.
        InvalidInputError: an outcome or extra is not a finite number (in bounds), or an extra
            repeats a name, is a measurement, or is ``"Y_std"`` / ``"n_rollouts"``.
    """
    ms = check_measurement_names(measurements)
    policy = as_policy(policy)
    if len(states) != len(actions):
        raise ShapeError(f"states and actions must have the same length, got {len(states)} and {len(actions)}")
    if len(states) == 0:
        raise InvalidInputError("estimate_consequences needs at least one (state, action) pair")
    if isinstance(n_rollouts, bool) or not isinstance(n_rollouts, int) or n_rollouts < 1:
        raise InvalidInputError(f"n_rollouts must be an integer >= 1, got {n_rollouts!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0):
        raise InvalidInputError(f"seed must be a non-negative int or None, got {seed!r}")
    extra_names = [extras] if isinstance(extras, str) else list(extras)
    reserved = {"Y_std", "n_rollouts", *(mm.name for mm in ms)}
    if (len(set(extra_names)) != len(extra_names) or not all(isinstance(e, str) for e in extra_names)
            or reserved & set(extra_names)):
        raise InvalidInputError(
            f"extras must be distinct names other than the measurements, 'Y_std' and 'n_rollouts', "
            f"got {extra_names}")
    if store is not None and seed is None:
        raise InvalidInputError("a store resumes a job only under a fixed seed: pass seed=<int> with store=")
    root = int(np.random.SeedSequence().entropy) if seed is None else int(seed)  # type: ignore[arg-type]
    n = len(states)
    ids = list(range(n)) if row_ids is None else [int(i) for i in row_ids]
    if len(ids) != n or len(set(ids)) != n or min(ids) < 0:
        raise InvalidInputError(f"row_ids must be {n} distinct non-negative ints, got {list(row_ids or [])[:10]}...")
    if chunk_rows is not None and (isinstance(chunk_rows, bool) or not isinstance(chunk_rows, int) or chunk_rows < 1):
        raise InvalidInputError(f"chunk_rows must be an integer >= 1 or None, got {chunk_rows!r}")
    rows: list[np.ndarray] = []
    for i in range(n):
        x = np.asarray(featurize(states[i], actions[i]), dtype=np.float64).reshape(-1)
        if rows and x.shape != rows[0].shape:
            raise ShapeError(f"featurize returned {x.shape[0]} features for row {i}, {rows[0].shape[0]} for row 0")
        rows.append(x)
    X = np.stack(rows)  # (n, d)
    g = None if groups is None else np.asarray(groups)
    if g is not None and g.shape != (n,):
        raise ShapeError(f"groups must have shape ({n},), got {g.shape}")
    meta: dict[str, Any] = {"policy": policy.name, "seed": root, "n_rollouts": n_rollouts,
                            "estimator": "monte_carlo_mean"}
    meta.update(dict(metadata or {}))
    options = _executor_options(workers, backend)
    task = RolloutChunkTask(resolve_simulator(simulator), policy, ms, n_rollouts, root, max_policy_steps,
                            tuple(extra_names))
    lock = None
    if store is not None:
        from affordance.locking import FolderLock

        lock = FolderLock(store, purpose=f"estimate_consequences ({policy.name})").acquire()
    try:
        ds = run_chunked(task, X, states, actions, ids, g, meta, options, store, chunk_rows, progress,
                         desc=f"rollouts ({policy.name})")
    finally:
        if lock is not None:
            lock.release()
    if warn_noise:
        warn_label_noise(ds, bool(getattr(policy, "deterministic", False)))
    return ds


def _executor_options(workers: Any, backend: str | None) -> Any:
    """``workers`` (a count or :class:`~affordance.execution.ExecutorOptions`) and ``backend``
    as executor options."""
    from affordance.execution import ExecutorOptions, executor_for

    if backend is None:
        return executor_for(workers)
    if isinstance(workers, ExecutorOptions):
        if workers.backend != backend:
            raise InvalidInputError(f"backend={backend!r} contradicts the executor options' backend {workers.backend!r}")
        return workers
    return ExecutorOptions(workers=workers, backend=backend)  # type: ignore[arg-type]
