"""How the MAP's test-scene AUC grows with the number of training TAGs (``gam study scale``).

Given a TAG dataset (``<out>/tags``, from ``gam collect``) and a finished run folder ``agents_from``
whose trained agents (and settings: SLM lift, N actions, MAP section and seeds) are used:

1. every TAG is labelled by each policy of ``policies`` once (resumable:
   :func:`~domains.hooks.experiments.labels.label_policy`; a trained agent's labels are that
   fixed agent's greedy rollouts, so the study measures how well a MAP learns *that* policy's
   affordances as data grows);
2. the train scenes are put in a seeded order (``SeedSequence([seed, 0])``); for each size n of
   ``sizes`` the MAP is fitted on the first train scenes holding at least n TAGs (nested:
   every larger set contains the smaller), its length chosen on the fixed validation scenes,
   with each learner of the run's ``MapSection.learners`` and both inputs (pose; pose + latent),
   exactly as the map stage does (:func:`~domains.hooks.experiments.map_training.fit_map`);
   with ``conv``, also the CNN encoder of the signal study (``cnn:pose+latent``,
   :data:`~domains.hooks.experiments.signal.CONV_SETTINGS` with ``conv_max_steps``: the core's
   early stopping on a quarter of the train scenes); with ``privileged``, the privileged
   ceiling of every learner (``privileged``, ``gb:privileged``: pose + every hook's keypoints
   in the tip frame, :func:`~domains.hooks.experiments.signal.privileged_features`), fitted on
   the same scenes;
3. each model is scored on the fixed test scenes (success AUC against the label rate >= 0.5);
4. for a deterministic policy (SLM, a greedy agent) a test TAG's label IS its outcome (one
   rollout, and a fresh rollout repeats it: the evaluation's ``SLM_fresh_equals_label`` check),
   so the filter cases of ``intents`` are scored on the test labels directly: the deployable
   (pose + latent) model with the lowest validation loss, the CNN included, filters the test TAGs,
   and the success among the accepted, its 95 % Clopper-Pearson interval and the discarded
   fraction are reported beside the unfiltered rate;
5. with ``repeatability_tags`` > 0, the repeatability ceiling of each policy
   (:func:`~domains.hooks.experiments.signal.repeatability`: that many held-out TAGs rolled out
   ``perturbations`` times with the grasp perturbed by 1e-4 m / 1e-3 rad), its rollouts kept
   by chunk in ``<out>/scale/repeatability/<policy>/`` (the core's chunk store, keyed by the
   TAGs, the rollout settings, the agent's weights, the sigmas and the seed:
   :func:`~domains.hooks.experiments.signal.repeatability_store`), so a killed study resumes
   by chunk and a study run again with the same settings rolls out nothing.

Writes ``<out>/scale/scale.json`` (:class:`~domains.hooks.experiments.results.ScaleResults`),
``scale.md``, ``scale.png`` (AUC vs train TAGs, log x) and ``test-predictions-<policy>.npz``
(:data:`PREDICTIONS_FORMAT`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from affordance import AffordanceDataset
from affordance.archive import write_archive
from affordance.atomic import write_json_atomic, write_text_atomic
from affordance.execution import ExecutorOptions
from affordance.model_selection import KindLoss
from affordance.policies import is_deterministic
from affordance.splits import nested_group_subsets
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig
from domains.hooks.experiments.labels import RolloutJob, label_policy, load_tags
from domains.hooks.experiments.map_training import (
    deployed_variant,
    fit_map,
    fit_variants,
    heldout_metrics,
    split_labels,
    variant_columns,
)
from domains.hooks.experiments.results import (
    FilterCase,
    FittedScores,
    Interval,
    ScaleFilters,
    ScalePolicy,
    ScaleResults,
    ScaleSize,
)
from domains.hooks.figures import save_figure
from domains.hooks.rl.baselines import make_policy

__all__ = ["PREDICTIONS_FORMAT", "format_scale", "study_scale"]

PREDICTIONS_FORMAT = "gam-scale-test-predictions"
"""``scale/test-predictions-<policy>.npz`` (:mod:`affordance.archive`, a zip of ``.npy``):
``test_rows``, ``test_scenes``, ``test_Y`` and each fitted model's test predictions (n, 3), named
``<size>__<variant>`` with ``:`` and ``+`` as ``_`` (e.g. ``3000__gb_pose_latent``), so that
every AUC of ``scale.json`` can be recomputed from the files alone."""

_CONV_MIN_SCENES = 4
"""The CNN's early stopping holds out a quarter of the train scenes: below 4 it is not fitted."""


