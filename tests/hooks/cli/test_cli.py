"""The ``gam`` command's one error wrapper and its config-derived flags."""

from __future__ import annotations

from pathlib import Path

import pytest

from domains.hooks.cli import build_parser, main
from domains.hooks.experiments.config import EvaluateSection, RunConfig
from domains.hooks.grasping.collect_options import CollectOptions
from domains.hooks.grasping.split import SplitConfig


def _one_error_line(capsys: pytest.CaptureFixture[str], command: str) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"gam {command}: ")
    assert "Traceback" not in err and "https://" not in err
    return lines[0]


def test_bad_flag_value_is_one_line_naming_field_value_and_bound(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--grasps", "0", "--no-progress"]) == 2
    line = _one_error_line(capsys, "run")
    assert "grasps = 0" in line and ">= 1" in line


def test_collect_onto_a_path_that_cannot_be_a_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["collect", "--task", "3C", "--grasps", "1", "--out", str(blocker / "x"),
                 "--no-progress"]) == 2
    line = _one_error_line(capsys, "collect")
    assert str(blocker / "x") in line and "Not a directory" in line


def test_render_domain_error_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["render", "--task", "2C", "--episode", str(tmp_path / "e.png"),
                 "--actions", "bogus"]) == 2
    assert "bogus" in _one_error_line(capsys, "render")


def test_render_onto_a_path_that_cannot_be_a_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["render", "--task", "2C", "--out", str(blocker / "x")]) == 2
    assert "Not a directory" in _one_error_line(capsys, "render")


def _defaults(command: str) -> dict[str, object]:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    parser = sub.choices[command]  # type: ignore[attr-defined]
    return {a.dest: a.default for a in parser._actions}


def test_collect_flags_default_to_the_configs() -> None:
    d = _defaults("collect")
    for name in CollectOptions.model_fields:
        assert d[name] == CollectOptions.model_fields[name].default
    assert d["train"] == SplitConfig.model_fields["train"].default
    assert d["validation"] == SplitConfig.model_fields["validation"].default
    assert d["split_seed"] == SplitConfig.model_fields["seed"].default


def test_run_flags_leave_the_config_defaults_in_charge() -> None:
    d = _defaults("run")
    assert all(d[k] is None for k in ("name", "task", "grasps", "seed", "n_seeds"))
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    text = sub.choices["run"].format_help()  # type: ignore[attr-defined]
    assert f"(default {RunConfig.model_fields['grasps'].default})" in text
    assert f"(default {EvaluateSection.model_fields['n_seeds'].default})" in text


def test_one_default_for_split_and_grasps_per_scene() -> None:
    """The run's collect section and the collection config share their defaults."""
    from domains.hooks.grasping.collect import CollectConfig

    section = RunConfig().collect
    cc = CollectConfig(task="3C")
    assert section.split_config(cc.split.seed) == cc.split
    for name in CollectOptions.model_fields:
        assert getattr(section, name) == getattr(cc, name)


def test_the_paper_scale_plan_runs(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """``RunConfig.at_scale`` on the code path a user takes (a double ``@classmethod`` on it
    raised TypeError on Python 3.13); nothing is run or written."""
    assert main(["run", "--scale", "paper", "--plan", "--workers", "64", "--runs-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "250,000 TAGs" in out and "2,000,000 steps x 3 seed(s)" in out and "nothing was run" in out
    assert RunConfig.at_scale("paper", grasps=1000).grasps == 1000
    assert list(tmp_path.iterdir()) == []


def test_a_bug_keeps_its_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only the library's typed errors and OS errors become one line; anything else is a bug."""
    import domains.hooks.cli.run as run_command

    def broken(args: object) -> int:
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(run_command, "run", broken)
    with pytest.raises(ZeroDivisionError, match="a bug"):
        main(["run", "--no-progress"])
