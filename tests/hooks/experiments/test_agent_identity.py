"""Each trained policy's own fingerprint (issue 24): a run that adds a training seed or an agent
trains only the new ones, and keeps the others' folders and labels as they were; any change of
what an agent learned from (steps, learner, observation, gripper, collection, its seed) trains
it again; folders made before agents had fingerprints of their own stay valid while the run's
train section is unchanged."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from domains.hooks.experiments.config import agent_identity_problems
from tests.hooks.tiny_run import tiny_config


def _with_train(**train: object):
    base = tiny_config()
    agents = train.get("agents", base.train.agents)
    label = base.label.model_dump()
    label["policies"] = [p for p in label["policies"] if p in ("SLM", "RandomCM") or p in agents]
    label["rollouts"] = {k: v for k, v in label["rollouts"].items() if k in label["policies"]}
    return tiny_config(train={**base.train.model_dump(), **train}, label=label)


def test_the_agent_fingerprint_ignores_which_agents_and_how_many_seeds_a_run_trains():
    base = tiny_config()
    fp = base.agent_fingerprint("CM", 7)
    assert _with_train(seeds=3).agent_fingerprint("CM", 7) == fp
    assert _with_train(agents=["CM"]).agent_fingerprint("CM", 7) == fp
    assert _with_train(agents=["CM", "HM", "FixedCM"]).agent_fingerprint("CM", 7) == fp
    # ... while the train stage's own fingerprint does change (it says what the stage made)
    assert _with_train(seeds=3).fingerprint("train") != base.fingerprint("train")


def test_the_agent_fingerprint_changes_with_what_the_agent_learned_from():
    base = tiny_config()
    fp = base.agent_fingerprint("CM", 7)
    dqn = dict(base.train.dqn)
    changed = {
        "the other agent": base.agent_fingerprint("HM", 7),
        "another seed": base.agent_fingerprint("CM", 8),
        "more steps": _with_train(steps=41).agent_fingerprint("CM", 7),
        "another learning rate": _with_train(dqn={**dqn, "learning_rate": 5e-4}).agent_fingerprint("CM", 7),
        "another observation": _with_train(observation="world").agent_fingerprint("CM", 7),
        "another hold": tiny_config(hold="authors").agent_fingerprint("CM", 7),
        "a gripper override": tiny_config(gripper={"grip_force": 9.0}).agent_fingerprint("CM", 7),
        "a larger collection": tiny_config(grasps=12).agent_fingerprint("CM", 7),
    }
    assert all(v != fp for v in changed.values()), [k for k, v in changed.items() if v == fp]
    assert len(set(changed.values())) == len(changed)


def test_identity_problems_read_the_agent_fingerprint_then_the_legacy_run_fingerprint():
    config = tiny_config()
    more_seeds = _with_train(seeds=2)
    new = config.agent_identity("CM", 7)
    assert agent_identity_problems("CM-s7", new, more_seeds, "CM", 7) == []  # a seed added: still valid
    assert "agent_fingerprint" in agent_identity_problems("CM-s7", new, config, "CM", 8)[0]
    legacy = {"run_fingerprint": config.fingerprint("train")}  # an agent made before this change
    assert agent_identity_problems("CM-s7", legacy, config, "CM", 7) == []
    # the one-seed run grown to two seeds keeps its first seed's agent, not as the second seed's
    assert agent_identity_problems("CM-s7", legacy, more_seeds, "CM", 7) == []
    assert agent_identity_problems("CM-s7", legacy, more_seeds, "CM", more_seeds.agent_seeds[1]) != []
    # ... and when the run trains other agents beside it (HM dropped, FixedCM added)
    assert agent_identity_problems("CM-s7", legacy, _with_train(agents=["CM"], seeds=2), "CM", 7) == []
    assert agent_identity_problems("CM-s7", legacy, _with_train(agents=["CM", "FixedCM"]), "CM", 7) == []
    problem = agent_identity_problems("CM-s7", legacy, _with_train(steps=41), "CM", 7)
    assert problem and "before agents had fingerprints" in problem[0]
    assert "records no" in agent_identity_problems("CM-s7", {}, config, "CM", 7)[0]


@pytest.mark.slow
def test_adding_a_training_seed_trains_and_labels_only_the_new_agents(tmp_path):
    from domains.hooks.experiments.pipeline import run_pipeline
    from domains.hooks.experiments.train_stage import train_mismatches
    from tests.hooks.tiny_run import tiny_run

    _root, summary = tiny_run()
    root = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, root)
    old = {p: (p.read_bytes(), p.stat().st_mtime_ns)
           for p in [root / "agents" / "CM-s7" / "policy.npz", root / "agents" / "HM-s7" / "policy.npz",
                     root / "labels" / "CM.npz", root / "labels" / "HM.npz", root / "labels" / "SLM.npz"]}
    config = _with_train(seeds=2)
    new_seed = config.agent_seeds[1]
    assert train_mismatches(root, config) != []  # the second seed's agents are missing
    out = run_pipeline(config, runs_dir=tmp_path, stages=["collect", "train", "label"], force=True,
                       progress=False, log=lambda _: None)
    assert out.stages["train"] == "ran" and out.stages["label"] == "ran"
    assert train_mismatches(root, config) == []
    for path, (content, mtime) in old.items():  # neither trained nor labelled again: not rewritten
        assert path.read_bytes() == content and path.stat().st_mtime_ns == mtime, path
    for agent in (f"CM-s{new_seed}", f"HM-s{new_seed}"):
        assert (root / "agents" / agent / "policy.npz").is_file(), agent
    assert {"CM.1.npz", "HM.1.npz"} <= {p.name for p in (root / "labels").glob("*.npz")}


@pytest.mark.slow
def test_a_legacy_agent_folder_is_kept_until_the_train_section_changes(tmp_path):
    """An agent whose meta has only the train stage's fingerprint (every folder made before this
    change) matches while that fingerprint is the run's or the run's with fewer seeds, and not
    once a train setting changes."""
    from affordance.archive import read_archive, write_archive
    from domains.hooks.experiments.train_stage import train_mismatches
    from domains.hooks.rl.dqn_files import POLICY_FORMAT
    from tests.hooks.tiny_run import tiny_run

    _root, summary = tiny_run()
    root = tmp_path / "tiny"
    shutil.copytree(summary.folder.root / "agents", root / "agents")
    config = tiny_config()
    for agent in ("CM-s7", "HM-s7"):
        path = Path(root / "agents" / agent / "policy.npz")
        manifest, arrays = read_archive(path, expected_format=POLICY_FORMAT, supported_versions=(1,))
        del manifest["meta"]["agent_fingerprint"]
        assert manifest["meta"]["run_fingerprint"] == config.fingerprint("train")
        for reserved in ("arrays", "archive_version", "manifest_sha256"):  # the archive adds them again
            manifest.pop(reserved, None)
        write_archive(path, manifest, arrays)
    assert train_mismatches(root, config) == []
    grown = train_mismatches(root, _with_train(seeds=2))  # only the new seed's agents are missing
    assert grown and all(f"-s{_with_train(seeds=2).agent_seeds[1]}" in p for p in grown), grown
    problems = train_mismatches(root, tiny_config(grasps=12))  # another collection: the fingerprint alone tells
    assert problems and all("before agents had fingerprints" in p for p in problems), problems
