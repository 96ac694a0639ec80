"""The study registry: each study's flags come from its typed configuration, and every study
takes --backend."""

from __future__ import annotations

import argparse

import pytest

from domains.hooks.cli import build_parser, main
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.studies import STUDIES, AgentsStudyConfig, DropsStudyConfig, Study


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    return next(a.choices for a in parser._actions if isinstance(a, argparse._SubParsersAction))


def _flags(study: str) -> set[str]:
    """The option strings of ``gam study <study>``."""
    parser = _subcommands(_subcommands(build_parser())["study"])[study]
    return {s for a in parser._actions for s in a.option_strings}


def test_every_study_is_registered_with_its_own_flags_and_the_executor_ones() -> None:
    assert STUDIES.names == ("agents", "signal", "scale", "drops")
    for study in STUDIES:
        flags = _flags(study.name)
        wanted = {"--" + n.replace("_", "-") for n in study.config.model_fields}
        assert flags == wanted | {"-h", "--help", "--run", "--workers", "--backend", "--address", "--no-progress"}
    assert "--tags" not in _flags("agents") and "--steps" not in _flags("drops")  # a flag means one thing


def test_the_fingerprint_is_the_configurations() -> None:
    agents = STUDIES["agents"]
    base = agents.fingerprint(AgentsStudyConfig())
    assert base == agents.fingerprint(AgentsStudyConfig(seeds=(0, 1, 2)))
    assert base != agents.fingerprint(AgentsStudyConfig(seeds=(0, 1)))
    with pytest.raises(InvalidConfigError, match="takes a AgentsStudyConfig"):
        agents.fingerprint(DropsStudyConfig())
    with pytest.raises(InvalidConfigError, match="unknown study 'everything'; expected one of agents"):
        STUDIES["everything"]
    assert isinstance(agents, Study) and agents.output == "study-agents"


def test_a_flag_of_another_study_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["study", "agents", "--run", "runs/r", "--tags", "5"])
    assert exc.value.code == 2 and "--tags" in capsys.readouterr().err


def test_a_value_the_configuration_refuses_names_its_flag(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "drops", "--run", "runs/r", "--policies", "RandomCM,CM"]) == 2
    err = capsys.readouterr().err
    assert "one policy at a time" in err and "gam study drops" in err
    assert main(["study", "agents", "--run", "runs/r", "--random-rollouts", "0"]) == 2
    assert "--random-rollouts 0" in capsys.readouterr().err
