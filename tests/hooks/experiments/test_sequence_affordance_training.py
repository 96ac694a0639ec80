"""AffSeq in ``gam run``: K = train.steps // (12 * max_actions) train TAGs drawn, the 12
constant sequences rolled out from each, the policy written, labelled, filtered and evaluated;
its cost in ``--plan``."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig


def _config(steps: int, agents: tuple[str, ...] = ("AffSeq",)) -> RunConfig:
    from tests.hooks.tiny_run import tiny_config

    return tiny_config(train={**tiny_config().train.model_dump(), "agents": list(agents), "steps": steps},
                       label={"policies": ["SLM", "RandomCM", "AffSeq"],
                              "rollouts": {"SLM": 1, "RandomCM": 1, "AffSeq": 1}, "chunk_rows": 4},
                       evaluate={"n_seeds": 1, "intents": {"AffSeq": ["I:0.5"]}})


def test_the_config_names_affseq_its_tags_and_its_cost():
    from domains.hooks.experiments.cost import affseq_episodes, format_cost, run_cost
    from domains.hooks.experiments.sequence_affordance_training import sequence_tags

    label = {"policies": ["SLM", "RandomCM", "AffSeq"], "rollouts": {"SLM": 1, "RandomCM": 1, "AffSeq": 1}}
    full = RunConfig(train={"steps": 10_080, "agents": ["AffSeq"]}, label=label)
    assert sequence_tags(full) == 280  # 280 TAGs x 12 sequences x 3 actions = 10,080 env actions
    config = _config(108)
    assert sequence_tags(config) == 3
    assert affseq_episodes(config) == 36
    cost = run_cost(full)
    assert cost.train_parts["AffSeq"] > 0
    assert "AffSeq: 3,360 constant-sequence episodes" in format_cost(full, cost, 2)
    # labelled without its own cases: the FixedCM-like default cases
    assert list(full.evaluate.cases("AffSeq")) == ["I:0.8", "II:0.1", "IV:0.8-0.2", "I:0.5"]
    with pytest.raises(InvalidConfigError, match="agents must be distinct names"):
        RunConfig(train={"agents": ["AffSeq", "AffSeq"]})


@pytest.mark.slow
def test_a_run_with_affseq_trains_it_on_train_tags_labels_filters_and_evaluates_it(tmp_path):
    from domains.hooks.experiments.labels import load_tags
    from domains.hooks.experiments.pipeline import run_pipeline
    from domains.hooks.experiments.sequence_affordance_training import sequence_mismatches
    from domains.hooks.experiments.train_stage import train_mismatches
    from domains.hooks.rl.baselines import make_policy
    from domains.hooks.rl.hook_training import agent_dir
    from domains.hooks.rl.sequence_affordance import SequenceAffordancePolicy
    from tests.hooks.tiny_run import tiny_run

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.tags, tmp_path / "tiny" / "tags")
    config = _config(108)
    done = run_pipeline(config, runs_dir=tmp_path, workers=1, progress=False, log=lambda _: None)
    assert set(done.stages.values()) == {"ran"}
    run = tmp_path / "tiny"
    seed = config.agent_seeds[0]
    folder = agent_dir(run, "AffSeq", seed)
    assert folder.name == f"AFFSEQ-s{seed}"
    policy = make_policy("AffSeq", agent_path=str(folder / "policy.npz"))  # what labelling loads
    assert isinstance(policy, SequenceAffordancePolicy) and policy.meta["observation"] == "egocentric-sweep"
    info = json.loads((folder / "training.json").read_text())
    table = load_tags(run / "tags")
    train_rows = set(table.rows_of("train").tolist())
    assert info["tags"] == min(3, len(train_rows)) and set(info["rows"]) <= train_rows  # train TAGs alone
    assert info["episodes"] == 12 * info["tags"] and info["env_actions_at_most"] == 36 * info["tags"]
    with np.load(folder / "data.npz") as data:
        assert data["Y"].shape == (info["tags"], 12, 3) and data["observations"].shape[1] == policy.obs_dim
        assert np.abs(data["observations"][:, policy.base_size:]).sum() > 0  # the sweep block is read
    assert sequence_mismatches(folder, config, seed) == [] and train_mismatches(run, config) == []
    assert sequence_mismatches(folder, _config(144), seed)  # another K is another AffSeq
    results = json.loads((run / "evaluation" / "results.json").read_text())
    cases = {c["name"] for c in results["cases"]}
    assert {"AffSeq", "AffSeq-I:0.5"} <= cases  # unfiltered, and the grasp filter on top of it
    assert (run / "labels" / "AffSeq.npz").is_file() and (run / "maps" / "AffSeq.npz").is_file()
    again = run_pipeline(config, runs_dir=tmp_path, workers=1, progress=False, log=lambda _: None)
    assert again.stages["train"] == "skipped"
