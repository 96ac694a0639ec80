"""``gam study signal``: grasp perturbations, simulator-truth features, the ceilings on a run."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.labels import load_tags
from domains.hooks.experiments.signal import (
    Repeatability,
    perturb_grasp,
    privileged_features,
    study_signal,
)
from domains.hooks.sim.scene import HookScene
from tests.hooks.tiny_run import tiny_run


def test_perturb_grasp_moves_only_the_grasped_hook_by_about_sigma() -> None:
    _root, summary = tiny_run()
    table = load_tags(summary.folder.tags)
    scene = HookScene.build("2C")
    state, hook = table.states[0], int(table.hooks[0])
    same = perturb_grasp(scene, state, hook, np.random.default_rng(0), 0.0, 0.0)
    np.testing.assert_array_equal(same, state)
    moves, turns = [], []
    for seed in range(40):
        new = perturb_grasp(scene, state, hook, np.random.default_rng(seed), 1e-4, 1e-3)
        scene.set_state(state)
        p0, q0 = scene.hook_positions(), scene.hook_quaternions()
        scene.set_state(new)
        p1, q1 = scene.hook_positions(), scene.hook_quaternions()
        others = [i for i in range(scene.n_hooks) if i != hook]
        np.testing.assert_array_equal(p1[others], p0[others])
        np.testing.assert_array_equal(q1[others], q0[others])
        moves.append(np.linalg.norm(p1[hook] - p0[hook]))
        turns.append(2 * np.arccos(min(1.0, abs(float(q1[hook] @ q0[hook])))))
        assert np.linalg.norm(q1[hook]) == pytest.approx(1.0)
    # |N(0, s^2 I_3)| has mean 1.596 s
    assert np.mean(moves) == pytest.approx(1.596e-4, rel=0.25)
    assert np.mean(turns) == pytest.approx(1.596e-3, rel=0.25)


def test_privileged_features_put_the_grasped_hook_between_the_fingers() -> None:
    _root, summary = tiny_run()
    table = load_tags(summary.folder.tags)
    F = privileged_features(table)
    k = 3  # C-hook keypoints
    assert F.shape == (len(table), 2 * (k * 3 + 4))
    grasped = F[:, :k * 3].reshape(-1, k, 3)
    other = F[:, k * 3:2 * k * 3].reshape(-1, k, 3)
    near_g = np.linalg.norm(grasped, axis=2).min(axis=1)  # the grasped hook's nearest keypoint to the tip
    assert np.all(near_g < 0.06)
    assert np.all(np.linalg.norm(grasped.mean(axis=1), axis=1) <= np.linalg.norm(other.mean(axis=1), axis=1) + 0.05)


@pytest.mark.slow
def test_unperturbed_rollouts_of_deterministic_policies_repeat_their_labels(tmp_path: Path, monkeypatch) -> None:
    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run)
    res = study_signal(run, policies=["SLM", "CM"], n_tags=4, k=2, sigma_position=0.0, sigma_rotation=0.0,
                       progress=False)
    for p in ("SLM", "CM"):
        rep = Repeatability.from_json(res["policies"][p]["repeatability"])
        assert rep.flip_fraction == 0.0 and rep.label_agreement == 1.0 and rep.policy == p
        assert "gb" in res["policies"][p]["privileged"] and "mlp" in res["policies"][p]["privileged"]
    assert json.loads((run / "signal" / "signal.json").read_text())["task"] == "2C"
    assert "| SLM |" in (run / "signal" / "signal.md").read_text()
    with pytest.raises(InvalidConfigError, match="were not labelled"):
        study_signal(run, policies=["XX"], progress=False)
    from domains.hooks.experiments import signal as signal_module

    def no_rollouts(*args, **kwargs):
        raise AssertionError("repeatability rolled out again")

    monkeypatch.setattr(signal_module, "repeatability", no_rollouts)  # same settings: reused
    again = study_signal(run, policies=["SLM"], n_tags=4, k=2, sigma_position=0.0, sigma_rotation=0.0, progress=False)
    assert again["policies"]["SLM"]["repeatability"] == res["policies"]["SLM"]["repeatability"]
    with pytest.raises(AssertionError, match="rolled out again"):
        study_signal(run, policies=["SLM"], n_tags=4, k=3, sigma_position=0.0, sigma_rotation=0.0, progress=False)


def test_an_earlier_repeatability_is_reused_only_for_the_same_settings() -> None:
    from domains.hooks.experiments.signal import Repeatability, reused_repeatability

    rep = Repeatability(policy="CM", n_tags=2, k=2, sigma_position_m=1e-4, sigma_rotation_rad=1e-3, seed=0,
                        rows=(3, 9), success_rate_perturbed=0.5, success_rate_label=0.5, flip_fraction=0.5,
                        label_agreement=0.75, mean_tag_variance=0.25, repeatability_auc=None,
                        repeatability_auc_vs_label=1.0, perturbed_success=((1.0, 0.0), (0.0, 0.0)))
    data = json.loads(json.dumps(rep.to_json()))  # as signal.json holds it
    assert "agent_sha256" not in data and Repeatability.from_json(data) == rep
    wanted = {"n_tags": 2, "k": 2, "sigma_position_m": 1e-4, "sigma_rotation_rad": 1e-3, "seed": 0}
    assert reused_repeatability(data, wanted) == rep
    assert reused_repeatability(data, {**wanted, "seed": 1}) is None
    assert reused_repeatability(data, {**wanted, "agent_sha256": None}) is None  # the scale study's: not recorded
    scaled = {**data, "agent_sha256": "ab"}  # the scale study records the agent's weights
    assert reused_repeatability(scaled, {**wanted, "agent_sha256": "ab"}) == Repeatability.from_json(scaled)
    assert reused_repeatability(scaled, {**wanted, "agent_sha256": "cd"}) is None
    for damaged in (None, [], {**data, "rows": 5}, {k: v for k, v in data.items() if k != "k"}):
        assert reused_repeatability(damaged, wanted) is None
