"""``gam run --task all``: one pipeline per task, one table across tasks."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.multi_task import folder_name, parse_tasks, run_tasks
from tests.hooks.tiny_run import tiny_config, tiny_run


def test_parse_tasks() -> None:
    assert parse_tasks("all") == ["2C", "3C", "4C", "3C+", "3S"]
    assert parse_tasks(" 3S,2C ") == ["3S", "2C"]
    for bad in ("2C,2C", "5C", ",", "2C,3c"):
        with pytest.raises(InvalidConfigError, match="distinct names among"):
            parse_tasks(bad)
    assert folder_name("paper", "3C+") == "paper-3Cplus"


def test_run_tasks_resumes_each_task_folder_and_tabulates_their_reports(tmp_path: Path) -> None:
    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny-2C")  # the tiny run is the 2C task of run "tiny"
    logs: list[str] = []
    out = run_tasks(tiny_config(), ["2C"], runs_dir=tmp_path, progress=False, log=logs.append)
    assert set(out["2C"].stages.values()) == {"skipped"}
    table = json.loads((tmp_path / "tiny" / "summary.json").read_text())
    report = json.loads((tmp_path / "tiny-2C" / "report" / "results.json").read_text())
    cases = report["evaluation"]["cases"]
    assert table["cases"] == [c["name"] for c in cases] and table["folders"] == {"2C": "tiny-2C"}
    for c in cases:
        assert table["table"]["2C"][c["name"]]["success_pct"] == c["success_pct"]
    md = (tmp_path / "tiny" / "summary.md").read_text()
    first = cases[0]
    cell = f"{first['success_pct']:.1f} [{first['success_ci'][0]:.1f}, {first['success_ci'][1]:.1f}]"
    assert f"| {first['name']} | {cell} |" in md
