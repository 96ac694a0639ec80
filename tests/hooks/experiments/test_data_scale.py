"""``gam study scale``: labels of another TAG set by a run's agents, MAPs on nested train sets."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.data_scale import format_scale, study_scale
from domains.hooks.experiments.measurements import MEASUREMENT_INDEX
from domains.hooks.experiments.results import Interval, ScaleResults
from tests.hooks.tiny_run import tiny_run

DATA = Path(__file__).resolve().parents[1] / "data"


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
        sizes = res.policies[p].sizes
        assert [r.size for r in sizes] == [1, 5]  # 10,000 train TAGs do not exist: left out
        assert sizes[0].n_train <= sizes[1].n_train and sizes[0].n_train >= 1
        assert sizes[0].train_scenes == 1 and sizes[1].train_scenes == 2
        assert {"pose", "pose+latent", "gb:pose", "gb:pose+latent", "privileged", "gb:privileged"} <= set(
            sizes[0].variants)
        assert "cnn:pose+latent" not in sizes[0].variants  # one scene: no grouped hold-out for its early stopping
        assert sizes[1].variants["cnn:pose+latent"].steps <= 20  # the CNN's step limit was honoured
        filters = sizes[1].filters  # deterministic policies: the test labels are the outcomes
        assert filters is not None
        f = filters.cases
        test = AffordanceDataset.load(out / "labels" / f"{p}.npz")
        test = test.subset(test.extras["split"] == 2)
        assert f["unfiltered"].figures.executed == len(test)
        assert f["unfiltered"].figures.successes == round(float(test.column("success").sum()))
        assert f["I:0.8"].figures.executed + f["I:0.8"].figures.discarded == len(test)
        budget = f["I@discard<=0.3"]  # the threshold comes from the validation scenes' predictions
        assert budget.validation_discarded_pct is not None and budget.validation_discarded_pct <= 30.0
        if budget.figures.success_pct is not None:  # one test scene: every scene resample is that scene
            assert budget.success_scene_ci == Interval(pytest.approx(budget.figures.success_pct),
                                                       pytest.approx(budget.figures.success_pct))
    checked = 0
    for p in ("SLM", "CM"):  # every AUC can be recomputed from the saved predictions, with numpy alone
        with np.load(out / "scale" / f"test-predictions-{p}.npz") as z:
            y = z["test_Y"][:, MEASUREMENT_INDEX["success"]] >= 0.5
            for row in res.policies[p].sizes:
                for name in ("gb:pose+latent", "gb:privileged"):
                    s = z[f"{row.size}__{name.replace(':', '_').replace('+', '_')}"][:, MEASUREMENT_INDEX["success"]]
                    auc = row.auc(name)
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
    assert ScaleResults.load(out / "scale" / "scale.json") == res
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
def test_scale_study_measures_the_repeatability_ceiling_and_resumes_it_by_chunk(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import domains.hooks.experiments.signal as signal
    from domains.hooks.experiments.labels import rollout_chunk

    calls = []

    def counted(*args: object, **kwargs: object) -> object:  # every perturbed rollout goes through it
        calls.append(1)
        return rollout_chunk(*args, **kwargs)

    monkeypatch.setattr(signal, "rollout_chunk", counted)
    _root, summary = tiny_run()
    out = tmp_path / "scale"
    shutil.copytree(summary.folder.tags, out / "tags")
    res = study_scale(out, summary.folder.root, policies=("SLM",), sizes=(5,), repeatability_tags=3,
                      perturbations=2, progress=False)
    assert len(calls) == 2  # 3 TAGs in one chunk of rows x 2 replicates
    rep = res.policies["SLM"].repeatability
    assert rep is not None and rep.n_tags == 3 and rep.k == 2 and len(rep.perturbed_success) == 3
    labels = AffordanceDataset.load(out / "labels" / "SLM.npz")
    held = labels.extras["split"] >= 1  # the TAGs come from the validation and test scenes
    assert set(rep.rows) <= set(labels.extras["row"][held].tolist())
    rows = {int(r): i for i, r in enumerate(labels.extras["row"])}
    assert rep.success_rate_label == pytest.approx(float(np.mean([labels.column("success")[rows[r]] for r in rep.rows])))
    assert rep.records_agent and rep.agent_sha256 is None  # SLM has no weights
    assert json.loads((out / "scale" / "scale.json").read_text())["policies"]["SLM"]["repeatability"] == rep.to_json()
    assert "Repeatability ceiling (3 held-out TAGs, 2 rollouts" in (out / "scale" / "scale.md").read_text()
    assert len(list((out / "scale" / "repeatability" / "SLM").glob("part-*.npz"))) == 2

    again = study_scale(out, summary.folder.root, policies=("SLM",), sizes=(5,), repeatability_tags=3,
                        perturbations=2, progress=False)
    assert len(calls) == 2 and again == res  # the same settings: every chunk from the store, the same record
    more = study_scale(out, summary.folder.root, policies=("SLM",), sizes=(5,), repeatability_tags=3,
                       perturbations=3, progress=False)
    assert len(calls) == 3  # only the third replicate is new
    more_rep = more.policies["SLM"].repeatability
    assert more_rep is not None and [r[:2] for r in more_rep.perturbed_success] == list(rep.perturbed_success)
    with pytest.raises(InvalidConfigError, match="perturbations >= 2"):
        study_scale(out, summary.folder.root, policies=("SLM",), repeatability_tags=3, perturbations=1,
                    progress=False)


def _scale_fixture() -> tuple[str, dict]:
    text = (DATA / "scale_v1_tiny.json").read_text()
    return text, json.loads(text)


def test_scale_results_read_and_write_the_json_the_dict_code_wrote() -> None:
    """scale.json as the study wrote it before the records (commit f1cf5b8, the tiny run's TAGs, sizes 1 and 5,
    CNN, privileged, repeatability of 4 TAGs x 2) reads into ScaleResults and writes back to the byte."""
    text, data = _scale_fixture()
    res = ScaleResults.from_json(data)
    assert json.dumps(res.to_json(), indent=2, sort_keys=True) + "\n" == text
    cm = res.policies["CM"]
    big = cm.sizes[1]
    assert big.auc("gb:privileged") == data["policies"]["CM"]["sizes"][1]["gb:privileged"]["success_auc"]
    assert big.filters is not None and big.filters.deployed == data["policies"]["CM"]["sizes"][1]["filters"]["deployed"]
    case = big.filters.cases["I@discard<=0.3"]
    assert case.threshold == data["policies"]["CM"]["sizes"][1]["filters"]["I@discard<=0.3"]["threshold"]
    assert big.filters.cases["unfiltered"].threshold is None
    assert cm.repeatability is not None and cm.repeatability.records_agent and cm.repeatability.agent_sha256
    assert res.conv and res.conv_settings is not None and res.conv_settings["max_steps"] == 20
    assert "cnn:pose+latent" in res.variants() and "| train TAGs | deployed |" in format_scale(res)


def test_scale_results_read_older_layouts_and_refuse_an_unknown_key() -> None:
    _text, data = _scale_fixture()
    old = copy.deepcopy(data)  # before the CNN and the privileged ceiling (commit 659454b) and before the
    for k in ("conv", "privileged", "conv_settings"):  # scene-bootstrap intervals and budgets (commit 93a9aec)
        del old[k]
    for e in old["policies"].values():
        del e["repeatability"]
        for row in e["sizes"]:
            for name in [n for n in row if "privileged" in n or n.startswith("cnn:")]:
                del row[name]
            filters = row.get("filters")
            if filters is not None:
                del filters["I@discard<=0.3"]
                for case in filters.values():
                    if isinstance(case, dict):
                        for k in ("success_scene_ci", "ngom_rotation_mean", "ngom_rotation_ci_half"):
                            del case[k]
    res = ScaleResults.from_json(old)
    assert not res.conv and not res.privileged and res.conv_settings is None
    cm = res.policies["CM"]
    assert cm.repeatability is None and "privileged" not in cm.sizes[0].variants
    filters = cm.sizes[1].filters
    assert filters is not None and list(filters.cases) == ["I:0.8", "IV:0.8-0.2", "IV:0.9-0.1", "unfiltered"]
    case = filters.cases["unfiltered"]
    assert case.success_scene_ci is None and case.figures.ngom_rotation_mean is None
    assert case.figures.executed == data["policies"]["CM"]["sizes"][1]["filters"]["unfiltered"]["executed"]
    assert "success_scene_ci" not in case.to_json()
    format_scale(res)  # an old study still formats
    bad = copy.deepcopy(data)
    bad["policies"]["CM"]["sizes"][0]["n_trains"] = 3
    with pytest.raises(InvalidConfigError, match="scale size"):
        ScaleResults.from_json(bad)
