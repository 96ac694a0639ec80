"""Training from a seeded part of the train scenes (``train_hook_agent(train_scenes=...)``, the
learner study's ``train_scenes=F`` variants): which scenes, which starts, and what the agent
records."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.learner_study import variant_overrides
from domains.hooks.grasping.dataset import TAGDataset
from domains.hooks.rl.hook_training import load_starts, scene_subset
from tests.hooks.grasping.test_tag_dataset import _manifest, _shard


@pytest.fixture()
def tags(tmp_path: Path) -> Path:
    """A synthetic TAG dataset of 15 shards x 4 scenes (60 scenes), 2 TAGs a scene."""
    rng = np.random.default_rng(0)
    ds = TAGDataset.create(tmp_path / "tags", _manifest())
    for i in range(15):
        ds.write_shard(_shard(i, rng))
    return tmp_path / "tags"


def test_a_fraction_of_the_train_scenes_is_seeded_nested_and_never_another_split(tags: Path) -> None:
    ds = TAGDataset.open(tags)
    train = set(ds.split("train").scene_ids.tolist())
    others = set(ds.split("validation").scene_ids.tolist()) | set(ds.split("test").scene_ids.tolist())
    assert len(train) >= 20
    whole = scene_subset(tags, 1.0, seed=0)
    assert set(whole) == train and list(whole) == sorted(whole)
    subsets = {f: scene_subset(tags, f, seed=0) for f in (0.1, 0.25, 0.5)}
    for f, ids in subsets.items():
        assert len(ids) == int(np.ceil(f * len(train))) and set(ids) <= train and not set(ids) & others
    # nested for one seed: the smaller part is inside the larger one
    assert set(subsets[0.1]) < set(subsets[0.25]) < set(subsets[0.5]) < set(whole)
    # seeded: the same seed draws the same scenes, another seed (here) others
    assert scene_subset(tags, 0.25, seed=0) == subsets[0.25]
    assert scene_subset(tags, 0.25, seed=1) != subsets[0.25]
    assert len(scene_subset(tags, 1e-6, seed=0)) == 1  # at least one scene
    for bad in (0.0, -0.5, 1.5):
        with pytest.raises(InvalidConfigError, match="train_scenes is a fraction in"):
            scene_subset(tags, bad, seed=0)


def test_the_starts_of_a_subset_are_every_tag_of_those_scenes_and_only_those(tags: Path) -> None:
    every = load_starts(tags, "train")
    ids = scene_subset(tags, 0.25, seed=3)
    part = load_starts(tags, "train", ids)
    expect = [s for s in every if s.meta["scene_id"] in set(ids)]
    assert len(part) == len(expect) < len(every)
    for a, b in zip(part, expect, strict=True):
        assert a.meta == b.meta and a.hook == b.hook
        np.testing.assert_array_equal(a.state, b.state)
    val = TAGDataset.open(tags).split("validation").scene_ids.tolist()
    with pytest.raises(InvalidConfigError, match=rf"scenes \[{val[0]}\] have no train TAGs"):
        load_starts(tags, "train", [ids[0], val[0]])
    with pytest.raises(InvalidConfigError, match="have no train TAGs"):
        load_starts(tags, "train", [])


def test_a_learner_variant_names_its_fraction_of_scenes() -> None:
    assert variant_overrides("scenes0.25") == {"train_scenes": 0.25}
    assert variant_overrides("train_scenes=0.5+n_step=3") == {"train_scenes": 0.5, "n_step": 3}
    assert variant_overrides("train_scenes=1") == {"train_scenes": 1.0}
    for bad in ("train_scenes=0", "train_scenes=1.5", "train_scenes=half", "train_scenes=true"):
        with pytest.raises(InvalidConfigError, match="train_scenes is a fraction in"):
            variant_overrides(bad)


@pytest.mark.slow
def test_an_agent_trained_on_part_of_the_scenes_records_it_and_is_told_apart(tmp_path: Path) -> None:
    """The tiny run has two train scenes: half of them is one. The agent's observation scaling
    is that of the one scene's starts (so its episodes came from there), its meta names the
    fraction and the counts, and an agent of every scene does not pass for it (nor it for one)."""
    import shutil

    from domains.hooks.rl.agent import DQNPolicy
    from domains.hooks.rl.env import HookDisentangleEnv
    from domains.hooks.rl.hook_training import agent_mismatches, start_scaling, train_hook_agent
    from tests.hooks.tiny_run import tiny_config, tiny_run

    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run)
    config = tiny_config()
    dqn = config.train.dqn_config(7)
    tags = run / "tags"
    ids = scene_subset(tags, 0.5, seed=dqn.seed)
    assert len(ids) == 1 and len(set(TAGDataset.open(tags).split("train").scene_ids.tolist())) == 2
    kw = {"max_actions": config.label.max_actions, "observation": config.train.observation}
    train_hook_agent(run, config.task, "CM", dqn, out=tmp_path / "half", progress=False, train_scenes=0.5, **kw)
    policy = DQNPolicy.load(tmp_path / "half" / "policy.npz")
    starts = load_starts(tags, "train", ids)
    assert policy.meta["train_scenes"] == 0.5 and policy.meta["train_scene_count"] == 1
    assert policy.meta["train_start_count"] == len(starts) < len(load_starts(tags, "train"))
    env = HookDisentangleEnv(task=config.task, action_space="CM", max_actions=config.label.max_actions,
                             initial_states=starts, observation=config.train.observation)
    try:
        want = start_scaling(env, starts)
    finally:
        env.close()
    np.testing.assert_allclose(policy._shift, np.asarray(want.shift, np.float32))
    assert agent_mismatches(tmp_path / "half", config.task, "CM", dqn, train_scenes=0.5, **kw) == []
    (problem,) = agent_mismatches(tmp_path / "half", config.task, "CM", dqn, **kw)
    assert "train_scenes is 0.5, expected None" in problem
    run_agent = next((run / "agents").glob("CM-s*"))  # the run's own agent, of every train scene
    assert any("train_scenes is None, expected 0.5" in p
               for p in agent_mismatches(run_agent, config.task, "CM", dqn, train_scenes=0.5, **kw))


def test_gam_train_refuses_a_fraction_of_scenes_it_cannot_use(capsys: pytest.CaptureFixture[str]) -> None:
    from domains.hooks.cli import main

    for argv, says in ((["--env-id", "CartPole-v1"], "--task without --end-to-end"),
                       (["--task", "2C", "--actions", "cm", "--end-to-end"], "--task without --end-to-end"),
                       (["--task", "2C", "--actions", "cm", "--train-scenes", "0"], "a fraction in (0, 1], got 0.0"),
                       (["--task", "2C", "--actions", "cm", "--train-scenes", "2"], "a fraction in (0, 1], got 2.0")):
        extra = [] if "--train-scenes" in argv else ["--train-scenes", "0.5"]
        assert main(["train", *argv, *extra, "--steps", "10", "--out", "o"]) == 2
        err = capsys.readouterr().err.strip()
        assert says in err and "\n" not in err and "Traceback" not in err
