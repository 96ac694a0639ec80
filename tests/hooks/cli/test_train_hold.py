"""``gam train --hold``: the hook agents train with the authors' hold by default (as ``gam run``'s
episodes do), record it in their meta, and a folder resumes only with the hold it started with;
the same for ``--train-scenes``, the fraction of the train scenes it trains from."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import pytest

from domains.hooks.cli import main
from domains.hooks.rl.agent import DQNPolicy
from tests.hooks.tiny_run import tiny_run

_TINY = ["--steps", "12", "--learning-starts", "4", "--batch-size", "4", "--eval-interval", "12",
         "--eval-episodes", "1", "--checkpoint-interval", "12", "--hidden-sizes", "8", "--no-progress"]


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err, err
    return err


def _tiny_train(tmp_path: Path) -> tuple[Path, list[str]]:
    """A folder holding the tiny run's TAGs, and the ``gam train`` arguments of a tiny CM agent there."""
    _root, summary = tiny_run()
    run = tmp_path / "run"
    shutil.copytree(summary.folder.tags, run / "tags")
    return run, ["train", "--task", "2C", "--actions", "cm", "--out", str(run), *_TINY]


@pytest.mark.slow
def test_gam_train_holds_as_the_authors_by_default_records_it_and_resumes_only_with_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from domains.hooks.experiments.labels import RolloutJob, rollout_chunk

    run, base = _tiny_train(tmp_path)
    assert main([*base, "--seed", "0"]) == 0
    authors = DQNPolicy.load(run / "agents" / "CM-s0" / "policy.npz")
    assert authors.meta["hold"] == "authors"
    assert authors.meta["gripper"] == {"grip_force": 9.0, "pad_friction": [0.3, 0.005, 0.0001]}
    assert main([*base, "--seed", "1", "--hold", "firm"]) == 0
    firm = DQNPolicy.load(run / "agents" / "CM-s1" / "policy.npz")
    assert firm.meta["hold"] == "firm" and "gripper" not in firm.meta  # the default gripper, as before the option
    capsys.readouterr()
    # the rollouts of a run with the authors' hold build the agent's gripper: no transfer warning
    job = RolloutJob(str(run / "tags"), "2C", "CM", 0.15, 3, 1, 0, str(run / "agents" / "CM-s0" / "policy.npz"),
                     gripper=(("grip_force", 9.0), ("pad_friction", (0.3, 0.005, 0.0001))))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rollout_chunk(job, [0])
    # a folder resumes with its own hold only, and one trained before the option is the firm hold's
    assert main([*base, "--seed", "0", "--hold", "firm"]) == 2
    line = _one_error_line(capsys)
    assert "CM-s0 was started with the authors hold" in line and "--hold authors" in line
    assert main([*base, "--seed", "1"]) == 2
    assert "CM-s1 was started with the firm hold" in _one_error_line(capsys)
    config = run / "agents" / "CM-s1" / "config.json"
    data = json.loads(config.read_text())
    del data["meta"]["hold"]  # as gam train wrote it before the option
    config.write_text(json.dumps(data))
    assert main([*base, "--seed", "1"]) == 2 and "--hold firm" in _one_error_line(capsys)
    assert main([*base, "--seed", "1", "--hold", "firm"]) == 0  # finished: resumes at the end
    assert "resumed at 12" in capsys.readouterr().out
    # an agent of gam run's train stage records the authors' hold as its gripper overrides only:
    # it is the authors' hold, so gam train continues it
    config = run / "agents" / "CM-s0" / "config.json"
    data = json.loads(config.read_text())
    del data["meta"]["hold"]
    config.write_text(json.dumps(data))
    assert main([*base, "--seed", "0"]) == 0 and "resumed at 12" in capsys.readouterr().out
    assert main([*base, "--seed", "0", "--hold", "firm"]) == 2 and "--hold authors" in _one_error_line(capsys)


def test_hold_is_refused_where_no_recorded_grasp_is_held(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--env-id", "CartPole-v1", "--steps", "10", "--out", "o", "--hold", "firm"]) == 2
    assert "--hold is the hold after a recorded grasp" in _one_error_line(capsys)
    assert main(["train", "--task", "2C", "--actions", "cm", "--end-to-end", "--steps", "10", "--out", "o",
                 "--hold", "authors"]) == 2
    assert "--end-to-end" in _one_error_line(capsys)


@pytest.mark.slow
def test_gam_train_records_its_fraction_of_scenes_and_resumes_only_with_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run, base = _tiny_train(tmp_path)
    base = [*base, "--seed", "0"]
    assert main([*base, "--train-scenes", "0.5"]) == 0
    policy = DQNPolicy.load(run / "agents" / "CM-s0" / "policy.npz")
    assert policy.meta["train_scenes"] == 0.5 and policy.meta["train_scene_count"] == 1
    capsys.readouterr()
    assert main(base) == 2  # the folder started from half the scenes: not resumed from every one
    line = _one_error_line(capsys)
    assert "was started from --train-scenes 0.5" in line and "asks every train scene" in line
    assert main([*base, "--train-scenes", "0.5"]) == 0 and "resumed at 12" in capsys.readouterr().out

