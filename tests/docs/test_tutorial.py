"""docs/tutorial.md and docs/tutorial-continuous.md are executed block by block; their claims are
checked on what the code computed, and each user program stays within 40 lines."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

DOCS = Path(__file__).resolve().parents[2] / "docs"
PROBLEM = "# The problem's own"  # first line of the blocks that hold the problem's own policy and measurement
MAX_USER_LINES = 40


def _blocks(name: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (DOCS / name).read_text(), flags=re.S)


def user_program_lines(name: str) -> int:
    """Non-blank, non-comment lines of the tutorial's code outside the problem's own functions."""
    return sum(1 for block in _blocks(name) if not block.startswith(PROBLEM)
               for line in block.splitlines() if line.strip() and not line.strip().startswith("#"))


def _run(name: str, where: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    monkeypatch.chdir(where)  # the figures are written to the working folder
    ns: dict[str, Any] = {"__name__": "tutorial"}
    exec(compile("\n".join(_blocks(name)), str(DOCS / name), "exec"), ns)
    return ns


@pytest.mark.parametrize("name", ["tutorial.md", "tutorial-continuous.md"])
def test_each_user_program_is_at_most_40_lines(name: str) -> None:
    assert any(b.startswith(PROBLEM) for b in _blocks(name))
    assert 10 < user_program_lines(name) <= MAX_USER_LINES


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:the labels of .* are mostly rollout noise")
def test_frozenlake_tutorial_runs_and_its_claims_hold(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ns = _run("tutorial.md", tmp_path, monkeypatch)
    rule, report = ns["rule"], ns["report"]
    # held-out states come from other episodes than the training states
    assert not {s.group for s in ns["train"]} & {s.group for s in ns["test"]}
    assert rule.guarantee.passed and report.meets(rule.guarantee.target)
    assert report.rule_success.low > report.unfiltered_success.high  # where it acts, far above pi_hat's average
    assert 0.0 < report.coverage.estimate < 0.5
    assert (tmp_path / "lake-reliability.png").stat().st_size > 0


@pytest.mark.slow
def test_continuous_tutorial_meets_its_target_on_test_states(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gym = pytest.importorskip("gymnasium")
    try:
        gym.make("InvertedDoublePendulum-v5").close()
    except Exception as exc:  # gymnasium's MuJoCo envs need imageio: pip install "gymnasium[mujoco]"
        pytest.skip(f"Gymnasium's MuJoCo envs do not load: {exc}")
    ns = _run("tutorial-continuous.md", tmp_path, monkeypatch)
    rule, report = ns["rule"], ns["report"]
    assert not {s.group for s in ns["train"]} & ({s.group for s in ns["val"]} | {s.group for s in ns["test"]})
    assert rule.guarantee.passed and rule.guarantee.target == 0.9
    assert report.meets(0.9), report.table()  # the calibrated rule meets its target on the test states
    assert report.difference.low > 0.0  # and beats an unfiltered random force, paired by state
    survival = ns["survival"]  # as a shield, the rule keeps a random agent's poles up longer
    assert min(survival["random forces + rule"]) > max(survival["random forces"])
    for figure in ("pendulum-risk-coverage.png", "pendulum-reliability.png"):
        assert (tmp_path / figure).stat().st_size > 0
