"""Ceilings on what a MAP can predict (``gam study signal``): repeatability and simulator truth.

Two bounds on the success AUC of any affordance model of a policy on a run's TAGs:

* **Repeatability** (aleatoric noise). Each of ``n_tags`` TAGs of the held-out scenes
  (validation + test, drawn with ``SeedSequence([seed, 0])``) is rolled out ``k`` more times
  from its recorded post-grasp state with the grasp perturbed: the grasped hook's free joint
  moved by N(0, ``sigma_position``^2) per axis (m) and turned by a rotation vector with
  N(0, ``sigma_rotation``^2) components (rad), rollout j of row r drawn from
  ``SeedSequence([seed, 1, r, j])`` (its rollout stream from ``SeedSequence([seed, 2, j])``,
  for a stochastic policy). Reported:
  the fraction of TAGs whose k + 1 outcomes (the label's own rollout included, for a policy
  labelled once) disagree on success, the mean per-TAG success variance, and the
  **repeatability AUC**: for every rollout j, the AUC of the mean of the other k outcomes of
  the TAG against outcome j, averaged over j. A model that knew each TAG's success probability
  exactly would rank as well as that mean does with infinitely many rollouts; with k of them the
  estimate is noisy, so the figure is a conservative (low) estimate of the ceiling.
* **A CNN encoder** of the height-map part of the MAP input (:data:`CONV_SETTINGS`,
  :func:`conv_variant`), scored beside the run's MLP and boosting variants.
* **Privileged MAP** (what the simulator knows): the MAP input's pose columns plus every hook's
  keypoints and quaternion in the gripper tip's frame (the grasped hook first, the others by
  their distance to the tip), read from the recorded post-grasp state; fitted and chosen exactly
  as the map stage does (:func:`~domains.hooks.experiments.map_training.fit_map`, train scenes,
  length by validation loss) with each learner of ``MapSection.learners``; scored on the test
  scenes beside the run's own MAP variants. An encoder of the depth image can at best recover
  this state, so this bounds any deployable input from above (up to what the learner can fit).

Writes ``<run>/signal/signal.json`` (:class:`~domains.hooks.experiments.results.SignalResults`)
and ``signal.md``. The perturbed rollouts are kept in the core's chunk store
(:class:`affordance.store.ChunkStore`, :func:`repeatability_store`) in
``<run>/signal/repeatability/<policy>/``, one chunk per replicate j and ``label.chunk_rows``
rows, keyed by what decides their outcomes: the TAG dataset's identity, the rollout settings
(policy, SLM lift, action budget, task, gripper), the agent's weights (SHA-256), the sigmas and
the seed, and per chunk its replicate, rows and a digest of their start states. A killed study
resumes by chunk, a study run again rolls out nothing, a damaged chunk is rolled out again
(with a :class:`~affordance.store.DamagedChunkWarning`), and a changed sigma or seed rolls out
anew (another key; the chunks of other settings are pruned). ``k`` is not in the key: replicate
j's outcomes do not depend on how many replicates there are, so a larger ``k`` rolls out only
the new replicates.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from affordance import AffordanceDataset
from affordance.atomic import write_json_atomic, write_text_atomic
from affordance.execution import ExecutorOptions, executor_for, imap
from affordance.store import ChunkStore
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig
from domains.hooks.experiments.labels import (
    ChunkResult,
    RolloutJob,
    RolloutTask,
    TAGTable,
    load_tags,
    rollout_chunk,
)
from domains.hooks.experiments.map_training import fit_map, heldout_metrics, split_labels
from domains.hooks.experiments.measurements import MEASUREMENT_INDEX
from domains.hooks.experiments.results import (
    ConvVariant,
    FittedScores,
    PrivilegedCeiling,
    Repeatability,
    SignalPolicy,
    SignalResults,
    VariantAUC,
    load_map_metrics,
)
from domains.hooks.grasping.protocol import POSE_DIM
from domains.hooks.grasping.split import SPLITS

__all__ = ["Repeatability", "format_signal", "perturb_grasp", "privileged_features", "privileged_splits",
           "repeatability", "repeatability_store", "study_signal"]


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamilton product a b of (w, x, y, z) quaternions (MuJoCo's ``mju_mulQuat``)."""
    import mujoco

    out = np.empty(4)
    mujoco.mju_mulQuat(out, np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return out


def perturb_grasp(scene: Any, state: np.ndarray, hook: int, rng: np.random.Generator,
                  sigma_position: float, sigma_rotation: float) -> np.ndarray:
    """``state`` (a :meth:`HookScene.get_state` vector) with hook ``hook``'s free joint moved by
    N(0, sigma_position^2) per axis and turned by exp(N(0, sigma_rotation^2 I)) (world frame)."""
    import mujoco

    if sigma_position == 0.0 and sigma_rotation == 0.0:
        return np.array(state, dtype=np.float64)  # exactly the recorded state
    data = mujoco.MjData(scene.model)
    mujoco.mj_setState(scene.model, data, np.asarray(state, dtype=np.float64), scene.STATE_SPEC)
    adr = int(scene.hook_qpos_adr[hook])
    data.qpos[adr:adr + 3] += rng.normal(0.0, sigma_position, 3)
    v = rng.normal(0.0, sigma_rotation, 3)
    angle = float(np.linalg.norm(v))
    dq = np.r_[1.0, 0.0, 0.0, 0.0] if angle == 0.0 else np.r_[np.cos(angle / 2), np.sin(angle / 2) * v / angle]
    q = _quat_mul(dq, data.qpos[adr + 3:adr + 7].copy())
    data.qpos[adr + 3:adr + 7] = q / np.linalg.norm(q)
    out = np.empty_like(np.asarray(state, dtype=np.float64))
    mujoco.mj_getState(scene.model, data, out, scene.STATE_SPEC)
    return out


@dataclasses.dataclass(frozen=True)
class _PerturbedTask:
    """Rollouts from perturbed TAG states: item (job, rows, replicate, sigmas, seed)."""

    base: RolloutTask

    def setup(self) -> Any:
        return self.base.setup()

    def run(self, state: tuple[Any, TAGTable], item: tuple[RolloutJob, np.ndarray, int, tuple[float, float], int]
            ) -> ChunkResult:
        job, rows, j, (sp, sr), seed = item
        sim, table = state
        states = table.states.copy()
        for r in rows:
            rng = np.random.default_rng(np.random.SeedSequence([seed, 1, int(r), j]))
            states[r] = perturb_grasp(sim.env.scene, table.states[r], int(table.hooks[r]), rng, sp, sr)
        return rollout_chunk(dataclasses.replace(job, seed=int(np.random.SeedSequence([seed, 2, j]).generate_state(1)[0])),
                             rows, (sim, dataclasses.replace(table, states=states)))


def _auc(y: np.ndarray, s: np.ndarray) -> float | None:
    from sklearn.metrics import roc_auc_score

    y = np.asarray(y) >= 0.5
    return None if y.all() or not y.any() else float(roc_auc_score(y, s))


def repeatability_store(table: TAGTable, job: RolloutJob, sigma_position: float, sigma_rotation: float, seed: int,
                       root: Path) -> ChunkStore:
    """The chunk store of :func:`repeatability`'s perturbed outcomes of ``job`` in ``root``
    (module docstring): keyed by the TAG dataset's identity, the rollout settings, the agent's
    weights, the sigmas and the seed."""
    from domains.hooks.experiments.labels import _agent_digest, _settings_key, tags_identity

    return ChunkStore(root, {"what": "repeatability: one rollout per TAG row from the grasp perturbed; "
                                     "[success, drop, ngom]", "tags": tags_identity(table.path),
                             **_settings_key(job, table.task, _agent_digest(job)),
                             "sigma_position_m": float(sigma_position), "sigma_rotation_rad": float(sigma_rotation),
                             "perturbation_seed": int(seed)})


def repeatability(folder: Path, config: RunConfig, policy: str, *, n_tags: int = 200, k: int = 6,
                  sigma_position: float = 1e-4, sigma_rotation: float = 1e-3, seed: int = 0,
                  workers: int | ExecutorOptions = 1, progress: bool = True,
                  agents_from: Path | None = None, parts: Path | None = None) -> Repeatability:
    """The repeatability ceiling of ``policy`` on run folder ``folder`` (module docstring): its
    TAGs and labels; the agent of ``config`` from ``agents_from`` (default ``folder``). The
    perturbed outcomes are kept by chunk in ``parts/<policy>/`` (default
    ``folder/signal/repeatability``; :func:`repeatability_store`); only the chunks not finished
    there under this key are rolled out, and the folder keeps only this key's chunks."""
    from domains.hooks.experiments.evaluation import _chunk_identity
    from domains.hooks.experiments.pipeline import RunFolder, agent_policy_path

    if k < 2:
        raise InvalidConfigError(f"repeatability needs k >= 2 perturbed rollouts per TAG, got {k}")
    table = load_tags(folder / "tags")
    held = np.concatenate([table.rows_of("validation"), table.rows_of("test")])
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0]))
    rows = np.sort(rng.choice(held, size=min(n_tags, held.size), replace=False))
    job = RolloutJob(tags_path=str(folder / "tags"), task=config.task, policy=policy,
                     slm_lift_height=config.label.slm_lift_height, max_actions=config.label.max_actions,
                     n_rollouts=1, seed=0,
                     agent_path=agent_policy_path(RunFolder(agents_from or folder), config, policy),
                     gripper=config.gripper_items())
    store = repeatability_store(table, job, sigma_position, sigma_rotation, seed,
                                (parts or folder / "signal" / "repeatability") / policy)
    step = config.label.chunk_rows
    chunks = [(j, rows[i:i + step]) for j in range(k) for i in range(0, rows.size, step)]
    ids = [{**_chunk_identity(table, r), "replicate": j} for j, r in chunks]
    todo = [c for c in range(len(chunks)) if store.get(ids[c]) is None]  # a damaged chunk warns and is redone
    items = [(job, chunks[c][1], chunks[c][0], (sigma_position, sigma_rotation), seed) for c in todo]
    if items:
        for idx, (r, Yc, _s, _f) in imap(_PerturbedTask(RolloutTask.of(job)), items, executor_for(workers),
                                          weight=lambda it: len(it[1]), progress=progress, unit="rollout",
                                          desc=f"repeatability {policy} ({len(todo)}/{len(chunks)} chunks)"):
            store.put(ids[todo[idx]], {"row": np.asarray(r, np.int64), "outcomes": np.asarray(Yc, np.float64)})
    store.retain(ids)  # the chunks of other settings go
    Y = np.zeros((rows.size, k, 3))
    for j in range(k):
        got = store.aligned([ids[c] for c in range(len(chunks)) if chunks[c][0] == j])
        if not np.array_equal(got["row"], rows):
            raise InvalidConfigError(f"the repeatability chunks in {str(store.root)!r} do not cover the rows drawn")
        Y[:, j] = got["outcomes"]
    labels = AffordanceDataset.load(folder / "labels" / f"{policy}.npz")
    lab = {int(r): i for i, r in enumerate(labels.extras["row"])}
    success = MEASUREMENT_INDEX["success"]
    y0 = np.asarray(labels.Y)[[lab[int(r)] for r in rows], success]  # (n,) the label's success rate
    s = Y[:, :, success]  # (n, k)
    loo = [(_auc(s[:, j], (s.sum(axis=1) - s[:, j]) / (k - 1))) for j in range(k)]
    loo_ok = [a for a in loo if a is not None]
    once = config.label.rollouts[policy] == 1
    all_outcomes = np.column_stack([s, y0]) if once else s
    return Repeatability(
        policy=policy, n_tags=int(rows.size), k=k, sigma_position_m=sigma_position, sigma_rotation_rad=sigma_rotation,
        seed=seed, rows=tuple(rows.tolist()), success_rate_perturbed=float(s.mean()),
        success_rate_label=float(y0.mean()),
        flip_fraction=float(np.mean(all_outcomes.min(axis=1) != all_outcomes.max(axis=1))),
        label_agreement=float(np.mean((s >= 0.5) == (y0[:, None] >= 0.5))),
        mean_tag_variance=float(np.mean(s.var(axis=1, ddof=1))),
        repeatability_auc=None if not loo_ok else float(np.mean(loo_ok)),
        repeatability_auc_vs_label=_auc(y0, s.mean(axis=1)),
        perturbed_success=tuple(tuple(r) for r in s.tolist()))


