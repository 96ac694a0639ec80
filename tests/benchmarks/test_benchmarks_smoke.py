"""Every benchmark runs (tiny ``--smoke`` sizes) in the suite, so none can rot; one named alone
runs alone. Nothing here is about speed: the figures of a smoke run mean nothing."""

from __future__ import annotations

import pytest

from domains.hooks.benchmarks import BENCHMARKS, Figure, at_least, format_table, load, run_suite
from domains.hooks.cli import main


@pytest.mark.slow
def test_the_suite_prints_one_table_with_every_benchmark(capsys, monkeypatch):
    """Every benchmark runs once, in the suite: a benchmark that raises is a FAILED row and a
    non-zero exit (the test below), so the exit status 0 says each one ran."""
    import domains.hooks.benchmarks as suite

    calls: list[str] = []
    real = suite.load
    monkeypatch.setattr(suite, "load", lambda n: calls.append(n) or real(n))
    assert main(["bench", "--smoke"]) == 0
    out = capsys.readouterr().out
    assert calls == list(BENCHMARKS)
    assert "cpu: " in out and "mujoco 4.0.1" in out
    table = out[out.index("bench  "):]
    for name in BENCHMARKS:
        assert f"\n{name} " in table
    assert "FAILED" not in out
    for figure in ("env.step (gymnasium.make) / bare mj_step replay", "collection, 2 local workers / 1",
                   "MAP scoring (predict", "one filtering decision over 10 TAGs"):
        assert figure in table


def test_unknown_benchmark_is_one_clear_line(capsys):
    assert main(["bench", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gam bench: unknown benchmark 'nope'; available: sim, collect") and err.count("\n") == 1
    with pytest.raises(KeyError, match="unknown benchmark 'nope'"):
        load("nope")


def test_table_marks_missed_targets():
    figures = [at_least("x", "fast", 0.97, 0.95), at_least("x", "slow", 0.5, 0.8), Figure("x", "none", None)]
    lines = format_table(figures).splitlines()
    assert lines[2].split()[-1] == "yes" and lines[3].split()[-1] == "NO" and lines[4].split()[2] == "-"


def test_a_benchmark_named_alone_runs_alone(capsys, monkeypatch):
    import domains.hooks.benchmarks as suite

    calls: list[str] = []
    real = suite.load
    monkeypatch.setattr(suite, "load", lambda n: calls.append(n) or real(n))
    assert main(["bench", "intents", "--smoke"]) == 0
    assert calls == ["intents"] and "IntentFilter.accept" in capsys.readouterr().out  # its own report


def test_run_suite_runs_only_the_names_given(monkeypatch):
    import domains.hooks.benchmarks as suite

    calls: list[str] = []
    real = suite.load
    monkeypatch.setattr(suite, "load", lambda n: calls.append(n) or real(n))
    got = run_suite(["intents"], smoke=True, log=lambda _: None)
    assert calls == ["intents"] and got and {f.bench for f in got} == {"intents"}


@pytest.mark.slow
def test_a_failing_benchmark_is_a_failed_row_and_a_nonzero_exit(monkeypatch, capsys):
    import types

    import domains.hooks.benchmarks as suite

    broken = types.SimpleNamespace(summary=lambda smoke: 1 / 0)
    monkeypatch.setattr(suite, "BENCHMARKS", {"intents": "domains.hooks.benchmarks.intents", "broken": "x"})
    real = suite.load
    monkeypatch.setattr(suite, "load", lambda n: broken if n == "broken" else real(n))
    assert main(["bench", "--smoke"]) == 1
    out = capsys.readouterr().out
    assert any(line.split()[:2] == ["broken", "FAILED"] for line in out.splitlines()) and "ZeroDivisionError" in out and out.rstrip().endswith("FAILED: broken")
    with pytest.raises(ZeroDivisionError):
        run_suite(["broken"], smoke=True, log=lambda _: None)
