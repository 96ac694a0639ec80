"""The study registry: each study's flags come from its typed configuration, every study takes
--backend, refuses a bad value in one line naming its flag, reads the run's configuration, and
records its configuration and fingerprint (``study.json``)."""

from __future__ import annotations

import argparse
import json
import shutil
import typing
from pathlib import Path
from typing import Any

import pytest

import domains.hooks.experiments.agents_study as agents_study
from domains.hooks.cli import build_parser, main
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.studies import (
    STUDIES,
    AgentsStudyConfig,
    CostStudyConfig,
    DropsStudyConfig,
    FeaturesStudyConfig,
    Study,
)
from tests.hooks.tiny_run import tiny_config, tiny_run

OURS = ("agents", "signal", "scale", "drops", "tasks", "cross-task", "cost", "features")


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    return next(a.choices for a in parser._actions if isinstance(a, argparse._SubParsersAction))


def _flags(study: str) -> set[str]:
    """The option strings of ``gam study <study>``."""
    parser = _subcommands(_subcommands(build_parser())["study"])[study]
    return {s for a in parser._actions for s in a.option_strings}


COMMON = {"-h", "--help", "--run", "--workers", "--backend", "--address", "--no-progress"}


def test_every_study_is_registered_with_its_own_flags_and_the_executor_ones() -> None:
    assert STUDIES.names[:len(OURS)] == OURS
    for study in STUDIES:
        flags = _flags(study.name)
        wanted = {"--" + n.replace("_", "-") for n in study.config.model_fields}
        assert flags == wanted | COMMON, study.name
    assert "--tags" not in _flags("agents") and "--steps" not in _flags("drops")  # a flag means one thing
    assert _flags("features") - COMMON == {"--out", "--cells", "--extent", "--context-cells", "--context-extent",
                                           "--clip-low", "--clip-high"}
    # gam features is the features study under its old name: the same flags
    features = _subcommands(build_parser())["features"]
    assert {s for a in features._actions for s in a.option_strings} == _flags("features")


def test_the_fingerprint_is_the_configurations() -> None:
    agents = STUDIES["agents"]
    base = agents.fingerprint(AgentsStudyConfig())
    assert base == agents.fingerprint(AgentsStudyConfig(seeds=(0, 1, 2)))
    assert base != agents.fingerprint(AgentsStudyConfig(seeds=(0, 1)))
    assert base != agents.fingerprint(AgentsStudyConfig(steps=500))
    with pytest.raises(InvalidConfigError, match="takes a AgentsStudyConfig"):
        agents.fingerprint(DropsStudyConfig())
    with pytest.raises(InvalidConfigError, match="unknown study 'everything'; expected one of agents"):
        STUDIES["everything"]
    assert isinstance(agents, Study) and agents.output == "study-agents"
    features = STUDIES["features"]
    assert features.record(Path("runs/old"), FeaturesStudyConfig(out="runs/new")) == Path("runs/new/features/study.json")
    assert STUDIES["cost"].record(Path("runs/r"), CostStudyConfig()) == Path("runs/r/cost/study.json")


def test_a_flag_of_another_study_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["study", "agents", "--run", "runs/r", "--tags", "5"])
    assert exc.value.code == 2 and "--tags" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["study", "cost", "--run", "runs/r", "--sources", "2C"])
    assert exc.value.code == 2 and "--sources" in capsys.readouterr().err


def test_a_value_the_configuration_refuses_names_its_flag(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "drops", "--run", "runs/r", "--policies", "RandomCM,CM"]) == 2
    err = capsys.readouterr().err
    assert "one policy at a time" in err and "gam study drops" in err
    assert main(["study", "agents", "--run", "runs/r", "--random-rollouts", "0"]) == 2
    assert "--random-rollouts 0" in capsys.readouterr().err


BAD = {  # per study of ours: a value its configuration refuses, and what the one line says
    "agents": (["--steps", "0"], "--steps 0"),
    "signal": (["--tags", "0"], "--tags 0"),
    "scale": (["--agents-from", "runs/a", "--sizes", "0"], "--sizes 0"),
    "drops": (["--policies", "RandomCM,SLM"], "one policy at a time"),
    "tasks": (["--tasks", "2C,5C"], "5C"),
    "cross-task": (["--intents", "I:2"], "I:2"),
    "cost": (["--per-rollout", "-1"], "--per-rollout -1"),
    "features": (["--out", "runs/n", "--cells", "0"], "cells = 0"),
}