def privileged_features(table: TAGTable, rows: np.ndarray | None = None) -> np.ndarray:
    """Simulator truth of each TAG row: every hook's keypoints (k, 3) and quaternion (4) in the
    gripper tip's frame, the grasped hook first and the others by distance to the tip: (n, F)."""
    from domains.hooks.rl.env import HookDisentangleEnv
    from domains.hooks.sim.scene import quat_to_mat

    env = HookDisentangleEnv(task=table.task)
    scene, gripper = env.scene, env.gripper
    rows = np.arange(len(table)) if rows is None else np.asarray(rows)
    out = []
    for r in rows:
        scene.set_state(table.states[r])
        tip, tq = gripper.tip_pose()
        R = quat_to_mat(tq)  # world_from_tip
        kp = (scene.keypoints() - tip) @ R  # (n, k, 3) in the tip frame: R^T (p - tip)
        inv = np.r_[tq[0], -tq[1:]]
        quats = np.array([_quat_mul(inv, q) for q in scene.hook_quaternions()])
        quats *= np.where(quats[:, :1] < 0, -1.0, 1.0)  # q ~ -q: w >= 0
        h = int(table.hooks[r])
        others = [i for i in np.argsort(np.linalg.norm(scene.hook_positions() - tip, axis=1)) if i != h]
        order = [h, *others]
        out.append(np.concatenate([kp[order].reshape(-1), quats[order].reshape(-1)]))
    env.close()
    return np.asarray(out, dtype=np.float64)


