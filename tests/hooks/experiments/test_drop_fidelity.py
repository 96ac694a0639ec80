"""``gam study drops``: rollouts of one CM policy under changed grippers, on a finished run."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.drop_fidelity import DropsResults, GripperSetting, study_drops
from domains.hooks.experiments.measurements import MEASUREMENT_INDEX
from tests.hooks.tiny_run import tiny_run


def test_the_default_gripper_repeats_the_labels_and_a_feeble_grip_drops_the_hook(tmp_path: Path) -> None:
    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run)
    settings = (GripperSetting("default", {}),
                GripperSetting("slippery", {"pad_friction": (0.01, 0.005, 0.0001)}))
    res = study_drops(run, policy="CM", settings=settings, n_tags=20, progress=False)
    rows = np.asarray(res.rows)
    assert rows.size >= 2
    # the trained agent is deterministic and labelled once: the default gripper repeats its labels
    labels = AffordanceDataset.load(run / "labels" / "CM.npz")
    at = {int(r): i for i, r in enumerate(labels.extras["row"])}
    y = np.asarray(labels.Y)[[at[int(r)] for r in rows]]
    default, slippery = res.settings
    np.testing.assert_array_equal(default.outcomes["success"], y[:, MEASUREMENT_INDEX["success"]])
    np.testing.assert_array_equal(default.outcomes["drop"], y[:, MEASUREMENT_INDEX["drop"]])
    # 2 pads x 20 N x 0.01 hold about the 0.39 N a C-hook weighs: no hook comes up, and the
    # fingers, closing on what slipped out, report drops the default gripper does not have
    assert slippery.success.percent == 0.0 and slippery.success.ci95.contains(0.0)
    assert slippery.drop.k >= max(1, rows.size // 2) > default.drop.k
    assert slippery.overrides == {"pad_friction": [0.01, 0.005, 0.0001]}
    assert DropsResults.load(run / "drops" / "drops.json") == res  # the file holds the record
    assert json.loads((run / "drops" / "drops.json").read_text())["settings"][1]["drop"]["k"] == slippery.drop.k
    assert "| slippery |" in (run / "drops" / "drops.md").read_text()
    assert (run / "drops" / "drops.png").stat().st_size > 0


def test_bad_settings_fail_before_any_rollout(tmp_path: Path) -> None:
    _root, summary = tiny_run()
    with pytest.raises(InvalidConfigError, match="not GripperConfig fields"):
        study_drops(summary.folder.root, settings=(GripperSetting("x", {"grip_newtons": 3.0}),), progress=False)
    with pytest.raises(InvalidConfigError, match="SLM"):
        study_drops(summary.folder.root, policy="SLM", progress=False)


def test_on_a_grip_force_run_every_setting_overrides_the_runs_grip(tmp_path: Path) -> None:
    from tests.hooks.tiny_run import grip_run

    run = grip_run(tmp_path, 0.5, keep_agents=True)  # 0.5 N per finger: the default is 20
    settings = (GripperSetting("default", {}), GripperSetting("no guard", {"max_force": 1e4}))
    res = study_drops(run, policy="RandomCM", settings=settings, n_tags=20, progress=False)
    assert res.run_gripper == {"grip_force": 0.5}
    assert res.default_gripper["grip_force_n"] == 0.5 and res.default_gripper["hold_n"] == 1.0
    assert [s.hold_n for s in res.settings] == [1.0, 1.0]
    # the same TAGs and rollout seed under the default gripper hold what the run's grip drops
    default = tmp_path / "default"
    shutil.copytree(tiny_run()[1].folder.root, default, symlinks=True)
    held = study_drops(default, policy="RandomCM", settings=settings[:1], n_tags=20, progress=False)
    assert held.rows == res.rows and held.run_gripper == {}
    assert res.settings[0].drop.k > held.settings[0].drop.k
