"""FixedCM: the constant CM sequence policy, its file, the search that chooses it (on the train
TAGs alone) and its wiring into the train stage and ``gam run``."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from affordance import BaselinePolicy, Measurement, estimate_consequences
from affordance.errors import DatasetIntegrityError
from affordance.execution import ExecutorOptions
from affordance.policies import is_deterministic
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments import fixed_search
from domains.hooks.experiments.config import RunConfig
from domains.hooks.experiments.labels import TAGTable
from domains.hooks.rl.baselines import make_policy
from domains.hooks.rl.fixed_sequence import (
    FixedSearchConfig,
    FixedSequence,
    FixedSequenceError,
    cm_action_names,
    fixed_sequence_dir,
    parse_sequence,
    search_sequence,
)
from tests.hooks.tiny_run import tiny_config, tiny_run

# -- the policy and its file -------------------------------------------------------------------


def test_the_policy_plays_its_sequence_and_starts_over_at_each_episode():
    pol = FixedSequence(["+rx", "-y", 11])
    assert isinstance(pol, BaselinePolicy) and is_deterministic(pol) and pol.name == "FixedCM"
    assert pol.sequence == (6, 3, 11) and pol.action_names == ("+rx", "-y", "-rz")
    rng = np.random.default_rng(0)
    assert [pol.act(None, rng) for _ in range(3)] == [6, 3, 11]
    with pytest.raises(FixedSequenceError, match="asked for action 4 of an episode, its sequence has 3"):
        pol.act(None, rng)
    pol.start_episode()
    assert pol.act(None, rng) == 6
    assert "+rx/-y/-rz" in repr(pol) and "[6, 3, 11]" in repr(pol)
    with pytest.raises(InvalidConfigError, match=r"'\+q' is neither an index 0\.\.11 nor one of"):
        parse_sequence("+rx,+q")
    with pytest.raises(InvalidConfigError, match="12 is neither"):
        FixedSequence([12])
    assert parse_sequence("6, +rz") == (6, 10)


def test_the_policy_round_trips_through_its_file_and_a_damaged_file_is_refused(tmp_path: Path):
    path = FixedSequence("+rz,+rz,-x", meta={"seed": 4, "search": {"episodes": 9}}).save(tmp_path / "policy.npz")
    back = make_policy("FixedCM", agent_path=str(path))  # what labelling and evaluation load
    assert isinstance(back, FixedSequence)
    assert back.sequence == (10, 10, 1) and back.name == "FixedCM"
    assert back.meta == {"actions": "CM", "observation": "world", "seed": 4, "search": {"episodes": 9}}
    assert FixedSequence.load(path, name="Other").name == "Other"
    # a hand-edited sequence in the manifest fails the archive's digest
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    manifest = json.loads(members["manifest.json"])
    manifest["sequence"] = [0, 0, 0]
    members["manifest.json"] = json.dumps(manifest).encode()
    edited = tmp_path / "edited.npz"
    with zipfile.ZipFile(edited, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
    with pytest.raises(FixedSequenceError) as err:
        FixedSequence.load(edited)
    assert isinstance(err.value.__cause__, DatasetIntegrityError)
    with pytest.raises(InvalidConfigError, match="FixedCM is searched by the train stage"):
        make_policy("FixedCM")


class _EarlyEndSim:
    """A rollout simulator whose episodes end after ``state`` policy actions (1 to 3), recording them."""

    def __init__(self) -> None:
        self.episodes: list[list[int]] = []

    def reset_to(self, state: Any, rng: np.random.Generator) -> None:
        self.left = int(state)
        self.episodes.append([])

    def step(self, action: Any) -> tuple[None, bool]:
        if action != "grasp":
            self.episodes[-1].append(int(action))
            self.left -= 1
        return None, self.left <= 0

    def measure(self) -> dict[str, float]:
        return {"success": float(self.episodes[-1] == [4, 5, 6])}


def test_every_core_rollout_starts_the_sequence_over_even_after_an_episode_that_ended_early():
    sim = _EarlyEndSim()
    estimate_consequences(sim, FixedSequence([4, 5, 6]), [1, 3, 2, 3], ["grasp"] * 4, lambda s, a: [0.0],
                          [Measurement(name="success", kind="probability")], n_rollouts=1, seed=0, progress=False)
    assert sim.episodes == [[4], [4, 5, 6], [4, 5], [4, 5, 6]]


# -- the search ----------------------------------------------------------------------------------


def _separable(best: tuple[int, ...], noise_rows: bool = False) -> Any:
    """A fake evaluator whose success is known: each position adds 0.3 when it holds ``best``'s
    action there and 0.02 * a otherwise (so a non-best action is never better than the best);
    drop and NGOM are constant. Records every call."""
    calls: list[tuple[list[tuple[int, ...]], np.ndarray]] = []

    def score(seqs: list[tuple[int, ...]], rows: np.ndarray) -> np.ndarray:
        calls.append((list(seqs), np.asarray(rows)))
        out = []
        for s in seqs:
            v = sum(0.3 if a == b else 0.02 * a / 12 for a, b in zip(s, best, strict=True))
            out.append([v, 0.0, 0.01])
        return np.asarray(out)

    score.calls = calls  # type: ignore[attr-defined]
    return score


def test_the_search_finds_the_known_best_sequence_of_a_fake_evaluator():
    for best in [(6, 6, 6), (7, 2, 10), (0, 11, 0)]:
        score = _separable(best)
        res = search_sequence(score, np.arange(100), config=FixedSearchConfig(tags=10, confirm_tags=20),
                              seed=1, names=cm_action_names())
        assert res.sequence == best
        assert res.names == tuple(cm_action_names()[a] for a in best)
        assert res.success == pytest.approx(0.9)
        # its cost is on record: every scored (sequence, row set) once, one episode per row
        assert res.episodes == sum(len(seqs) * rows.size for seqs, rows in score.calls)
        assert len(res.table) == sum(len(seqs) for seqs, _ in score.calls)
        assert len({(r["rows"], tuple(r["sequence"])) for r in res.table}) == len(res.table)


def test_the_search_scores_twelve_repeats_first_and_stops_when_a_round_changes_nothing():
    score = _separable((3, 3, 3))
    res = search_sequence(score, np.arange(50), config=FixedSearchConfig(tags=8, rounds=5, confirm_tags=0), seed=0)
    assert score.calls[0][0] == [(a, a, a) for a in range(12)]
    stages = [r["stage"] for r in res.table]
    assert stages.count("repeat") == 12 and stages.count("coordinate 1") == 33
    assert "coordinate 2" not in stages and "confirm" not in stages  # (3,3,3) already optimal: round 1 changes nothing
    assert res.episodes == 45 * 8 and res.confirm_rows == ()


def test_the_confirmation_rows_overrule_a_lucky_screening_winner():
    # on the screening rows 0/0/0 looks best (0.9 against 5/5/5's 0.8); on every other row it fails
    screen: list[frozenset[int]] = []

    def score(seqs: list[tuple[int, ...]], rows: np.ndarray) -> np.ndarray:
        if not screen:
            screen.append(frozenset(rows.tolist()))
        lucky = 0.9 if frozenset(rows.tolist()) == screen[0] else 0.0
        return np.asarray([[{(0, 0, 0): lucky, (5, 5, 5): 0.8}.get(s, 0.1), 0.0, 0.0] for s in seqs])

    cfg = FixedSearchConfig(tags=10, rounds=1, finalists=2, confirm_tags=30)
    res = search_sequence(score, np.arange(40), config=cfg, seed=0)
    assert set(res.screen_rows) == screen[0] and set(res.screen_rows).isdisjoint(res.confirm_rows)
    assert res.sequence == (5, 5, 5) and res.success == pytest.approx(0.8)
    screen.clear()
    res = search_sequence(score, np.arange(40), config=cfg.model_copy(update={"confirm_tags": 0}), seed=0)
    assert res.sequence == (0, 0, 0)  # no confirmation: the screening winner


def test_the_search_is_deterministic_for_a_seed_and_its_rows_depend_on_the_seed():
    def noisy(seqs: list[tuple[int, ...]], rows: np.ndarray) -> np.ndarray:  # success differs per row
        out = []
        for s in seqs:
            v = np.mean([((r * 7 + 3 * sum(s) + s[0]) % 11) / 10 for r in rows])
            out.append([v, 0.0, 0.0])
        return np.asarray(out)

    cfg = FixedSearchConfig(tags=6, confirm_tags=6)
    a = search_sequence(noisy, np.arange(200), config=cfg, seed=3)
    b = search_sequence(noisy, np.arange(200), config=cfg, seed=3)
    c = search_sequence(noisy, np.arange(200), config=cfg, seed=4)
    assert a == b
    assert a.screen_rows != c.screen_rows
    assert set(a.screen_rows) | set(a.confirm_rows) <= set(range(200))


def test_the_search_passes_only_the_given_rows_to_the_evaluator():
    score = _separable((1, 2, 3))
    rows = np.array([3, 8, 9, 20, 21, 40])
    res = search_sequence(score, rows, config=FixedSearchConfig(tags=4, confirm_tags=10), seed=2)
    seen = np.concatenate([r for _, r in score.calls])
    assert set(seen.tolist()) == set(rows.tolist())  # all of them (4 screen + 2 confirm), nothing else
    assert len(res.screen_rows) == 4 and len(res.confirm_rows) == 2
    with pytest.raises(InvalidConfigError, match="got no rows"):
        search_sequence(score, [], seed=0)


# -- the train stage's search on a run's TAGs ------------------------------------------------------


def _fake_table(n: int = 30) -> TAGTable:
    splits = np.repeat(np.array([0, 1, 2], dtype=np.int8), n // 3)  # rows 0-9 train, 10-19 validation, 20-29 test
    return TAGTable(path=Path("tags"), task="2C", dataset_seed=0, scene_ids=np.arange(n) // 2,
                    hooks=np.zeros(n, int), states=np.zeros((n, 4)), inputs=np.zeros((n, 5)), splits=splits,
                    scene_states={})


def _fixed_config(**fixed: int) -> RunConfig:
    return tiny_config(train={"agents": ["FixedCM"], "steps": 10, "fixed": {"tags": 6, "rounds": 1,
                                                                          "confirm_tags": 4, "chunk_rows": 4,
                                                                          **fixed}},
                       label={"policies": ["SLM", "RandomCM", "FixedCM"],
                              "rollouts": {"SLM": 1, "RandomCM": 1, "FixedCM": 1}},
                       evaluate={"n_seeds": 1, "intents": {"RandomCM": ["I:0.5"]}})


@pytest.fixture
def fake_rollouts(monkeypatch: pytest.MonkeyPatch) -> list[tuple[tuple[int, ...], list[int]]]:
    """The train stage's search with the TAG table and the episodes faked (in process): success
    1 for +ry/+ry/+ry (8, 8, 8) and on even rows for the rest; every (sequence, rows) recorded."""
    seen: list[tuple[tuple[int, ...], list[int]]] = []

    def run(self: Any, state: Any, item: Any) -> tuple[np.ndarray, np.ndarray]:
        seq, rows, _seed = item
        seen.append((tuple(seq), [int(r) for r in rows]))
        y = [[1.0 if tuple(seq) == (8, 8, 8) else float(r % 2 == 0), 0.0, 0.01 * sum(seq)] for r in rows]
        return np.asarray(rows), np.asarray(y)

    monkeypatch.setattr("domains.hooks.experiments.labels.load_tags", lambda path: _fake_table())
    monkeypatch.setattr(fixed_search.SequenceRolloutTask, "setup", lambda self: None)
    monkeypatch.setattr(fixed_search.SequenceRolloutTask, "run", run)
    return seen


def test_the_train_stage_search_rolls_out_train_tags_only_and_commits_its_folder(tmp_path: Path, fake_rollouts: Any):
    from domains.hooks.experiments.train_stage import train_agents, train_mismatches

    config = _fixed_config()
    seed = config.agent_seeds[0]
    assert train_mismatches(tmp_path, config) == [f"FixedCM-s{seed}: no policy.npz"]
    train_agents(tmp_path, config, ExecutorOptions(workers=1), progress=False)
    rows = {r for _, rs in fake_rollouts for r in rs}
    assert rows <= set(range(10))  # train rows only: validation (10-19) and test (20-29) never rolled out
    folder = fixed_sequence_dir(tmp_path, seed)
    assert folder.name == f"FixedCM-s{seed}" and sorted(p.name for p in folder.iterdir()) == [
        "policy.npz", "search.csv", "search.json"]
    policy = FixedSequence.load(folder / "policy.npz")
    assert policy.sequence == (8, 8, 8) and policy.meta["search"]["success"] == 1.0
    summary = json.loads((folder / "search.json").read_text())
    assert summary["episodes"] == sum(len(rs) for _, rs in fake_rollouts) == 45 * 6 + 3 * 4
    assert summary["train_tags"] == 10 and set(summary["screen_rows"]) | set(summary["confirm_rows"]) == rows
    assert len((folder / "search.csv").read_text().splitlines()) == 1 + summary["scored"]
    assert train_mismatches(tmp_path, config) == []
    assert not (tmp_path / "agents" / ".staging").exists()
    fake_rollouts.clear()
    train_agents(tmp_path, config, ExecutorOptions(workers=1), progress=False)  # this configuration's: kept
    assert fake_rollouts == []
    other = _fixed_config(tags=5)
    assert any("search_config" in p for p in train_mismatches(tmp_path, other))


def test_an_interrupted_search_resumes_from_its_scores(tmp_path: Path, fake_rollouts: Any,
                                                      monkeypatch: pytest.MonkeyPatch):
    from domains.hooks.experiments.train_stage import train_agents

    config = _fixed_config()
    train_agents(tmp_path / "whole", config, ExecutorOptions(workers=1), progress=False)
    whole = len(fake_rollouts)
    expected = FixedSequence.load(fixed_sequence_dir(tmp_path / "whole", config.agent_seeds[0]) / "policy.npz")
    fake_rollouts.clear()
    calls = {"n": 0}
    real = fixed_search._Scorer.__call__

    def dies_after_two(self: Any, seqs: Any, rows: Any) -> Any:
        calls["n"] += 1
        if calls["n"] > 2:
            raise KeyboardInterrupt
        return real(self, seqs, rows)

    monkeypatch.setattr(fixed_search._Scorer, "__call__", dies_after_two)
    with pytest.raises(KeyboardInterrupt):
        train_agents(tmp_path / "cut", config, ExecutorOptions(workers=1), progress=False)
    first = len(fake_rollouts)
    monkeypatch.setattr(fixed_search._Scorer, "__call__", real)
    train_agents(tmp_path / "cut", config, ExecutorOptions(workers=1), progress=False)
    assert 0 < first < whole and len(fake_rollouts) == whole  # nothing rolled out twice
    again = FixedSequence.load(fixed_sequence_dir(tmp_path / "cut", config.agent_seeds[0]) / "policy.npz")
    assert (again.sequence, again.meta) == (expected.sequence, expected.meta)


def test_the_config_takes_fixedcm_only_with_its_search_and_leaves_the_default_fingerprints():
    with pytest.raises(InvalidConfigError, match=r"names agent 'FixedCM', which train\.agents"):
        tiny_config(label={"policies": ["SLM", "FixedCM"], "rollouts": {"SLM": 1, "FixedCM": 1}},
                    evaluate={"n_seeds": 1, "intents": {}})
    with pytest.raises(InvalidConfigError, match="tagz"):
        _fixed_config(tagz=3)
    assert "fixed" not in json.dumps(RunConfig().fingerprint("train"))
    assert tiny_config().fingerprint("train") == tiny_config(train={**tiny_config().train.model_dump(),
                                                                    "fixed": {}}).fingerprint("train")
    assert _fixed_config().fingerprint("train") != _fixed_config(tags=5).fingerprint("train")


# -- gam run with FixedCM ----------------------------------------------------------------------------


@pytest.mark.slow
def test_a_run_with_fixedcm_searches_on_train_tags_labels_evaluates_and_reports_it_beside_randomcm(tmp_path: Path):
    from domains.hooks.experiments.labels import load_tags
    from domains.hooks.experiments.pipeline import run_pipeline

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.tags, tmp_path / "tiny" / "tags")
    config = _fixed_config(tags=3, confirm_tags=2, finalists=2)
    done = run_pipeline(config, runs_dir=tmp_path, workers=1, progress=False, log=lambda _: None)
    assert set(done.stages.values()) == {"ran"}  # collect finds the copied shards done
    run = tmp_path / "tiny"
    seed = config.agent_seeds[0]
    search = json.loads((run / "agents" / f"FixedCM-s{seed}" / "search.json").read_text())
    table = load_tags(run / "tags")
    used = set(search["screen_rows"]) | set(search["confirm_rows"])
    assert used and used <= set(table.rows_of("train").tolist())
    labels = json.loads((run / "report" / "results.json").read_text())
    policies = [c["policy"] for c in labels["evaluation"]["cases"]]
    assert "FixedCM" in policies
    lines = (run / "report" / "table.md").read_text().splitlines()
    rows = [line.split(" | ")[0].lstrip("| ") for line in lines[2:]]
    assert rows.index("FixedCM") > rows.index("RandomCM")
    report = (run / "report" / "report.md").read_text()
    assert "## FixedCM" in report and "/".join(search["names"]) in report