@pytest.mark.parametrize("name", OURS)
def test_each_study_refuses_a_bad_value_in_one_line(name: str, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    argv, says = BAD[name]
    assert main(["study", name, "--run", str(tmp_path / "r"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gam") and says in err[0], err
    assert not any(tmp_path.iterdir())  # refused before anything was written


def _numeric_field(config: Any) -> str | None:
    """The first field of a study configuration whose values are numbers (scalar or tuple)."""
    for name, info in config.model_fields.items():
        text = str(info.annotation)
        if ("int" in text or "float" in text) and "str" not in text and "bool" not in text:
            return typing.cast(str, name)
    return None


def test_every_registered_study_refuses_a_non_number_for_a_number_flag(capsys: pytest.CaptureFixture[str]) -> None:
    """Every study, registered by anyone: a non-number for its first numeric flag is one line
    naming the flag (argparse's exit 2)."""
    for study in STUDIES:
        name = _numeric_field(study.config)
        if name is None:
            continue
        flag = "--" + name.replace("_", "-")
        with pytest.raises(SystemExit) as exc:
            main(["study", study.name, "--run", "runs/r", flag, "x"])
        err = capsys.readouterr().err.strip().splitlines()
        assert exc.value.code == 2 and flag in err[-1], (study.name, err)


def test_agents_trains_a_missing_agent_with_the_runs_training_unless_a_flag_says(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """``gam study agents`` without --steps passes no override (the run's train.steps); the DQN
    configuration a missing agent gets is the run's train section with the flags' fields."""
    seen: list[dict[str, Any]] = []

    def fake(run: Path, **kw: Any) -> dict[str, Any]:
        seen.append(dict(kw["train_overrides"]))
        return {}

    monkeypatch.setattr(agents_study, "study_agents", fake)
    monkeypatch.setattr(agents_study, "format_agents_table", lambda r: "table")
    (tmp_path / "r" / "tags").mkdir(parents=True)
    assert main(["study", "agents", "--run", str(tmp_path / "r"), "--no-progress"]) == 0
    assert main(["study", "agents", "--run", str(tmp_path / "r"), "--steps", "123", "--eval-interval", "7"]) == 0
    assert seen == [{}, {"total_steps": 123, "eval_interval": 7}]
    recorded = json.loads((tmp_path / "r" / "study-agents" / "study.json").read_text())
    assert recorded["config"]["steps"] == 123 and recorded["fingerprint"] == STUDIES["agents"].fingerprint(
        AgentsStudyConfig(steps=123, eval_interval=7))

    config = tiny_config()
    run = config.train.dqn_config(4)
    assert agents_study._training(config, 4, {}) == run  # the run's 40 steps, not a study default
    assert run.total_steps == 40 and run.epsilon_decay_steps == 30
    changed = agents_study._training(config, 4, {"total_steps": 123, "n_envs": 2})
    assert (changed.total_steps, changed.n_envs, changed.epsilon_decay_steps, changed.seed) == (123, 2, 30, 4)
    with pytest.raises(InvalidConfigError, match="cannot set"):
        agents_study._training(config, 4, {"seed": 1})


def _cost_folder(tmp_path: Path, **changes: Any) -> Path:
    run = tmp_path / "r"
    (run / "tags").mkdir(parents=True)
    (run / "config.json").write_text(tiny_config(name="r", **changes).model_dump_json())
    (run / "tags" / "manifest.json").write_text(json.dumps({"feature_dim": 256}))
    return run


def test_cost_reads_the_runs_configuration_and_takes_measured_costs_unless_told(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from domains.hooks.experiments.cost import MEASURED_COSTS, RunCost

    run = _cost_folder(tmp_path, grasps=900)
    assert main(["study", "cost", "--run", str(run), "--workers", "3"]) == 0
    out = capsys.readouterr().out
    cost = json.loads((run / "cost" / "cost.json").read_text())
    assert cost["n_features"] == 12 + 256 and cost["workers"] == 3  # the MAP input of the run's TAGs
    assert cost["core_hours"]["collect"] == pytest.approx(900 * MEASURED_COSTS.per_tag / 3600)  # the run's grasps
    assert RunCost.from_json(cost).costs == MEASURED_COSTS
    assert "run 'r': task 2C, 900 TAGs" in out and "wall on 3 workers" in out
    assert main(["study", "cost", "--run", str(run), "--per-tag", "2.5", "--n-features", "100"]) == 0
    again = json.loads((run / "cost" / "cost.json").read_text())
    assert again["core_hours"]["collect"] == pytest.approx(900 * 2.5 / 3600) and again["n_features"] == 100
    assert again["core_hours"]["label"] == cost["core_hours"]["label"]  # the other costs are the measured ones
    assert json.loads((run / "cost" / "study.json").read_text())["config"]["per_tag"] == 2.5
    shutil.rmtree(run / "tags")  # cost needs the configuration only
    assert main(["study", "cost", "--run", str(run)]) == 0
    assert json.loads((run / "cost" / "cost.json").read_text())["n_features"] == 268
    capsys.readouterr()
    (run / "config.json").unlink()
    assert main(["study", "cost", "--run", str(run)]) == 2
    assert "no " in capsys.readouterr().err and "config.json" in capsys.readouterr().err + "config.json"


def test_the_studies_across_tasks_read_each_tasks_configuration(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """A task folder whose configuration is of another task is refused, before anything is
    written; a named task without a finished folder is named."""
    for task in ("2C", "3C"):
        folder = tmp_path / f"multi-{task}"
        (folder / "report").mkdir(parents=True)
        (folder / "report" / "results.json").write_text("{}")
        (folder / "config.json").write_text(tiny_config(name=f"multi-{task}").model_dump_json())  # task 2C both
    assert main(["study", "tasks", "--run", str(tmp_path / "multi")]) == 2
    assert "holds a run of task 2C, not 3C" in capsys.readouterr().err
    assert main(["study", "cross-task", "--run", str(tmp_path / "multi"), "--tasks", "2C,4C"]) == 2
    assert "no finished run of task(s) 4C" in capsys.readouterr().err
    assert main(["study", "cross-task", "--run", str(tmp_path / "multi"), "--tasks", "2C", "--sources", "3C"]) == 2
    assert "--sources 3C" in capsys.readouterr().err
    assert not (tmp_path / "multi").exists()


@pytest.mark.slow
def test_the_studies_across_tasks_on_the_tiny_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``gam study cross-task`` then ``gam study tasks`` on a multi-task run of one task (the
    tiny run as ``multi-2C``): the table holds the run's cases and the cross-task section."""
    from domains.hooks.experiments.cross_task import CrossTaskResults
    from domains.hooks.experiments.results import ReportResults

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "multi-2C", symlinks=True)
    run = tmp_path / "multi"
    assert main(["study", "cross-task", "--run", str(run), "--sources", "2C", "--intents", "I:0.5",
                 "--no-progress"]) == 0
    cross = CrossTaskResults.load(run / "cross_task.json")
    assert cross.sources == ("2C",) and set(cross.by_policy) == {"SLM", "CM"} and cross.intents == ("I:0.5",)
    assert "| 2C (source) |" in capsys.readouterr().out
    assert json.loads((run / "cross_task" / "study.json").read_text())["config"]["sources"] == ["2C"]
    assert main(["study", "tasks", "--run", str(run), "--no-progress"]) == 0
    table = json.loads((run / "summary.json").read_text())
    report = ReportResults.load(tmp_path / "multi-2C" / "report" / "results.json")
    assert table["cases"] == [c.name for c in report.evaluation.cases] and table["cross_task"] == "cross_task.json"
    assert table["configs"]["2C"] == dict(report.config)
    md = (run / "summary.md").read_text()
    assert "One MAP across tasks" in md and "| 2C (source) |" in md
    assert json.loads((run / "study.json").read_text())["study"] == "tasks"


@pytest.mark.slow
def test_features_on_the_tiny_run_is_gam_features(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from affordance import AffordanceDataset

    _root, summary = tiny_run()
    src = summary.folder.root
    out = tmp_path / "local"
    assert main(["study", "features", "--run", str(src), "--out", str(out), "--context-cells", "0",
                 "--no-progress"]) == 0
    assert "with 256 features" in capsys.readouterr().out
    manifest = json.loads((out / "tags" / "manifest.json").read_text())
    assert manifest["feature_dim"] == 256
    old, new = (AffordanceDataset.load(f / "labels" / "CM.npz") for f in (src, out))
    assert new.X.shape == (old.X.shape[0], 12 + 256) and (new.Y == old.Y).all()
    assert json.loads((out / "features" / "study.json").read_text())["config"]["context_cells"] == 0
    assert (out / "config.json").read_bytes() == (src / "config.json").read_bytes()
    assert main(["features", "--run", str(src), "--out", str(out), "--context-cells", "0", "--no-progress"]) == 0
    assert json.loads((out / "tags" / "manifest.json").read_text()) == manifest  # resumed: nothing changed
