"""``gam study scale``: labels of another TAG set by a run's agents, MAPs on nested train sets."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.data_scale import study_scale
from domains.hooks.experiments.measurements import MEASUREMENT_INDEX
from tests.hooks.tiny_run import tiny_run


@pytest.mark.slow
def test_scale_study_relabels_with_the_runs_agents_and_nests_the_train_sets(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import domains.hooks.experiments.data_scale as data_scale

    monkeypatch.setattr(data_scale, "_CONV_MIN_SCENES", 2)  # the tiny run has 2 train scenes
    _root, summary = tiny_run()
    out = tmp_path / "scale"
    shutil.copytree(summary.folder.tags, out / "tags")
    res = study_scale(out, summary.folder.root, policies=("SLM", "CM"), sizes=(1, 5, 10_000), conv=True,
                      conv_max_steps=20, privileged=True, progress=False)
    for p in ("SLM", "CM"):  # the same TAGs, seed and agent: the run's own labels, rollout for rollout
        np.testing.assert_array_equal(AffordanceDataset.load(out / "labels" / f"{p}.npz").Y,
                                      AffordanceDataset.load(summary.folder.label_file(p)).Y)
        sizes = res["policies"][p]["sizes"]
        assert [r["size"] for r in sizes] == [1, 5]  # 10,000 train TAGs do not exist: left out
        assert sizes[0]["n_train"] <= sizes[1]["n_train"] and sizes[0]["n_train"] >= 1
        assert sizes[0]["train_scenes"] == 1 and sizes[1]["train_scenes"] == 2
        assert {"pose", "pose+latent", "gb:pose", "gb:pose+latent", "privileged", "gb:privileged"} <= set(sizes[0])
        assert "cnn:pose+latent" not in sizes[0]  # one scene: no grouped hold-out for its early stopping
        assert sizes[1]["cnn:pose+latent"]["steps"] <= 20  # the CNN's step limit was honoured
        f = sizes[1]["filters"]  # deterministic policies: the test labels are the outcomes
        test = AffordanceDataset.load(out / "labels" / f"{p}.npz")
        test = test.subset(test.extras["split"] == 2)
        assert f["unfiltered"]["executed"] == len(test)
        assert f["unfiltered"]["successes"] == round(float(test.column("success").sum()))
        assert f["I:0.8"]["executed"] + f["I:0.8"]["discarded"] == len(test)
        budget = f["I@discard<=0.3"]  # the threshold comes from the validation scenes' predictions
        assert budget["validation_discarded_pct"] <= 30.0
        if budget["success_pct"] is not None:  # one test scene: every scene resample is that scene
            assert budget["success_scene_ci"] == pytest.approx([budget["success_pct"]] * 2)
    checked = 0
    for p in ("SLM", "CM"):  # every AUC can be recomputed from the saved predictions, with numpy alone
        with np.load(out / "scale" / f"test-predictions-{p}.npz") as z:
            y = z["test_Y"][:, MEASUREMENT_INDEX["success"]] >= 0.5
            for row in res["policies"][p]["sizes"]:
                for name in ("gb:pose+latent", "gb:privileged"):
                    s = z[f"{row['size']}__{name.replace(':', '_').replace('+', '_')}"][:, MEASUREMENT_INDEX["success"]]
                    auc = row[name]["success_auc"]
                    if auc is None:
                        assert y.all() or not y.any()
                        continue
                    pos, neg = s[y], s[~y]
                    mann_whitney = (np.mean(pos[:, None] > neg[None, :]) + 0.5 * np.mean(pos[:, None] == neg[None, :]))
                    assert mann_whitney == pytest.approx(auc)
                    checked += 1
    assert checked >= 2  # the tiny run's CM test labels hold both outcomes
    saved = json.loads((out / "scale" / "scale.json").read_text())
    assert saved["agents_from"] == summary.folder.root.name
    assert saved["conv_settings"]["max_steps"] == 20 and saved["privileged"] is True
    assert (out / "scale" / "scale.png").read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(InvalidConfigError, match=r"discard budgets must lie in \[0, 1\)"):
        study_scale(out, summary.folder.root, discard_budgets=(1.5,), progress=False)
    with pytest.raises(InvalidConfigError, match="not among"):
        study_scale(out, summary.folder.root, policies=("XX",), progress=False)


def test_privileged_splits_keep_the_pose_and_append_each_rows_features() -> None:
    from domains.hooks.experiments.map_training import split_labels
    from domains.hooks.experiments.signal import privileged_splits

    _root, summary = tiny_run()
    labels = AffordanceDataset.load(summary.folder.label_file("SLM"))
    rows = np.asarray(labels.extras["row"])
    features = np.arange(int(rows.max()) + 1, dtype=float)[:, None] * np.array([[1.0, -1.0]])  # row-identifying
    for part, plain in zip(privileged_splits(labels, features), (split_labels(labels, s)
                                                                 for s in ("train", "validation", "test")), strict=True):
        X = np.asarray(part.X)
        assert X.shape[1] == 12 + 2
        np.testing.assert_array_equal(X[:, :12], np.asarray(plain.X)[:, :12])
        np.testing.assert_array_equal(X[:, 12], np.asarray(plain.extras["row"], dtype=float))
        np.testing.assert_array_equal(part.Y, plain.Y)


@pytest.mark.slow
def test_scale_study_measures_the_repeatability_ceiling_and_reuses_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import domains.hooks.experiments.signal as signal

    _root, summary = tiny_run()
    out = tmp_path / "scale"
    shutil.copytree(summary.folder.tags, out / "tags")
    res = study_scale(out, summary.folder.root, policies=("SLM",), sizes=(5,), repeatability_tags=3,
                      perturbations=2, progress=False)
    rep = res["policies"]["SLM"]["repeatability"]
    assert rep["n_tags"] == 3 and rep["k"] == 2 and len(rep["perturbed_success"]) == 3
    labels = AffordanceDataset.load(out / "labels" / "SLM.npz")
    held = labels.extras["split"] >= 1  # the TAGs come from the validation and test scenes
    assert set(rep["rows"]) <= set(labels.extras["row"][held].tolist())
    rows = {int(r): i for i, r in enumerate(labels.extras["row"])}
    assert rep["success_rate_label"] == pytest.approx(float(np.mean([labels.column("success")[rows[r]] for r in rep["rows"]])))
    assert rep["agent_sha256"] is None  # SLM has no weights
    from domains.hooks.experiments.signal import Repeatability

    assert Repeatability.from_json(rep).records_agent and Repeatability.from_json(rep).to_json() == rep
    assert "Repeatability ceiling (3 held-out TAGs, 2 rollouts" in (out / "scale" / "scale.md").read_text()

    def no_rollouts(*args: object, **kwargs: object) -> None:
        raise AssertionError("the earlier repeatability rollouts should have been reused")

    monkeypatch.setattr(signal, "repeatability", no_rollouts)
    again = study_scale(out, summary.folder.root, policies=("SLM",), sizes=(5,), repeatability_tags=3,
                        perturbations=2, progress=False)
    assert again["policies"]["SLM"]["repeatability"] == rep
    with pytest.raises(AssertionError, match="reused"):  # other settings: rolled out again
        study_scale(out, summary.folder.root, policies=("SLM",), sizes=(5,), repeatability_tags=3,
                    perturbations=3, progress=False)
    with pytest.raises(InvalidConfigError, match="perturbations >= 2"):
        study_scale(out, summary.folder.root, policies=("SLM",), repeatability_tags=3, perturbations=1,
                    progress=False)