def _nested_train(train: AffordanceDataset, sizes: Sequence[int], seed: int) -> dict[int, AffordanceDataset]:
    """The nested train sets by scene (the core's :func:`~affordance.splits.nested_group_subsets`);
    a size beyond the train TAGs is left out."""
    rows = nested_group_subsets(len(train), sizes, train.groups,
                                np.random.default_rng(np.random.SeedSequence([seed, 0])))
    return {n: train.subset(r) for n, r in rows.items()}


def _filter_cases(pred: Any, test: AffordanceDataset, validation: AffordanceDataset, intents: Sequence[str],
                  discard_budgets: Sequence[float], config: RunConfig, seed: int) -> dict[str, FilterCase]:
    """The filter cases on the test TAGs: unfiltered, each intent of ``intents``, and for each
    budget b of ``discard_budgets`` strategy I with its threshold set on the *validation*
    scenes to discard a fraction b of them (case ``I@discard<=b``: the b-quantile of the
    validation P(success); the test discard is then whatever that threshold gives). Each case
    has its Clopper-Pearson interval and a scene-bootstrap interval of the accepted success."""
    from affordance.filters import IntentFilter
    from domains.hooks.experiments.config import parse_intent
    from domains.hooks.experiments.evaluation import (
        case_counts,
        scene_bootstrap_interval,
        summarise_case,
    )
    from domains.hooks.experiments.measurements import hook_column

    Y, X, scenes = np.asarray(test.Y), np.asarray(test.X), np.asarray(test.groups)
    p_test = hook_column(pred.predict(X), "success")
    p_val = hook_column(pred.predict(np.asarray(validation.X)), "success")
    cases: list[tuple[str, np.ndarray, dict[str, float]]] = [("unfiltered", np.ones(len(test), dtype=bool), {})]
    cases += [(label, IntentFilter(pred, parse_intent(label)).accept(X), {}) for label in intents]
    for b in discard_budgets:
        t = float(np.quantile(p_val, b, method="lower"))  # b = 0: the lowest, nothing discarded
        cases.append((f"I@discard<={b:g}", p_test >= t, {"threshold": t,
                      "validation_discarded_pct": 100.0 * float(np.mean(p_val < t))}))
    out = {}
    for name, accept, budget in cases:
        figures = summarise_case([case_counts(accept, Y)], config.evaluate.confidence).without_per_seed()
        ci = scene_bootstrap_interval(scenes, accept, hook_column(Y, "success"), config.evaluate.confidence, seed=seed)
        out[name] = FilterCase(figures, success_scene_ci=Interval.from_json(ci), threshold=budget.get("threshold"),
                               validation_discarded_pct=budget.get("validation_discarded_pct"))
    return out