def privileged_splits(labels: AffordanceDataset, features: np.ndarray
                      ) -> tuple[AffordanceDataset, AffordanceDataset, AffordanceDataset]:
    """Train / validation / test of ``labels`` with the MAP input replaced by the pose and the
    privileged ``features`` of each label's TAG row (:func:`privileged_features`)."""
    rows = np.asarray(labels.extras["row"])
    X = np.concatenate([np.asarray(labels.X[:, :POSE_DIM]), features[rows]], axis=1)
    ds = AffordanceDataset(X, labels.Y, labels.measurements, groups=labels.groups, metadata=labels.metadata,
                           extras=labels.extras)
    train, val, test = (split_labels(ds, s) for s in SPLITS)
    return train, val, test


def privileged_ceiling(folder: Path, config: RunConfig, policy: str, features: np.ndarray) -> PrivilegedCeiling:
    """The privileged MAP of ``policy``: pose + ``features`` (rows of the TAG table), each learner."""
    labels = AffordanceDataset.load(folder / "labels" / f"{policy}.npz")
    train, val, test = privileged_splits(labels, features)
    learners = {}
    for learner in config.map.learners:
        pred, selection = fit_map(train, val, config.map, config.resolved_seeds.map, learner=learner)
        learners[learner] = FittedScores(heldout_metrics(np.asarray(test.Y), pred.predict(np.asarray(test.X))),
                                         steps=selection["steps"])
    return PrivilegedCeiling(n_features=int(np.asarray(test.X).shape[1]), learners=learners)


