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
from tests.hooks.tiny_run import tiny_run


def test_scale_study_relabels_with_the_runs_agents_and_nests_the_train_sets(tmp_path: Path) -> None:
    _root, summary = tiny_run()
    out = tmp_path / "scale"
    shutil.copytree(summary.folder.tags, out / "tags")
    res = study_scale(out, summary.folder.root, policies=("SLM", "CM"), sizes=(1, 2, 10_000), progress=False)
    for p in ("SLM", "CM"):  # the same TAGs, seed and agent: the run's own labels, rollout for rollout
        np.testing.assert_array_equal(AffordanceDataset.load(out / "labels" / f"{p}.npz").Y,
                                      AffordanceDataset.load(summary.folder.label_file(p)).Y)
        sizes = res["policies"][p]["sizes"]
        assert [r["size"] for r in sizes] == [1, 2]  # 10,000 train TAGs do not exist: left out
        assert sizes[0]["n_train"] <= sizes[1]["n_train"] and sizes[0]["n_train"] >= 1
        assert {"pose", "pose+latent", "gb:pose", "gb:pose+latent"} <= set(sizes[0])
        f = sizes[1]["filters"]  # deterministic policies: the test labels are the outcomes
        test = AffordanceDataset.load(out / "labels" / f"{p}.npz")
        test = test.subset(test.extras["split"] == 2)
        assert f["unfiltered"]["executed"] == len(test)
        assert f["unfiltered"]["successes"] == round(float(test.Y[:, 0].sum()))
        assert f["I:0.8"]["executed"] + f["I:0.8"]["discarded"] == len(test)
    assert json.loads((out / "scale" / "scale.json").read_text())["agents_from"] == summary.folder.root.name
    assert (out / "scale" / "scale.png").read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(InvalidConfigError, match="not among"):
        study_scale(out, summary.folder.root, policies=("XX",), progress=False)