def study_scale(out: str | Path, agents_from: str | Path, *, policies: Sequence[str] = ("SLM", "CM"),
                sizes: Sequence[int] = (250, 500, 1000, 2000, 3000), seed: int = 0,
                intents: Sequence[str] = ("I:0.8", "IV:0.8-0.2", "IV:0.9-0.1"),
                discard_budgets: Sequence[float] = (0.3,), conv: bool = False, conv_max_steps: int | None = None,
                privileged: bool = False, repeatability_tags: int = 0, perturbations: int = 6,
                workers: int | ExecutorOptions = 1, progress: bool = True) -> ScaleResults:
    """Label ``out``'s TAGs and fit the MAP at every size (module docstring)."""
    from domains.hooks.experiments.pipeline import RunFolder, agent_policy_path
    from domains.hooks.experiments.signal import (
        privileged_features,
        privileged_splits,
        repeatability,
    )

    out, src = Path(out), Path(agents_from)
    bad_budgets = [b for b in discard_budgets if not 0.0 <= b < 1.0]
    if bad_budgets:
        raise InvalidConfigError(f"discard budgets must lie in [0, 1), got {bad_budgets}")
    if repeatability_tags < 0 or (repeatability_tags and perturbations < 2):
        raise InvalidConfigError(f"repeatability needs tags >= 0 and perturbations >= 2, got {repeatability_tags} "
                                 f"and {perturbations}")
    config = RunConfig.load(src / "config.json")
    table = load_tags(out / "tags")
    if table.task != config.task:
        raise InvalidConfigError(f"{out / 'tags'} holds task {table.task}, the agents of {src} were trained on "
                                 f"{config.task}")
    bad = [p for p in policies if p not in config.label.policies]
    if bad:
        raise InvalidConfigError(f"policies {bad} are not among {src}'s ({list(config.label.policies)})")
    (out / "labels").mkdir(parents=True, exist_ok=True)
    conv_settings = _conv_settings(conv_max_steps) if conv else None
    entries: dict[str, ScalePolicy] = {}
    features = privileged_features(table) if privileged else None
    for p in policies:
        job = RolloutJob(tags_path=str(out / "tags"), task=table.task, policy=p,
                         slm_lift_height=config.label.slm_lift_height, max_actions=config.label.max_actions,
                         n_rollouts=1, seed=config.resolved_seeds.labels,
                         agent_path=agent_policy_path(RunFolder(src), config, p), gripper=config.gripper_items())
        deterministic = is_deterministic(make_policy(p, slm_lift_height=job.slm_lift_height, agent_path=job.agent_path))
        labels = label_policy(table, job, out / "labels" / f"{p}.npz", config.label.chunk_rows, workers=workers,
                              progress=progress)
        train, val, test = (split_labels(labels, s) for s in ("train", "validation", "test"))
        if features is not None:
            priv_train_all, priv_val, priv_test = privileged_splits(labels, features)
            priv_train = _nested_train(priv_train_all, sizes, seed)
        rows: list[ScaleSize] = []
        saved = {"test_rows": np.asarray(test.extras["row"]), "test_scenes": np.asarray(test.groups),
                 "test_Y": np.asarray(test.Y, dtype=np.float64)}
        for n, part in _nested_train(train, sizes, seed).items():
            train_scenes = int(np.unique(np.asarray(part.groups)).size)
            fits = fit_variants(part, val, config.map, config.resolved_seeds.map)
            if conv_settings is not None and train_scenes >= _CONV_MIN_SCENES:
                fits["cnn:pose+latent"] = _fit_conv(part, val, config, conv_settings)
            scores: dict[str, FittedScores] = {}
            for name, (pred, sel) in fits.items():
                Y_hat = pred.predict(variant_columns(name, test.X))
                scores[name] = FittedScores(heldout_metrics(np.asarray(test.Y), Y_hat), steps=sel["steps"])
                saved[_prediction_key(n, name)] = np.asarray(Y_hat, dtype=np.float64)
            if features is not None:
                for learner in config.map.learners:
                    pred, sel = fit_map(priv_train[n], priv_val, config.map, config.resolved_seeds.map, learner=learner)
                    name = "privileged" if learner == "mlp" else f"{learner}:privileged"
                    Y_hat = pred.predict(np.asarray(priv_test.X))
                    scores[name] = FittedScores(heldout_metrics(np.asarray(priv_test.Y), Y_hat), steps=sel["steps"])
                    saved[_prediction_key(n, name)] = np.asarray(Y_hat, dtype=np.float64)
            filters = None
            if deterministic:
                chosen, _loss = deployed_variant(fits)
                filters = ScaleFilters(deployed=chosen, cases=_filter_cases(
                    fits[chosen][0], test, val, intents, discard_budgets, config, seed))
            rows.append(ScaleSize(size=n, n_train=len(part), train_scenes=train_scenes, variants=scores,
                                  filters=filters))
        dest = out / "scale"
        dest.mkdir(parents=True, exist_ok=True)
        write_archive(dest / f"test-predictions-{p}.npz", {
            "format": PREDICTIONS_FORMAT, "format_version": 1, "policy": p, "task": table.task,
            "columns": [m.name for m in labels.measurements],
            "contents": "test_rows, test_scenes, test_Y (labels) and '<size>__<variant>' (predictions), row-aligned"},
            saved)
        rep = None
        if repeatability_tags:
            sha = labels.metadata.get("agent_sha256")
            rep = dataclasses.replace(
                repeatability(out, config, p, n_tags=repeatability_tags, k=perturbations, seed=seed,
                              workers=workers, progress=progress, agents_from=src, parts=dest / "repeatability"),
                agent_sha256=None if sha is None else str(sha), records_agent=True)
        entries[p] = ScalePolicy(n_validation=len(val), n_test=len(test),
                                 test_scenes=int(np.unique(np.asarray(test.groups)).size),
                                 success_rate_test=float(np.mean(test.column("success"))), sizes=tuple(rows),
                                 repeatability=rep)
    result = ScaleResults(task=table.task, tags=len(table), agents_from=src.name, seed=seed,
                          label_seed=config.resolved_seeds.labels, map_seed=config.resolved_seeds.map,
                          learners=tuple(config.map.learners), conv=conv, privileged=privileged, policies=entries,
                          conv_settings=None if conv_settings is None else {
                              k: list(v) if isinstance(v, tuple) else v for k, v in conv_settings.items()})
    dest = out / "scale"
    dest.mkdir(parents=True, exist_ok=True)
    write_json_atomic(dest / "scale.json", result.to_json())
    write_text_atomic(dest / "scale.md", format_scale(result))
    _plot(result, dest / "scale.png")
    return result