CONV_SETTINGS: dict[str, Any] = {"image_shape": (16, 16), "channels": (8, 16), "hidden_sizes": (64,),
                                 "max_steps": 1500, "batch_size": 128, "eval_every": 50, "patience": 8,
                                 "weight_decay": 1e-4, "validation_fraction": 0.25, "n_threads": 1}
"""The CNN encoder variant of the study (:class:`affordance.ConvAffordancePredictor` on the
MAP input). The image is every column after the pose: one 16 x 16 grasp-aligned height map,
or (local, context) as two channels of 16 x 16 (:func:`conv_image_shape`)."""


def conv_image_shape(n_columns: int, map_shape: Sequence[int]) -> tuple[int, ...]:
    """The CNN's image shape for MAP inputs of ``n_columns``: the columns after the pose are
    ``C`` maps of ``map_shape`` (H, W), one channel each. A count that is no multiple of H W
    (maps of different sizes) is an :class:`InvalidConfigError`."""
    h, w = (int(x) for x in map_shape)
    n_image = int(n_columns) - POSE_DIM
    if n_image <= 0 or n_image % (h * w):
        raise InvalidConfigError(f"the {n_image} feature columns are not whole {h} x {w} maps: the CNN "
                                 "variant needs every height map of the same size")
    return (h, w) if n_image == h * w else (n_image // (h * w), h, w)


def fit_conv(train: AffordanceDataset, seed: int, settings: Mapping[str, Any] = CONV_SETTINGS) -> Any:
    """The CNN-encoder MAP fitted on ``train`` with the core's early stopping on a quarter of its
    scenes (grouped by scene), under ``settings`` (:data:`CONV_SETTINGS` or a variant of it; its
    ``image_shape`` is one map's, stacked into channels by :func:`conv_image_shape`)."""
    from affordance import ConvAffordancePredictor

    X = np.asarray(train.X)
    params = {**settings, "image_shape": conv_image_shape(X.shape[1], settings["image_shape"][-2:])}
    return ConvAffordancePredictor(train.measurements, random_state=seed, **params).fit(
        X, np.asarray(train.Y), groups=np.asarray(train.groups))


def conv_variant(folder: Path, config: RunConfig, policy: str) -> ConvVariant:
    """The CNN-encoder MAP of ``policy``: fitted on the train scenes with the core's early
    stopping on a quarter of them (grouped by scene; the MLP's length grid would cost four CNN
    fits), scored on the validation and test scenes like the map stage's variants."""
    labels = AffordanceDataset.load(folder / "labels" / f"{policy}.npz")
    train, val, test = (split_labels(labels, s) for s in SPLITS)
    pred = fit_conv(train, config.resolved_seeds.map)
    return ConvVariant(test=heldout_metrics(np.asarray(test.Y), pred.predict(np.asarray(test.X))),
                       validation=heldout_metrics(np.asarray(val.Y), pred.predict(np.asarray(val.X))),
                       best_step=int(pred.best_step_),
                       settings={k: list(v) if isinstance(v, tuple) else v for k, v in CONV_SETTINGS.items()})


def study_signal(run: str | Path, *, policies: Sequence[str] | None = None, n_tags: int = 200, k: int = 6,
                 sigma_position: float = 1e-4, sigma_rotation: float = 1e-3, seed: int = 0,
                 workers: int | ExecutorOptions = 1, progress: bool = True) -> SignalResults:
    """Both ceilings for every policy of ``policies`` (default: the run's labelled policies) on
    run folder ``run``, beside the run's MAP variants (``maps/metrics.json``); writes
    ``run/signal/signal.json`` and ``signal.md`` (the repeatability rollouts resume by chunk
    from ``run/signal/repeatability/``, module docstring)."""
    folder = Path(run)
    config = RunConfig.load(folder / "config.json")
    metrics = load_map_metrics(folder / "maps" / "metrics.json")
    policies = list(policies or config.label.policies)
    bad = [p for p in policies if p not in config.label.policies]
    if bad:
        raise InvalidConfigError(f"policies {bad} were not labelled in {folder} (it has {list(config.label.policies)})")
    table = load_tags(folder / "tags")
    features = privileged_features(table)
    out = folder / "signal"
    entries: dict[str, SignalPolicy] = {}
    for p in policies:
        variants = {name: VariantAUC(success_auc=v.test.success_auc, validation_auc=v.validation.success_auc)
                    for name, v in {"constant": metrics[p].constant, **metrics[p].variants}.items()}
        conv = conv_variant(folder, config, p)
        variants["conv:pose+latent"] = VariantAUC(success_auc=conv.test.success_auc,
                                                  validation_auc=conv.validation.success_auc)
        entries[p] = SignalPolicy(
            n_test=metrics[p].n_test, deployed=metrics[p].deployed.variant, variants=variants, conv=conv,
            privileged=privileged_ceiling(folder, config, p, features),
            repeatability=repeatability(folder, config, p, n_tags=n_tags, k=k, sigma_position=sigma_position,
                                        sigma_rotation=sigma_rotation, seed=seed, workers=workers,
                                        progress=progress, parts=out / "repeatability"))
    result = SignalResults(run=folder.name, task=config.task, policies=entries)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "signal.json", result.to_json())
    write_text_atomic(out / "signal.md", format_signal(result))
    return result


