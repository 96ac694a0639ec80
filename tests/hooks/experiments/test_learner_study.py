"""``gam study learner``: learner variants x seeds on a run's train TAGs, each cell resumable,
scored on the validation TAGs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from affordance.archive import read_archive
from domains.hooks.cli import main
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.learner_study import (
    LearnerStudyResult,
    load_learner_study,
    study_learner,
    variant_overrides,
)
from domains.hooks.experiments.studies import STUDIES, LearnerStudyConfig


def test_variants_are_named_or_spelled_out_and_the_study_keeps_its_own_fields() -> None:
    assert variant_overrides("n3") == {"n_step": 3}
    assert variant_overrides("soft") == {"tau": 0.005, "target_update_interval": 1}
    assert variant_overrides("n_step=2+learning_rate=5e-4") == {"n_step": 2, "learning_rate": 5e-4}
    assert variant_overrides("n3-step") == {"n_step": 3, "observation": "egocentric-step"}
    assert variant_overrides("observation=world+n_step=2") == {"observation": "world", "n_step": 2}
    with pytest.raises(InvalidConfigError, match="observation 'tip' is not one of"):
        variant_overrides("observation=tip")
    paper = variant_overrides("paper")
    assert paper["epsilon_decay_steps"] == 50_000 and paper["hidden_sizes"] == [256, 256, 256]
    with pytest.raises(InvalidConfigError, match="unknown learner variant 'n4'"):
        variant_overrides("n4")
    with pytest.raises(InvalidConfigError, match="'n_steps' is not a DQNConfig field, observation or train_scenes"):
        variant_overrides("n_steps=3")
    with pytest.raises(InvalidConfigError, match="'seed' is set by the study itself"):
        variant_overrides("seed=3")
    with pytest.raises(InvalidConfigError, match="not field=value"):
        variant_overrides("n_step=3+tau")


def test_the_configuration_refuses_what_it_cannot_run() -> None:
    c = LearnerStudyConfig()
    assert c.reference in c.variants and c.actions == "CM"
    assert LearnerStudyConfig(actions="hm").actions == "HM"
    for bad, match in (({"variants": ("n3",)}, "reference 'default' is not one of"),
                       ({"variants": ("default", "default")}, "distinct"),
                       ({"seeds": (1, 1)}, "seeds must be distinct"),
                       ({"variants": ("default", "bogus")}, "unknown learner variant 'bogus'"),
                       ({"actions": "XM"}, "CM or HM"),
                       ({"baselines": ("SLM", "CM")}, "baselines are distinct names")):
        with pytest.raises(InvalidConfigError, match=match):
            LearnerStudyConfig(**bad)  # type: ignore[arg-type]
    assert STUDIES["learner"].config is LearnerStudyConfig


def test_a_bad_variant_flag_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "learner", "--run", str(tmp_path), "--variants", "default,n_steps=3"]) == 2
    err = capsys.readouterr().err.strip()
    assert "n_steps" in err and "Traceback" not in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_a_tiny_grid_trains_resumes_and_scores_every_cell_on_the_validation_tags(tmp_path: Path) -> None:
    from domains.hooks.experiments.labels import agent_observation, load_tags
    from domains.hooks.rl.agent import DQNPolicy
    from tests.hooks.tiny_run import tiny_run

    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run)
    agent = next((run / "agents").glob("CM-s*"))
    seed = int(agent.name.split("-s")[1])
    steps = json.loads((run / "config.json").read_text())["train"]["steps"]
    tags = load_tags(run / "tags")
    n_train = tags.rows_of("train").size - 2  # a draw of the train TAGs, not all of them
    c = LearnerStudyConfig(variants=("default", "n_step=3+observation=egocentric-step"), seeds=(seed,), steps=steps,
                           eval_interval=15, eval_episodes=3, baselines=("SLM",), train_tags=n_train)
    res = study_learner(run, c, progress=False)

    # the default cell trains the network of the run's own agent: evaluations change no training
    mine = DQNPolicy.load(run / "learner" / "cells" / f"default-s{seed}" / "policy.npz")
    theirs = DQNPolicy.load(agent / "policy.npz")
    for (w1, b1), (w2, b2) in zip(mine._layers, theirs._layers, strict=True):
        np.testing.assert_array_equal(w1, w2)
        np.testing.assert_array_equal(b1, b2)
    other_path = run / "learner" / "cells" / f"n_step=3+observation=egocentric-step-s{seed}" / "policy.npz"
    other = DQNPolicy.load(other_path)
    # a variant's observation replaces the run's: the policy records it, so its rollouts build that env
    assert agent_observation(str(other_path)) == "egocentric-step" != agent_observation(str(agent / "policy.npz"))
    assert other._layers[0][0].shape[1] == mine._layers[0][0].shape[1] + 1

    # every cell's curve ends with the final evaluation; the final scores are every validation TAG's
    val = load_tags(run / "tags").rows_of("validation")
    assert res.validation_tags == val.size
    per_tag = {}
    for v in res.variants:
        (cell,) = v.cells
        assert [s for s, _, _ in cell.curve] == [15.0, 30.0, float(steps)]
        _m, arrays = read_archive(run / cell.folder / "validation.npz", expected_format="gam-learner-study-validation",
                                 supported_versions=(1,))
        np.testing.assert_array_equal(arrays["rows"], val)
        per_tag[v.name] = arrays["outcomes"][:, 0]
        assert cell.validation_successes == round(per_tag[v.name].sum())
        assert v.success_pct == pytest.approx(100.0 * per_tag[v.name].mean())
    ref, alt = res.variants
    assert ref.difference is None and alt.difference == pytest.approx(
        100.0 * float(np.mean(per_tag[alt.name] - per_tag["default"])))
    assert alt.difference_ci is not None and alt.difference_ci[0] <= alt.difference <= alt.difference_ci[1]

    # SLM, scored on the same TAGs, repeats its labels (it is deterministic), paired with the reference
    from affordance import AffordanceDataset

    labels = AffordanceDataset.load(run / "labels" / "SLM.npz")
    at = {int(r): i for i, r in enumerate(labels.extras["row"])}
    slm = np.asarray(labels.Y)[[at[int(r)] for r in val], 0]
    (base,) = res.baselines
    assert base.name == "SLM" and base.episodes == val.size and base.successes == round(slm.sum())
    assert base.difference == pytest.approx(100.0 * float(np.mean(slm - per_tag["default"])))

    # with train_tags, the same policies are scored on a draw of the train TAGs: the cells' own starts
    train_rows = {}
    for v in res.variants:
        (cell,) = v.cells
        _m, arrays = read_archive(run / cell.folder / "train.npz", expected_format="gam-learner-study-validation",
                                 supported_versions=(1,))
        train_rows[v.name], train_tag = arrays["rows"], arrays["outcomes"][:, 0]
        per_tag[v.name + "/train"] = train_tag
        assert cell.train_episodes == n_train and cell.train_successes == round(train_tag.sum())
        assert v.train_success_pct == pytest.approx(100.0 * train_tag.mean())
    drawn = train_rows["default"]
    np.testing.assert_array_equal(drawn, train_rows[alt.name])
    assert drawn.size == n_train == res.train_tags and set(drawn.tolist()) < set(tags.rows_of("train").tolist())
    assert res.train_scenes == np.unique(tags.scene_ids[drawn]).size
    assert ref.train_difference is None and alt.train_difference == pytest.approx(
        100.0 * float(np.mean(per_tag[alt.name + "/train"] - per_tag["default/train"])))
    slm_train = np.asarray(labels.Y)[[at[int(r)] for r in drawn], 0]  # SLM's labels of those train TAGs
    assert base.train_success_pct == pytest.approx(100.0 * slm_train.mean())
    assert base.train_difference == pytest.approx(100.0 * float(np.mean(slm_train - per_tag["default/train"])))

    # the files: the typed record reads back equal, the table names each variant, the figure is drawn
    assert load_learner_study(run) == res == LearnerStudyResult.from_json(res.to_json())
    table = (run / "learner" / "table.md").read_text()
    assert "| default |" in table and "| n_step=3+observation=egocentric-step |" in table
    assert f"On {n_train} train TAGs" in table and "| SLM | " in table
    assert (run / "learner" / "curves.png").read_bytes()[:4] == b"\x89PNG"

    # a rerun trains nothing; more steps continue every cell from its checkpoint
    cell_json = run / ref.cells[0].folder / "cell.json"
    before = cell_json.read_text()
    again = study_learner(run, c, progress=False)
    assert cell_json.read_text() == before and again == res
    longer = study_learner(run, c.model_copy(update={"steps": steps + 15}), progress=False)
    calls = json.loads(cell_json.read_text())["calls"]
    assert [(k["from"], k["to"]) for k in calls] == [(0, steps), (steps, steps + 15)]
    assert longer.variants[0].cells[0].curve[-1][0] == float(steps + 15)


@pytest.mark.slow
def test_the_runs_best_fixed_sequence_is_a_reference_beside_randomcm(tmp_path: Path) -> None:
    """FixedCM (issue 24's reference row) is scored on the study's validation TAGs when the run has
    searched it: by default, or when asked; asked for in a run without it, the study says which file
    is missing. Its outcomes are fresh rollouts of the run's sequence, so they equal the run's own
    FixedCM labels of those TAGs (the policy is deterministic)."""
    from affordance import AffordanceDataset
    from domains.hooks.experiments.labels import load_tags
    from domains.hooks.experiments.pipeline import run_pipeline
    from tests.hooks.tiny_run import tiny_config_with_fixed_cm, tiny_run

    _root, summary = tiny_run()
    plain = tmp_path / "plain"
    shutil.copytree(summary.folder.root, plain)
    steps = json.loads((plain / "config.json").read_text())["train"]["steps"]
    seed = int(next((plain / "agents").glob("CM-s*")).name.split("-s")[1])
    grid = LearnerStudyConfig(variants=("default",), seeds=(seed,), steps=steps, eval_interval=15, eval_episodes=3)
    with pytest.raises(InvalidConfigError, match=r"baseline FixedCM: .*FixedCM-s\d+/policy.npz is missing"):
        study_learner(plain, grid.model_copy(update={"baselines": ("SLM", "FixedCM")}), progress=False)
    assert [b.name for b in study_learner(plain, grid, progress=False).baselines] == ["SLM", "RandomCM"]

    shutil.copytree(summary.folder.root, tmp_path / "tiny")  # the same run, grown by FixedCM (only it is new)
    done = run_pipeline(tiny_config_with_fixed_cm(), runs_dir=tmp_path, stages=["collect", "train", "label"],
                        force=True, workers=1, progress=False, log=lambda _: None)
    run = Path(done.folder.root)
    res = study_learner(run, grid, progress=False)
    assert [b.name for b in res.baselines] == ["SLM", "RandomCM", "FixedCM"]
    fixed = res.baselines[2]
    val = load_tags(run / "tags").rows_of("validation")
    labels = AffordanceDataset.load(run / "labels" / "FixedCM.npz")
    at = {int(r): i for i, r in enumerate(labels.extras["row"])}
    expected = np.asarray(labels.Y)[[at[int(r)] for r in val]]  # success, drop, NGOM per validation TAG
    _m, arrays = read_archive(run / "learner" / "baselines" / "FixedCM.npz",
                              expected_format="gam-learner-study-validation", supported_versions=(1,))
    np.testing.assert_array_equal(arrays["rows"], val)
    np.testing.assert_allclose(arrays["outcomes"], expected, rtol=0, atol=1e-12)  # NGOM too: the same episodes
    assert fixed.rollouts == 1 and fixed.episodes == val.size and fixed.successes == round(expected[:, 0].sum())
    assert "| FixedCM (reference policy, 1 rollout(s) per TAG) |" in (run / "learner" / "table.md").read_text()