def _conv_settings(max_steps: int | None) -> dict[str, Any]:
    from domains.hooks.experiments.signal import CONV_SETTINGS

    if max_steps is not None and max_steps < 1:
        raise InvalidConfigError(f"conv_max_steps must be >= 1, got {max_steps}")
    return {**CONV_SETTINGS, **({} if max_steps is None else {"max_steps": int(max_steps)})}


def _fit_conv(train: AffordanceDataset, val: AffordanceDataset, config: RunConfig,
              settings: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    """The CNN-encoder MAP on ``train`` (:func:`~domains.hooks.experiments.signal.fit_conv`) and
    its validation loss, in :func:`fit_map`'s selection format."""
    from domains.hooks.experiments.signal import fit_conv

    pred = fit_conv(train, config.resolved_seeds.map, settings)
    loss = KindLoss.fitted_to(train)(val, pred.predict(np.asarray(val.X)))  # the map stage's loss
    return pred, {"steps": int(pred.best_step_), "val_loss": {int(pred.best_step_): loss}, "learner": "cnn"}


def _prediction_key(size: int, variant: str) -> str:
    """The archive name of one model's test predictions (:data:`PREDICTIONS_FORMAT`)."""
    return f"{size}__{variant.replace(':', '_').replace('+', '_')}"


def format_scale(result: ScaleResults) -> str:
    """Markdown: per policy, test-scene success AUC of each variant at each train size."""
    names = result.variants()
    lines = [f"# MAP test-scene success AUC vs training TAGs (task {result.task}, {result.tags} TAGs; "
             f"agents of `{result.agents_from}`)\n"]
    for p, e in result.policies.items():
        lines += [f"\n**{p}** ({e.n_test} test TAGs on {e.test_scenes} scenes, success rate "
                  f"{e.success_rate_test:.2f}; {e.n_validation} validation TAGs)\n",
                  "| train TAGs | train scenes | " + " | ".join(names) + " |",
                  "|---|---|" + "---|" * len(names)]
        for row in e.sizes:
            cells = ["-" if (a := row.auc(n)) is None else f"{a:.3f}" for n in names]
            lines.append(f"| {row.n_train} | {row.train_scenes} | " + " | ".join(cells) + " |")
        rep = e.repeatability
        if rep is not None:
            auc = "-" if rep.repeatability_auc is None else f"{rep.repeatability_auc:.3f}"
            lines.append(f"\nRepeatability ceiling ({rep.n_tags} held-out TAGs, {rep.k} rollouts each with the "
                         f"grasp perturbed by {rep.sigma_position_m:g} m / {rep.sigma_rotation_rad:g} rad): "
                         f"outcomes flip on {100 * rep.flip_fraction:.1f} % of TAGs; leave-one-out AUC {auc}")
        filtered = [(r, r.filters) for r in e.sizes if r.filters is not None]
        if filtered:
            cases = list(filtered[0][1].cases)
            lines += [f"\n{p} on the test TAGs (labels = outcomes: a deterministic policy), filtered by the "
                      "deployable MAP of each size: success % [95 % CI] (accepted / test TAGs)\n",
                      "| train TAGs | deployed | " + " | ".join(cases) + " |", "|---|---|" + "---|" * len(cases)]
            for r, filters in filtered:
                cells = []
                for k in cases:
                    c = filters.cases[k].figures
                    lo, hi = c.success_ci.lo, c.success_ci.hi
                    cells.append("-" if c.success_pct is None or lo is None or hi is None else
                                 f"{c.success_pct:.1f} [{lo:.1f}, {hi:.1f}] ({c.executed} / {c.drawn})")
                lines.append(f"| {r.n_train} | {filters.deployed} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plot(result: ScaleResults, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    policies = list(result.policies)
    fig, axes = plt.subplots(1, len(policies), figsize=(5.0 * len(policies), 4.0), dpi=110, squeeze=False)
    for ax, p in zip(axes[0], policies, strict=True):
        rows = result.policies[p].sizes
        for name in result.variants():
            points = [(r.n_train, a) for r in rows if (a := r.auc(name)) is not None]
            ax.plot([x for x, _ in points], [y for _, y in points], "o-", ms=3, label=name)
        ax.set_xscale("log")
        sizes = [r.n_train for r in rows]
        ax.set_xticks(sizes, [f"{n:,}" for n in sizes], minor=False, rotation=45, fontsize=8)
        ax.set_xticks([], minor=True)
        ax.set_ylim(0.4, 1.0)
        ax.set_xlabel("train TAGs")
        ax.set_ylabel("test-scene success AUC")
        ax.set_title(f"{result.task}, {p}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
