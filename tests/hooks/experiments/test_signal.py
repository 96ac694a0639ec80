"""``gam study signal``: grasp perturbations, simulator-truth features, the ceilings on a run."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.labels import load_tags
from domains.hooks.experiments.results import Repeatability, SignalResults
from domains.hooks.experiments.signal import (
    format_signal,
    perturb_grasp,
    privileged_features,
    repeatability,
    study_signal,
)
from domains.hooks.sim.scene import HookScene
from tests.hooks.tiny_run import tiny_run

DATA = Path(__file__).resolve().parents[1] / "data"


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


class _Killed(RuntimeError):
    """The study was killed (in the test)."""


class _Counting:
    """``signal.rollout_chunk`` counted (perturbed rollouts go through it), failing after ``fail_after`` calls."""

    def __init__(self, fail_after: int | None = None) -> None:
        from domains.hooks.experiments.labels import rollout_chunk  # the one signal imports

        self.real, self.calls, self.fail_after = rollout_chunk, 0, fail_after

    def __call__(self, *args, **kwargs):
        if self.fail_after is not None and self.calls >= self.fail_after:
            raise _Killed("killed")
        self.calls += 1
        return self.real(*args, **kwargs)


def _count(monkeypatch, fail_after: int | None = None) -> _Counting:
    from domains.hooks.experiments import signal as signal_module

    counting = _Counting(fail_after)
    monkeypatch.setattr(signal_module, "rollout_chunk", counting)
    return counting


@pytest.mark.slow
def test_unperturbed_rollouts_of_deterministic_policies_repeat_their_labels(tmp_path: Path, monkeypatch) -> None:
    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run)
    res = study_signal(run, policies=["SLM", "CM"], n_tags=4, k=2, sigma_position=0.0, sigma_rotation=0.0,
                       progress=False)
    for p in ("SLM", "CM"):
        rep = res.policies[p].repeatability
        assert rep.flip_fraction == 0.0 and rep.label_agreement == 1.0 and rep.policy == p
        assert set(res.policies[p].privileged.learners) == {"gb", "mlp"}
    assert SignalResults.load(run / "signal" / "signal.json") == res
    assert json.loads((run / "signal" / "signal.json").read_text())["task"] == "2C"
    assert "| SLM |" in (run / "signal" / "signal.md").read_text()
    with pytest.raises(InvalidConfigError, match="were not labelled"):
        study_signal(run, policies=["XX"], progress=False)
    counting = _count(monkeypatch)  # the same settings: every chunk is in the store
    again = study_signal(run, policies=["SLM"], n_tags=4, k=2, sigma_position=0.0, sigma_rotation=0.0, progress=False)
    assert counting.calls == 0
    assert again.policies["SLM"].repeatability == res.policies["SLM"].repeatability


@pytest.mark.slow
def test_repeatability_resumes_by_chunk_and_rolls_out_what_changed(tmp_path: Path, monkeypatch) -> None:
    """A killed repeatability rolls out only the missing chunks on resume, a damaged chunk is
    rolled out again with a warning, a larger k adds only its replicates, another sigma is new."""
    from affordance.store import DamagedChunkWarning
    from domains.hooks.experiments.config import RunConfig

    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run)
    config = RunConfig.load(run / "config.json")
    n_tags, k, step = 6, 2, config.label.chunk_rows
    n_chunks = k * -(-n_tags // step)  # 2 replicates x 2 chunks of rows (4 + 2)

    def rep(parts: Path, **changes):
        return repeatability(run, config, "CM", **{"n_tags": n_tags, "k": k, "parts": parts, "progress": False,
                                                   **changes})

    counting = _count(monkeypatch)
    whole = rep(tmp_path / "whole")
    assert counting.calls == n_chunks
    assert whole.flip_fraction > 0.0  # the tiny run's CM outcomes do flip under this perturbation
    store = tmp_path / "parts" / "CM"
    killed = _count(monkeypatch, fail_after=2)
    with pytest.raises(_Killed):
        rep(tmp_path / "parts")
    assert killed.calls == 2 and len(list(store.glob("part-*.npz"))) == 2
    counting = _count(monkeypatch)
    assert rep(tmp_path / "parts") == whole  # the same numbers as the uninterrupted study
    assert counting.calls == n_chunks - 2
    assert rep(tmp_path / "parts") == whole and counting.calls == n_chunks - 2  # finished: nothing rolled out

    damaged = sorted(store.glob("part-*.npz"))[1]
    raw = bytearray(damaged.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    damaged.write_bytes(bytes(raw))
    counting = _count(monkeypatch)
    with pytest.warns(DamagedChunkWarning, match="damaged chunk"):
        assert rep(tmp_path / "parts") == whole
    assert counting.calls == 1

    counting = _count(monkeypatch)
    more = rep(tmp_path / "parts", k=3)  # replicate j does not depend on k: only the third is new
    assert counting.calls == n_chunks // k
    assert more.k == 3 and [r[:2] for r in more.perturbed_success] == list(whole.perturbed_success)

    counting = _count(monkeypatch)
    moved = rep(tmp_path / "parts", sigma_position=2e-4)  # another key: every chunk rolled out anew
    assert counting.calls == n_chunks and moved.sigma_position_m == 2e-4
    assert len(list(store.glob("part-*.npz"))) == n_chunks  # the chunks of the other settings were pruned
    counting = _count(monkeypatch)
    assert rep(tmp_path / "parts") == whole and counting.calls == n_chunks  # pruned: sigma 1e-4 again is new


def _signal_fixture() -> tuple[str, dict]:
    text = (DATA / "signal_v1_tiny.json").read_text()
    return text, json.loads(text)


def test_signal_results_read_and_write_the_json_the_dict_code_wrote() -> None:
    """signal.json as the study wrote it before the records (commit f1cf5b8, the tiny run, k = 3,
    6 TAGs) reads into SignalResults and writes back to the byte."""
    text, data = _signal_fixture()
    res = SignalResults.from_json(data)
    assert json.dumps(res.to_json(), indent=2, sort_keys=True) + "\n" == text
    cm = res.policies["CM"]
    assert cm.repeatability.k == 3 and cm.repeatability.rows == tuple(data["policies"]["CM"]["repeatability"]["rows"])
    assert cm.privileged.auc("gb") == data["policies"]["CM"]["privileged"]["gb"]["success_auc"]
    assert cm.conv is not None and cm.conv.best_step == data["policies"]["CM"]["conv"]["best_step"]
    assert cm.variants["pose+latent"].success_auc == data["policies"]["CM"]["variants"]["pose+latent"]["success_auc"]
    assert "| CM | 3 |" in format_signal(res)


def test_signal_results_read_the_layout_before_the_cnn_and_refuse_a_renamed_key() -> None:
    _text, data = _signal_fixture()
    old = copy.deepcopy(data)
    for e in old["policies"].values():  # the layout before the CNN variant (commit c00c8b9)
        del e["conv"]
        del e["variants"]["conv:pose+latent"]
    res = SignalResults.from_json(old)
    assert all(e.conv is None for e in res.policies.values()) and res.to_json() == old
    renamed = copy.deepcopy(data)
    rep = renamed["policies"]["SLM"]["repeatability"]
    rep["flips"] = rep.pop("flip_fraction")
    with pytest.raises(InvalidConfigError, match=r"missing keys \['flip_fraction'\], unknown keys \['flips'\]"):
        SignalResults.from_json(renamed)
    with pytest.raises(InvalidConfigError, match="rows and perturbed_success"):
        Repeatability.from_json({**data["policies"]["SLM"]["repeatability"], "rows": 5})


def test_a_repeatability_records_the_agent_only_for_the_scale_study() -> None:
    rep = Repeatability(policy="CM", n_tags=2, k=2, sigma_position_m=1e-4, sigma_rotation_rad=1e-3, seed=0,
                        rows=(3, 9), success_rate_perturbed=0.5, success_rate_label=0.5, flip_fraction=0.5,
                        label_agreement=0.75, mean_tag_variance=0.25, repeatability_auc=None,
                        repeatability_auc_vs_label=1.0, perturbed_success=((1.0, 0.0), (0.0, 0.0)))
    data = json.loads(json.dumps(rep.to_json()))  # as signal.json holds it
    assert "agent_sha256" not in data and Repeatability.from_json(data) == rep
    scaled = Repeatability.from_json({**data, "agent_sha256": None})  # the scale study's (SLM: no weights)
    assert scaled.records_agent and scaled.agent_sha256 is None and scaled.to_json() == {**data, "agent_sha256": None}
