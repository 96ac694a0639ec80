"""The paper's evaluation protocol in miniature, on test-split scenes only.

For each policy p, evaluation seed s_k (k = 1..K) and case c (p unfiltered, or p filtered by an
intent of :data:`affordance.filters.PAPER_INTENTS` through :class:`~affordance.filters.IntentFilter`
on p's MAP):

1. draw the test TAGs in a seeded random order, ``default_rng(s_k).permutation(test rows)``,
   keeping the first ``draws`` (all by default);
2. an unfiltered case executes every drawn TAG; a filtered case executes the drawn TAGs the
   filter accepts and discards the rest (executed + discarded = drawn);
3. an executed TAG's realised outcome is a FRESH rollout of p from that TAG with seed s_k (rollout
   stream ``SeedSequence(s_k, spawn_key=(row, 0))``), never the rollouts its label came from.
   All cases of one seed share these realised outcomes (common random numbers: the cases differ
   only in which TAGs they execute). SLM is deterministic, so it is rolled out once and the
   agreement with its labels is reported.

Guarantee mode (beyond the paper): for each target t of ``evaluate.guarantees`` a case
``<policy>-G:<t>`` accepts the TAGs whose predicted P(success) is at least a threshold chosen on
the VALIDATION scenes' labels by :func:`affordance.calibration.choose_threshold`, so that success
among the accepted is >= t with probability ``guarantee_confidence``
(:func:`guaranteed_threshold`); the case's ``guarantee`` entry holds the threshold, its
validation evidence and whether the realised test success met t. No threshold passing means the
case accepts nothing.

Drop-guarantee mode (strategy II with a guarantee; none by default): for each target t of
``evaluate.drop_guarantees`` a case ``<policy>-GD:<t>`` keeps the TAGs whose predicted P(drop)
is at most a threshold chosen on the VALIDATION scenes' labels by
:func:`~affordance.calibration.choose_threshold` with ``direction="at_most"``, so that the drop
rate among the kept is <= t with probability ``guarantee_confidence``
(:func:`drop_guaranteed_threshold`). The paper's strategy II discards TAGs whose P(drop) exceeds
a fixed 0.1-0.3; a badly calibrated or rare drop head never gets there, while this threshold
reads only the ranking the head gives and the validation outcomes. A TAG is one state with one
candidate here (the grasp filter executes each kept TAG), so the row-level test is the
state-level one (:func:`affordance.calibration.calibrate` is for rules choosing among several
candidates per state). The sequence starts at the fewest kept TAGs at which a drop rate of t / 2
would pass (:func:`auto_min_kept`, at least ``guarantee_min_accepted``): fewer cannot pass unless
almost none drop, and a failed first test ends the sequence. No threshold passing means the case
discards every TAG. The case's ``guarantee`` entry also holds the paired comparison on the test
scenes: the kept episodes' drop rate minus every drawn episode's, with a scene-bootstrap interval
(:func:`paired_scene_rate_difference`: both rates on the same resampled scenes).

Reported per case, pooled over seeds (``pooled_over``: "seeds"), except that a deterministic
policy's seeds repeat the same episodes, so its figures count each distinct drawn TAG once
("distinct TAGs"; its ``outcomes-<p>.npz`` holds those episodes once): TAGs drawn, executed (n),
success % and dropped % of the executed, with two-sided Clopper-Pearson intervals at ``confidence``
(``clopper_pearson_lower/upper`` at (1 + confidence) / 2), mean NGOM with a normal-approximation
interval at the same ``confidence`` (mean +- z s / sqrt(n), z the (1 + confidence) / 2 standard
normal quantile), discarded % of the drawn; and each seed's figures. For a stochastic policy the
pooled intervals treat the K x n episodes as independent; the seeds share TAGs, so they are
somewhat optimistic. Every case also carries ``success_ci_scenes``: a 95 % (``confidence``)
percentile interval from resampling whole test scenes (:func:`scene_bootstrap_interval`, 2,000
resamples): the TAGs of one scene share its tangle, so the binomial interval, which treats them
as independent, is narrower than the evidence warrants when outcomes cluster by scene.

Resuming: the realised outcomes are rolled out in chunks of ``label.chunk_rows`` rows, each kept
as it finishes in ``<out>/outcomes.parts/`` (:data:`PARTS`, the core's
:class:`affordance.store.ChunkStore`, keyed by the TAG dataset's identity, the rollout settings,
the agent's weights, the chunk's rows and a digest of their start states), so an evaluation
killed part way rolls out only the missing chunks when run again (a damaged chunk is rolled out
again, with a warning); the folder is removed when the evaluation has finished.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from affordance import AffordanceDataset
from affordance.execution import ExecutorOptions
from affordance.filters import PAPER_INTENTS, IntentFilter
from affordance.policies import is_deterministic
from affordance.statistics import (
    binomial_interval,
    cluster_bootstrap_rate,
    cluster_bootstrap_ratio,
    normal_quantile,
    paired_cluster_bootstrap,
)
from affordance.store import ChunkStore
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig, RunError
from domains.hooks.experiments.labels import ChunkResult, RolloutJob, TAGTable, run_rollouts
from domains.hooks.experiments.measurements import MEASUREMENT_INDEX
from domains.hooks.experiments.results import (
    CaseFigures,
    CaseResult,
    EvaluationResults,
    Guarantee,
    Interval,
    SeedFigures,
)
from domains.hooks.rl.baselines import make_policy

__all__ = ["CaseCounts", "auto_min_kept", "binomial_interval", "case_counts", "drop_guaranteed_threshold",
           "evaluate_policies", "normal_quantile", "paired_scene_bootstrap", "paired_scene_rate_difference",
           "scene_bootstrap_interval", "summarise_case"]


PARTS = "outcomes.parts"
"""The folder (in the evaluation's output folder) of the finished chunks of realised outcomes of
an evaluation in progress (the core's :class:`~affordance.store.ChunkStore`); removed when the
evaluation has finished."""

_ROTATION = len(MEASUREMENT_INDEX)
"""Column of NGOM's rotation part in realised outcomes (after the three measurements)."""


@dataclass(frozen=True)
class CaseCounts:
    """The counts one case's figures rest on (one seed, a sum over seeds, or over agents):
    TAGs drawn, executed and discarded, successes and drops among the executed, and the sum
    and sum of squares of their NGOM (m) and of its rotation part (rad; None where the
    outcomes lack it). :func:`summarise_case` turns counts into rates and intervals."""

    drawn: int
    executed: int
    discarded: int
    successes: int
    drops: int
    ngom_sum: float
    ngom_sq_sum: float
    ngom_rotation_sum: float | None = None
    ngom_rotation_sq_sum: float | None = None

    @classmethod
    def total(cls, counts: Sequence[CaseCounts]) -> CaseCounts:
        """The sum of several counts (seeds, or agents); a rotation sum is None where one of
        them lacks it (outcomes without the rotation column)."""
        if not counts:
            raise InvalidConfigError("CaseCounts.total needs at least one CaseCounts")

        def opt(name: str) -> float | None:
            vals = [getattr(c, name) for c in counts]
            return None if any(v is None for v in vals) else float(sum(vals))

        return cls(drawn=sum(c.drawn for c in counts), executed=sum(c.executed for c in counts),
                   discarded=sum(c.discarded for c in counts), successes=sum(c.successes for c in counts),
                   drops=sum(c.drops for c in counts), ngom_sum=float(sum(c.ngom_sum for c in counts)),
                   ngom_sq_sum=float(sum(c.ngom_sq_sum for c in counts)),
                   ngom_rotation_sum=opt("ngom_rotation_sum"), ngom_rotation_sq_sum=opt("ngom_rotation_sq_sum"))


def case_counts(accept: np.ndarray, outcomes: np.ndarray) -> CaseCounts:
    """Counts of one case on one seed: ``accept`` (d,) bool over the drawn TAGs, ``outcomes``
    (d, 3) realised [success, drop, ngom] of the same TAGs (read only where accepted), or
    (d, 4) with NGOM's rotation part (radians) as a fourth column."""
    accept = np.asarray(accept, dtype=bool)
    ex = np.asarray(outcomes)[accept]
    rot = ex[:, _ROTATION] if ex.shape[1] > _ROTATION else None
    success, drop, ngom = (ex[:, MEASUREMENT_INDEX[m]] for m in ("success", "drop", "ngom"))
    return CaseCounts(drawn=int(accept.size), executed=int(accept.sum()), discarded=int((~accept).sum()),
                      successes=round(float(success.sum())), drops=round(float(drop.sum())),
                      ngom_sum=float(ngom.sum()), ngom_sq_sum=float((ngom ** 2).sum()),
                      ngom_rotation_sum=None if rot is None else float(rot.sum()),
                      ngom_rotation_sq_sum=None if rot is None else float((rot ** 2).sum()))


def _scene_ratio_interval(scenes: np.ndarray, numerator: np.ndarray, denominator: np.ndarray, confidence: float,
                          n_boot: int, seed: int, stream: tuple[int, ...] = ()) -> list[float]:
    """:func:`affordance.statistics.cluster_bootstrap_ratio` over scenes, in %."""
    lo, hi = cluster_bootstrap_ratio(scenes, numerator, denominator, confidence, n_boot, seed, stream)
    return [100.0 * lo, 100.0 * hi]


def scene_bootstrap_interval(scenes: np.ndarray, accept: np.ndarray, success: np.ndarray, confidence: float,
                             n_boot: int = 2000, seed: int = 0) -> list[float | None]:
    """:func:`affordance.statistics.cluster_bootstrap_rate` over scenes (TAGs of one scene share its
    tangle, so they are not independent trials), in %; [None, None] if no episode is accepted."""
    lo, hi = cluster_bootstrap_rate(scenes, accept, success, confidence, n_boot, seed)
    return [None, None] if lo is None or hi is None else [100.0 * lo, 100.0 * hi]


def paired_scene_bootstrap(scenes: np.ndarray, diff: np.ndarray, confidence: float, n_boot: int = 2000,
                           seed: int = 0) -> list[float]:
    """:func:`affordance.statistics.paired_cluster_bootstrap` of a per-TAG difference ``diff`` over
    scenes, in points (%). (t,) inputs."""
    scenes, diff = np.asarray(scenes), np.asarray(diff, dtype=float)
    if diff.size == 0 or diff.shape != scenes.shape:
        raise InvalidConfigError(f"paired_scene_bootstrap needs equal, non-empty (t,) arrays, got "
                                 f"{scenes.shape} and {diff.shape}")
    lo, hi = paired_cluster_bootstrap(scenes, diff, confidence, n_boot, seed)
    return [100.0 * lo, 100.0 * hi]


def paired_scene_rate_difference(scenes: np.ndarray, accept: np.ndarray, outcome: np.ndarray, confidence: float,
                                 n_boot: int = 2000, seed: int = 0) -> tuple[float | None, list[float | None]]:
    """A filter's effect on a rate, paired by scene: the rate of ``outcome`` among the accepted
    episodes minus its rate among all of them (points), and a percentile interval at
    ``confidence`` from resampling whole scenes with replacement, both rates computed on the same
    resample (resamples that accept nothing are skipped). The accepted episodes are a subset of
    all, so the two rates share their episodes: comparing their separate intervals ignores that
    pairing. (t,) inputs; (None, [None, None]) when nothing is accepted."""
    scenes = np.asarray(scenes)
    accept, outcome = np.asarray(accept, dtype=bool), np.asarray(outcome, dtype=float)
    if scenes.ndim != 1 or scenes.size == 0 or accept.shape != scenes.shape or outcome.shape != scenes.shape:
        raise InvalidConfigError(f"paired_scene_rate_difference needs equal, non-empty (t,) arrays, got "
                                 f"{scenes.shape}, {accept.shape} and {outcome.shape}")
    if not accept.any():
        return None, [None, None]
    point = 100.0 * (float(outcome[accept].mean()) - float(outcome.mean()))
    ids, inv = np.unique(scenes, return_inverse=True)
    per = [np.bincount(inv, weights=w, minlength=ids.size) for w in (outcome * accept, accept.astype(float), outcome,
                                                                     np.ones(scenes.size))]  # (G,) each
    rng = np.random.default_rng(np.random.SeedSequence([seed, ids.size, 1]))
    draw = rng.integers(0, ids.size, size=(n_boot, ids.size))  # (B, G) scene indices
    k_acc, n_acc, k_all, n_all = (w[draw].sum(axis=1) for w in per)  # (B,) each
    ok = n_acc > 0
    diffs = k_acc[ok] / n_acc[ok] - k_all[ok] / n_all[ok]
    lo, hi = np.quantile(diffs, [0.5 - confidence / 2.0, 0.5 + confidence / 2.0])
    return point, [100.0 * float(lo), 100.0 * float(hi)]


def _mean_and_half(total: float | None, sq_total: float | None, n: int,
                   confidence: float) -> tuple[float | None, float | None]:
    """Mean of n values from their sum and sum of squares, and the half-width of its normal
    interval at ``confidence`` (None where n < 2)."""
    if n == 0 or total is None or sq_total is None:
        return None, None
    mean = total / n
    if n < 2:
        return mean, None
    var = max(sq_total / n - mean * mean, 0.0) * n / (n - 1)
    return mean, normal_quantile(0.5 + confidence / 2.0) * float(np.sqrt(var / n))


def summarise_case(per_seed: Sequence[CaseCounts], confidence: float,
                   pooled: CaseCounts | None = None) -> CaseFigures:
    """Pool one case's per-seed counts into rates (%), intervals and the per-seed rates
    (:class:`~domains.hooks.experiments.results.CaseFigures`).

    ``pooled`` (counts of :func:`case_counts`) replaces the sum over seeds as the basis of the
    pooled figures: for a deterministic policy the seeds repeat the same episodes, and the
    distinct episodes, counted once, are the evidence there is."""
    tot = CaseCounts.total(per_seed) if pooled is None else pooled
    n, d = tot.executed, tot.drawn

    def pct(k: int, m: int) -> float | None:
        return None if m == 0 else 100.0 * k / m

    def pct_ci(k: int, m: int) -> Interval:
        lo, hi = binomial_interval(k, m, confidence)
        return Interval(None if lo is None else 100.0 * lo, None if hi is None else 100.0 * hi)

    mean, half = _mean_and_half(tot.ngom_sum, tot.ngom_sq_sum, n, confidence)
    rot_mean, rot_half = _mean_and_half(tot.ngom_rotation_sum, tot.ngom_rotation_sq_sum, n, confidence)
    return CaseFigures(
        drawn=tot.drawn, executed=tot.executed, discarded=tot.discarded, successes=tot.successes,
        drops=tot.drops,
        success_pct=pct(tot.successes, n), success_ci=pct_ci(tot.successes, n),
        dropped_pct=pct(tot.drops, n), dropped_ci=pct_ci(tot.drops, n),
        ngom_mean=mean, ngom_ci_half=half, ngom_rotation_mean=rot_mean, ngom_rotation_ci_half=rot_half,
        discarded_pct=pct(tot.discarded, d), discarded_ci=pct_ci(tot.discarded, d),
        per_seed=tuple(SeedFigures(success_pct=pct(s.successes, s.executed),
                                   dropped_pct=pct(s.drops, s.executed),
                                   ngom_mean=None if s.executed == 0 else s.ngom_sum / s.executed,
                                   discarded_pct=pct(s.discarded, s.drawn), executed=s.executed)
                       for s in per_seed),
    )


def _outcome_store(table: TAGTable, job: RolloutJob, root: Path) -> ChunkStore:
    """The chunk store of ``job``'s realised outcomes (the core's
    :class:`~affordance.store.ChunkStore`), keyed by what decides them: the TAG dataset's
    identity (its manifest's: task, seed, every collection setting), the rollout settings
    (policy, seed, SLM lift, action budget, gripper) and the agent's weights (SHA-256)."""
    from domains.hooks.experiments.labels import _agent_digest, _settings_key, tags_identity

    return ChunkStore(root, {"what": "realised outcomes: success, drop, ngom (m), ngom rotation (rad); one "
                                     "rollout per TAG row", "tags": tags_identity(table.path),
                             **_settings_key(job, table.task, _agent_digest(job))})


def _chunk_identity(table: TAGTable, rows: np.ndarray) -> dict[str, Any]:
    """A chunk of evaluation rollouts by its rows and a digest of what its episodes start from
    (each row's post-grasp state and hook, each of their scenes' settled state)."""
    import hashlib

    h = hashlib.sha256()
    h.update(np.ascontiguousarray(table.states[rows], dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(table.hooks[rows], dtype=np.int64).tobytes())
    for scene in np.unique(table.scene_ids[rows]):
        h.update(np.ascontiguousarray(table.scene_states[int(scene)], dtype=np.float64).tobytes())
    return {"rows": [int(r) for r in rows], "inputs": h.hexdigest()}


def _realised(table: TAGTable, config: RunConfig, policy: str, rows_per_seed: list[np.ndarray],
              seeds: list[int], workers: int | ExecutorOptions, progress: bool,
              agent_path: str | None, parts: Path) -> list[np.ndarray]:
    """Fresh outcomes (len(rows), 4) of one rollout of ``policy`` from each TAG row, per seed:
    success, drop, NGOM (m) and NGOM's rotation part (rad).

    Each finished chunk of ``label.chunk_rows`` rows is kept in the folder ``parts`` by the
    core's chunk store (:func:`_outcome_store`) as it arrives, so a rerun after a kill rolls
    out only the missing chunks; the outcomes are the store's aligned arrays of each seed's
    chunks, in the drawn order."""
    step = config.label.chunk_rows
    jobs = [RolloutJob(tags_path=str(table.path), task=config.task, policy=policy,
                       slm_lift_height=config.label.slm_lift_height, max_actions=config.label.max_actions,
                       n_rollouts=1, seed=int(seed), agent_path=agent_path, gripper=config.gripper_items())
            for seed in seeds]
    chunks = [[rows[i:i + step] for i in range(0, rows.shape[0], step)] for rows in rows_per_seed]
    stores = [_outcome_store(table, job, parts) for job in jobs]
    ids = [[_chunk_identity(table, c) for c in cs] for cs in chunks]
    todo = [(k, j) for k, cs in enumerate(chunks) for j in range(len(cs)) if stores[k].get(ids[k][j]) is None]

    def save(i: int, result: ChunkResult) -> None:
        k, j = todo[i]
        r, Y, _std, flags = result
        Yr = np.zeros((r.shape[0], 4))
        Yr[:, :3] = Y
        Yr[:, 3] = flags["ngom_rotation"]
        stores[k].put(ids[k][j], {"row": np.asarray(r, dtype=np.int64), "outcomes": Yr})

    n_chunks = sum(len(cs) for cs in chunks)
    run_rollouts([(jobs[k], chunks[k][j]) for k, j in todo], save, workers=workers, progress=progress,
                 desc=f"evaluate {policy} ({len(seeds)} seeds, {len(todo)}/{n_chunks} chunks)")
    outs = []
    for k, rows in enumerate(rows_per_seed):
        if rows.shape[0] == 0:
            outs.append(np.zeros((0, 4)))
            continue
        got = stores[k].aligned(ids[k])
        if not np.array_equal(got["row"], rows):
            raise RunError(f"the evaluation chunks of {policy} (seed {seeds[k]}) do not cover the drawn rows")
        outs.append(got["outcomes"])
    return outs


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def guaranteed_threshold(labels: AffordanceDataset, pred: Any, target: float, confidence: float,
                         rollouts: int, min_accepted: int) -> Any:
    """The guarantee mode's threshold on the MAP's P(success): chosen on the VALIDATION scenes'
    labelled TAGs by :func:`affordance.calibration.choose_threshold` so that success among the
    accepted is >= ``target`` with probability ``confidence``. A TAG labelled with r rollouts
    counts as r episodes (its label rate times r successes), all with the TAG's score.

    The validation scenes chose the MAP's training length and learner, so they are not wholly
    unseen by the predictor; the test scenes then report the realised rate honestly."""
    from affordance.calibration import choose_threshold
    from domains.hooks.grasping.split import SPLITS

    val = np.flatnonzero(np.asarray(labels.extras["split"]) == SPLITS.index("validation"))
    if val.size == 0:
        raise RunError("the guarantee mode needs labelled validation TAGs; collect more grasps")
    success = MEASUREMENT_INDEX["success"]
    score = pred.predict(np.array(labels.X[val]))[:, success]  # (v,) P(success)
    wins = np.rint(labels.column("success")[val] * rollouts).astype(int)  # successes per TAG
    scores = np.repeat(score, rollouts)
    outcomes = (np.arange(rollouts)[None, :] < wins[:, None]).astype(float).reshape(-1)
    # the 1,001-point grid over [0, 1] that docs/results/five-tasks.md's guarantee figures were made with
    # (choose_threshold's default grid is now at score quantiles)
    return choose_threshold(scores, outcomes, target, confidence=confidence, direction="at_least",
                            thresholds=np.linspace(0.0, 1.0, 1001), min_accepted=min(min_accepted, scores.size))


def auto_min_kept(target: float, confidence: float) -> int:
    """The fewest kept TAGs n at which a drop rate of ``target`` / 2 passes the at-most test:
    ``clopper_pearson_upper(floor(n target / 2), n, confidence) <= target`` (at least 10). The
    drop guarantee's fixed sequence starts there (it depends on target and confidence only, not
    on outcomes, so the guarantee is unchanged): e.g. 194 for target 0.02 at confidence 0.9,
    where even 0 drops among 113 kept TAGs cannot pass."""
    from affordance.calibration import clopper_pearson_upper

    if not 0.0 < target < 1.0 or not 0.0 < confidence < 1.0:
        raise InvalidConfigError(f"auto_min_kept needs a target and a confidence in (0, 1), got {target!r} and "
                                 f"{confidence!r}")
    for upper in (1_000, 20_000, 400_000):  # scanned at once, a wider range only when needed
        n = np.arange(10, upper + 1)  # (N,) candidate counts
        passes = clopper_pearson_upper(np.floor(n * target / 2.0), n, confidence) <= target
        if passes.any():
            return int(n[np.argmax(passes)])
    return 400_000


def drop_guaranteed_threshold(labels: AffordanceDataset, pred: Any, target: float, confidence: float,
                              rollouts: int, min_accepted: int) -> Any:
    """The drop-guarantee mode's threshold on the MAP's P(drop): chosen on the VALIDATION
    scenes' labelled TAGs by :func:`affordance.calibration.choose_threshold` (``direction=
    "at_most"``, its default grid of score quantiles, tested from the lowest P(drop) upwards) so
    that the drop rate among the kept TAGs (P(drop) <= threshold) is <= ``target`` with
    probability ``confidence``. A TAG labelled with r rollouts counts as r episodes (its drop
    rate times r drops), all with the TAG's score. The sequence starts at the first threshold
    keeping ``max(min_accepted, auto_min_kept(target, confidence))`` episodes (or all of them,
    if fewer). Returns the core's ThresholdResult (threshold None: nothing passed, keep nothing).

    As for :func:`guaranteed_threshold`, the validation scenes chose the MAP's training length
    and learner, so they are not wholly unseen by the predictor; the test scenes report the
    realised rate honestly."""
    from affordance.calibration import choose_threshold
    from domains.hooks.grasping.split import SPLITS

    val = np.flatnonzero(np.asarray(labels.extras["split"]) == SPLITS.index("validation"))
    if val.size == 0:
        raise RunError("the drop-guarantee mode needs labelled validation TAGs; collect more grasps")
    drop = MEASUREMENT_INDEX["drop"]
    score = pred.predict(np.array(labels.X[val]))[:, drop]  # (v,) P(drop)
    drops = np.rint(labels.column("drop")[val] * rollouts).astype(int)  # drops per TAG
    scores = np.repeat(score, rollouts)
    outcomes = (np.arange(rollouts)[None, :] < drops[:, None]).astype(float).reshape(-1)
    start = max(min_accepted, auto_min_kept(target, confidence))
    return choose_threshold(scores, outcomes, target, confidence=confidence, direction="at_most",
                            min_accepted=min(start, scores.size))


def pooled_guarantee_bound(agents: Sequence[Guarantee], confidence: float) -> dict[str, Any]:
    """The validation figures of a guarantee case pooled over agents, each filtered by its own
    threshold (``agents``: each one's ``guarantee`` entry).

    ``validation_rate``: success among every accepted validation episode of every agent.
    ``validation_lower_bound``: the smallest bound of the agents that accept anything. Each
    agent's bound holds with probability ``confidence``; when all of them hold, every agent's
    rate is at least its bound, so any mix of their accepted episodes (the validation's, the
    test's) succeeds at least as often as the smallest: with probability at least
    ``joint_confidence`` = 1 - k (1 - confidence) over the k agents (the union bound). None
    when no agent accepts anything."""
    accepting = [g for g in agents if g.validation_accepted and g.validation_lower_bound is not None]
    if not accepting:
        return {"validation_rate": None, "validation_lower_bound": None, "joint_confidence": None}
    accepted = sum(g.validation_accepted for g in accepting)
    successes = sum((g.validation_rate or 0.0) * g.validation_accepted for g in accepting)
    return {"validation_rate": successes / accepted,
            "validation_lower_bound": min(g.validation_lower_bound for g in accepting
                                          if g.validation_lower_bound is not None),
            "joint_confidence": round(max(0.0, 1.0 - len(accepting) * (1.0 - confidence)), 12)}


def pooled_drop_guarantee_bound(agents: Sequence[Guarantee], confidence: float) -> dict[str, Any]:
    """The validation figures of a drop-guarantee case pooled over agents, each filtered by its
    own threshold: ``validation_rate`` the drop rate of every kept validation episode of every
    agent, ``validation_upper_bound`` the largest bound of the agents that keep anything (when
    every agent's bound holds, any mix of their kept episodes drops at most that often: jointly
    with probability ``joint_confidence`` = 1 - k (1 - confidence), the union bound over the k
    agents), the mirror of :func:`pooled_guarantee_bound`. None when no agent keeps anything."""
    keeping = [g for g in agents if g.validation_accepted and g.validation_upper_bound is not None]
    if not keeping:
        return {"validation_rate": None, "validation_upper_bound": None, "joint_confidence": None}
    kept = sum(g.validation_accepted for g in keeping)
    drops = sum((g.validation_rate or 0.0) * g.validation_accepted for g in keeping)
    return {"validation_rate": drops / kept,
            "validation_upper_bound": max(g.validation_upper_bound for g in keeping
                                          if g.validation_upper_bound is not None),
            "joint_confidence": round(max(0.0, 1.0 - len(keeping) * (1.0 - confidence)), 12)}


def _met(measurement: str, figures: Any, target: float) -> bool | None:
    """Whether a guarantee case's realised test rate met its target (None: nothing executed)."""
    if measurement == "drop":
        return None if figures.dropped_pct is None else figures.dropped_pct <= 100.0 * target
    return None if figures.success_pct is None else figures.success_pct >= 100.0 * target


def evaluate_policies(table: TAGTable, labels: dict[str, AffordanceDataset], maps: dict[str, Any],
                      config: RunConfig, out: Path, workers: int | ExecutorOptions = 1,
                      progress: bool = True,
                      agent_paths: dict[str, str | None] | None = None) -> EvaluationResults:
    """Run every case of ``config.evaluate`` (module docstring) for every policy instance
    (:meth:`RunConfig.instances`; ``labels``, ``maps`` and ``agent_paths`` are keyed by instance
    name); write ``out/outcomes-<instance>.npz`` (realised outcomes with the MAP's predictions,
    for calibration plots); return the results.

    With several training seeds per agent (``train.seeds`` > 1), ``cases`` holds each agent
    case pooled over its seeds' agents (each filtered by its own MAP, every agent's episodes
    counted: ``pooled_over`` "agent seeds", ``per_agent`` the figures of each) and
    ``agent_cases`` every agent's own cases; with one seed ``cases`` is each agent's own."""
    ev = config.evaluate
    seeds = list(config.resolved_seeds.evaluate)
    test = table.rows_of("test")
    if test.size == 0:
        raise RunError("the TAG dataset has no test-split scene to evaluate on; collect more grasps")
    out.mkdir(parents=True, exist_ok=True)
    cases: list[CaseResult] = []
    agent_cases: list[CaseResult] = []
    extra: dict[str, Any] = {}
    for policy in config.label.policies:
        instances = config.instances(policy)
        done = []
        for inst in instances:
            agent = (agent_paths or {}).get(inst.name)
            done.append(_evaluate_instance(table, labels[inst.name], maps[inst.name], config, out, inst.name, policy,
                                           test, seeds, workers, progress, agent, extra))
        if len(instances) == 1:
            cases += done[0][0]
            continue
        for inst, (inst_cases, _, _) in zip(instances, done, strict=True):
            agent_cases += [c.for_agent(inst.name, inst.train_seed) for c in inst_cases]
        cases += _pooled_over_agents(policy, instances, done, ev.confidence)
    results = EvaluationResults(
        cases=tuple(cases), seeds=tuple(seeds), n_test_tags=int(test.size),
        n_test_scenes=int(np.unique(table.scene_ids[test]).size), draws=ev.draws, confidence=ev.confidence,
        checks=extra, agent_seeds=tuple(config.agent_seeds) if agent_cases else None,
        agent_cases=tuple(agent_cases) if agent_cases else None)
    ChunkStore(out / PARTS, {}).clear()  # every outcome is in outcomes-<instance>.npz now
    return results


def _pooled_over_agents(policy: str, instances: list[Any], done: list[Any], confidence: float) -> list[CaseResult]:
    """Each case of ``policy`` pooled over its training seeds' agents: the counts each agent's
    case is based on, summed (per_agent: each agent's figures), and the scene bootstrap over the
    episodes of all of them. The agents share the test TAGs, so the binomial interval, which
    takes the episodes as independent, is somewhat optimistic; the scene interval keeps a
    scene's episodes of every agent together."""
    pooled = []
    for j, first in enumerate(done[0][0]):
        name = first.name
        basis = [d[1][name] for d in done]  # counts each agent's figures rest on
        summary = summarise_case(basis, confidence)  # their sum, each agent as one "seed"
        eps = [d[2][name] for d in done]  # (scenes, accept, success, drop) per agent
        sc = np.concatenate([e[0] for e in eps])
        acc = np.concatenate([e[1] for e in eps])
        suc = np.concatenate([e[2] for e in eps])
        guarantee = None
        if first.guarantee is not None and first.guarantee.measurement == "drop":
            gs = [d[0][j].guarantee for d in done]
            bound = pooled_drop_guarantee_bound(gs, first.guarantee.confidence)
            drop = np.concatenate([e[3] for e in eps])
            diff, diff_ci = paired_scene_rate_difference(sc, acc, drop, confidence)
            guarantee = Guarantee(
                target=first.guarantee.target, confidence=first.guarantee.confidence,
                threshold=tuple(g.threshold for g in gs),
                validation_episodes=sum(g.validation_episodes for g in gs),
                validation_accepted=sum(g.validation_accepted for g in gs),
                validation_rate=bound["validation_rate"], validation_lower_bound=None,
                joint_confidence=bound["joint_confidence"], pooled=True,
                met_on_test=_met("drop", summary, first.guarantee.target), measurement="drop",
                validation_upper_bound=bound["validation_upper_bound"], test_difference_pct=diff,
                test_difference_ci_scenes=Interval(*diff_ci))
        elif first.guarantee is not None:
            gs = [d[0][j].guarantee for d in done]
            bound = pooled_guarantee_bound(gs, first.guarantee.confidence)
            guarantee = Guarantee(
                target=first.guarantee.target, confidence=first.guarantee.confidence,
                threshold=tuple(g.threshold for g in gs),
                validation_episodes=sum(g.validation_episodes for g in gs),
                validation_accepted=sum(g.validation_accepted for g in gs),
                validation_rate=bound["validation_rate"], validation_lower_bound=bound["validation_lower_bound"],
                joint_confidence=bound["joint_confidence"], pooled=True,
                met_on_test=_met("success", summary, first.guarantee.target))
        pooled.append(CaseResult(
            name=name, policy=policy, intent=first.intent, paper_threshold=first.paper_threshold,
            pooled_over="agent seeds", agents=tuple(i.name for i in instances), figures=summary.without_per_seed(),
            per_agent=summary.per_seed,
            success_ci_scenes=Interval(*scene_bootstrap_interval(sc, acc, suc, confidence)), guarantee=guarantee))
    return pooled


def _evaluate_instance(table: TAGTable, labels: Any, pred: Any, config: RunConfig, out: Path, name: str,
                       policy: str, test: np.ndarray, seeds: list[int], workers: int | ExecutorOptions,
                       progress: bool, agent: str | None, extra: dict[str, Any]) -> tuple[Any, Any, Any]:
    """Every case of one policy instance ``name`` (of ``policy``; its labels, MAP and agent):
    returns (cases, the counts each case's figures rest on, per case the episodes its scene
    interval resamples as (scene ids, accepted, success, drop) arrays)."""
    ev = config.evaluate
    parts = out / PARTS
    cases: list[CaseResult] = []
    P = pred.predict(np.array(table.inputs[test]))  # (t, 3) predictions of every test TAG
    pos = {int(r): k for k, r in enumerate(test)}
    # the policy's own declaration (SLM and the greedy agents: True; RandomCM: False)
    deterministic = is_deterministic(make_policy(policy, slm_lift_height=config.label.slm_lift_height,
                                                 agent_path=agent))
    filters = {name: IntentFilter(pred, intent) for name, intent in ev.cases(policy).items()}
    accepted = {lab: f.accept(table.inputs[test]) for lab, f in filters.items()}  # (t,) each
    guarantees = {}
    if policy in ev.intents:  # the guarantee mode beside the paper's strategies
        for t in ev.guarantees:
            g = guaranteed_threshold(labels, pred, t, ev.guarantee_confidence,
                                     config.label.rollouts[policy], ev.guarantee_min_accepted)
            lab = f"G:{t:g}"
            accepted[lab] = g.accept(P[:, MEASUREMENT_INDEX["success"]])
            guarantees[lab] = {"target": t, "confidence": ev.guarantee_confidence, "threshold": g.threshold,
                               "validation_episodes": g.n_heldout, "validation_accepted": g.n_accepted,
                               "validation_rate": _finite(g.empirical_rate),
                               "validation_lower_bound": _finite(g.bound)}
        for t in ev.drop_guarantees:  # strategy II with a guarantee on the drop rate of the kept
            g = drop_guaranteed_threshold(labels, pred, t, ev.guarantee_confidence,
                                          config.label.rollouts[policy], ev.guarantee_min_accepted)
            lab = f"GD:{t:g}"
            accepted[lab] = g.accept(P[:, MEASUREMENT_INDEX["drop"]])
            guarantees[lab] = {"target": t, "confidence": ev.guarantee_confidence, "threshold": g.threshold,
                               "validation_episodes": g.n_heldout, "validation_accepted": g.n_accepted,
                               "validation_rate": _finite(g.empirical_rate), "validation_lower_bound": None,
                               "measurement": "drop", "validation_upper_bound": _finite(g.bound)}
    per_case: dict[str, list[CaseCounts]] = {policy: [], **{f"{policy}-{lab}": [] for lab in accepted}}
    draws = []
    for s in seeds:
        order = np.random.default_rng(s).permutation(test)
        draws.append(order if ev.draws is None else order[:ev.draws])  # (d,) TAG rows
    once: np.ndarray | None = None
    if deterministic:  # one rollout per test TAG serves every seed
        once = _realised(table, config, policy, [test], seeds[:1], workers, progress, agent, parts)[0]
        realised = [once[[pos[int(r)] for r in drawn]] for drawn in draws]
    else:
        realised = _realised(table, config, policy, draws, seeds, workers, progress, agent, parts)  # (d, 4) each
    rec_rows, rec_Y, rec_seed = [], [], []
    for k, (drawn, Y) in enumerate(zip(draws, realised, strict=True)):
        idx = np.array([pos[int(r)] for r in drawn])
        per_case[policy].append(case_counts(np.ones(drawn.size, dtype=bool), Y))
        for lab, acc in accepted.items():
            per_case[f"{policy}-{lab}"].append(case_counts(acc[idx], Y))
        if not deterministic:
            rec_rows.append(drawn)
            rec_Y.append(Y)
            rec_seed.append(np.full(drawn.size, k))
    pooled: dict[str, CaseCounts] = {}
    if deterministic and once is not None:  # every seed repeats the same episodes: count each TAG once
        union = np.unique(np.concatenate(draws))  # (u,) distinct drawn TAG rows
        idx = np.array([pos[int(r)] for r in union])
        pooled[policy] = case_counts(np.ones(union.size, dtype=bool), once[idx])
        for lab, acc in accepted.items():
            pooled[f"{policy}-{lab}"] = case_counts(acc[idx], once[idx])
        rec_rows, rec_Y, rec_seed = [union], [once[idx]], [np.zeros(union.size, dtype=np.int64)]
    # the cluster bootstrap over test scenes of every case, on the episodes its figures count
    ep_rows = np.concatenate(rec_rows)
    ep_success = np.concatenate(rec_Y)[:, MEASUREMENT_INDEX["success"]]
    ep_drop = np.concatenate(rec_Y)[:, MEASUREMENT_INDEX["drop"]]
    ep_idx = np.array([pos[int(r)] for r in ep_rows])
    ep_scenes = table.scene_ids[ep_rows]
    episodes = {policy: (ep_scenes, np.ones(ep_rows.size, dtype=bool), ep_success, ep_drop)}
    for lab, acc in accepted.items():
        episodes[f"{policy}-{lab}"] = (ep_scenes, acc[ep_idx], ep_success, ep_drop)
    basis: dict[str, CaseCounts] = {}
    for case_name, counts in per_case.items():
        intent = None if case_name == policy else case_name[len(policy) + 1:]
        basis[case_name] = pooled.get(case_name) or CaseCounts.total(counts)
        figures = summarise_case(counts, ev.confidence, pooled.get(case_name))
        guarantee = None
        if intent in guarantees:
            g = guarantees[intent]
            measurement = g.get("measurement", "success")
            more: dict[str, Any] = {}
            if measurement == "drop":  # the kept episodes' drop rate against every drawn one's, paired by scene
                sc, acc, _, drop = episodes[case_name]
                diff, diff_ci = paired_scene_rate_difference(sc, acc, drop, ev.confidence)
                more = {"test_difference_pct": diff, "test_difference_ci_scenes": Interval(*diff_ci)}
            guarantee = Guarantee(**g, **more, met_on_test=_met(measurement, figures, g["target"]))
        cases.append(CaseResult(
            name=case_name, policy=policy, intent=intent,
            paper_threshold=(intent is None or intent in PAPER_INTENTS) and guarantee is None,
            pooled_over="distinct TAGs" if case_name in pooled else "seeds", figures=figures,
            success_ci_scenes=Interval(*scene_bootstrap_interval(*episodes[case_name][:3], ev.confidence)),
            guarantee=guarantee))
    rows = ep_rows
    Yr = np.concatenate(rec_Y)
    AffordanceDataset(
        table.inputs[rows], Yr[:, :3], labels.measurements, groups=table.scene_ids[rows],
        metadata={"policy": policy, "instance": name, "seeds": seeds, "what": "realised outcomes of drawn test TAGs"},
        extras={"row": rows, "seed_index": np.concatenate(rec_seed),
                "predicted": P[[pos[int(r)] for r in rows]], "ngom_rotation": Yr[:, 3]},
    ).save(out / f"outcomes-{name}.npz")
    if deterministic and once is not None:
        lab_rows = {int(r): i for i, r in enumerate(labels.extras["row"])}
        Y_lab = np.asarray(labels.Y)[[lab_rows[int(r)] for r in test]]
        extra[f"{name}_fresh_equals_label"] = float(np.mean(np.all(np.abs(Y_lab - once[:, :3]) < 1e-9, axis=1)))
    return cases, basis, episodes