def format_signal(result: SignalResults) -> str:
    """Markdown: per policy, the test-scene success AUC of each MAP variant beside both ceilings."""
    def f(x: float | None) -> str:
        return "-" if x is None else f"{x:.3f}"

    names: list[str] = []
    for e in result.policies.values():
        names += [n for n in e.variants if n not in names and n != "constant"]
    first = ["pose", "gb:pose", "pose+latent", "gb:pose+latent", "conv:pose+latent"]
    names.sort(key=lambda n: (first.index(n) if n in first else len(first), n))
    lines = [f"# Affordance signal on `{result.run}` (task {result.task})\n",
             "Test-scene success AUC against the labels (rate >= 0.5) of each MAP variant, beside the "
             "privileged MAP (pose + every hook's keypoints and quaternion in the tip frame) and the "
             "repeatability estimate (perturbed rollouts of held-out TAGs; a low estimate of the ceiling).\n",
             "| policy | test TAGs | " + " | ".join(names) + " | privileged mlp | privileged gb | "
             "repeatability AUC | outcome flips | label agreement |",
             "|---|---|" + "---|" * (len(names) + 5)]
    for p, e in result.policies.items():
        rep, priv = e.repeatability, e.privileged
        aucs = [None if n not in e.variants else e.variants[n].success_auc for n in names]
        lines.append(f"| {p} | {e.n_test} | " + " | ".join(f(a) for a in aucs)
                     + f" | {f(priv.auc('mlp'))} | {f(priv.auc('gb'))}"
                     f" | {f(rep.repeatability_auc)} | {rep.flip_fraction:.1%} | {rep.label_agreement:.1%} |")
    p0 = next(iter(result.policies.values())).repeatability
    lines.append(f"\nRepeatability: {p0.n_tags} held-out TAGs x {p0.k} rollouts with the grasped hook "
                 f"moved by N(0, ({p0.sigma_position_m:g} m)^2) per axis and turned by "
                 f"N(0, ({p0.sigma_rotation_rad:g} rad)^2) per axis; 'outcome flips' is the fraction of "
                 "TAGs whose outcomes disagree on success.\n")
    return "\n".join(lines)
