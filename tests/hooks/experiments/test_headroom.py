"""``gam study headroom``: the constant sequences, RandomCM draws and the CM agent from the same
held-out TAGs of a finished run; its figures are those of its saved episodes, it resumes from its
chunk store, and a bad flag is one line."""

from __future__ import annotations

import csv
import shutil
from math import comb
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset
from affordance.archive import read_archive
from affordance.store import CHUNK_FORMAT
from domains.hooks.cli import main
from domains.hooks.experiments.headroom import HeadroomResults, study_headroom
from domains.hooks.experiments.measurements import MEASUREMENT_INDEX
from domains.hooks.rl.fixed_sequence import cm_action_names
from tests.hooks.tiny_run import tiny_run

K = 3


@pytest.fixture(scope="module")
def studied(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, HeadroomResults]:
    _root, summary = tiny_run()
    base = tmp_path_factory.mktemp("headroom")
    run = base / "tiny"
    shutil.copytree(summary.folder.root, run)
    out = base / "out"
    res = study_headroom(run, split="held-out", random_sequences=K, seed=4, output=out, progress=False)
    return run, out, res


def _episodes(out: Path) -> dict[str, dict[tuple[int, str], dict[str, float]]]:
    """episodes.csv as {set: {(row, sequence): {measure: value}}} (and the scenes under 'scene')."""
    by: dict[str, dict[tuple[int, str], dict[str, float]]] = {}
    with (out / "episodes.csv").open() as f:
        for r in csv.DictReader(f):
            by.setdefault(r["set"], {})[(int(r["row"]), r["sequence"])] = {
                "success": float(r["success"]), "drop": float(r["drop"]), "scene": float(r["scene"])}
    return by


@pytest.mark.slow
def test_the_figures_are_those_of_the_saved_episodes(studied: tuple[Path, Path, HeadroomResults]) -> None:
    run, out, res = studied
    assert HeadroomResults.load(out / "headroom.json") == res
    rows = list(res.rows)
    names = cm_action_names()
    ep = _episodes(out)
    assert len(ep["constant"]) == 12 * len(rows) and len(ep["random"]) == K * len(rows)
    assert len(ep["agent"]) == len(rows) and len(ep["perturbed"]) == 12 * len(rows)
    assert res.episodes == (12 + K + 1 + 12) * len(rows)
    C = np.array([[ep["constant"][(r, n)]["success"] for n in names] for r in rows])  # (t, 12)
    R = np.array([[ep["random"][(r, f"draw {j}")]["success"] for j in range(K)] for r in rows])  # (t, k)
    A = np.array([ep["agent"][(r, "CM")]["success"] for r in rows])
    Cd = np.array([[ep["constant"][(r, n)]["drop"] for n in names] for r in rows])
    Rd = np.array([[ep["random"][(r, f"draw {j}")]["drop"] for j in range(K)] for r in rows])
    scenes = np.array([ep["agent"][(r, "CM")]["scene"] for r in rows])

    def value(name: str) -> float | None:
        return res.row(name).success.value

    assert value(f"RandomCM ({K} draws per TAG)") == pytest.approx(100 * R.mean())
    assert res.row(f"RandomCM ({K} draws per TAG)").drop.value == pytest.approx(100 * Rd.mean())
    for a, n in enumerate(names):
        assert value(f"{n} x3") == pytest.approx(100 * C[:, a].mean()), n
    assert value("CM agent (greedy)") == pytest.approx(100 * A.mean())
    assert value("oracle over the 12 constant sequences") == pytest.approx(100 * C.max(axis=1).mean())
    assert value(f"oracle over the {K} random sequences") == pytest.approx(100 * R.max(axis=1).mean())
    m = C.sum(axis=1)  # the constants' oracle at K of 12, averaged over every K-subset
    at_k = np.mean([1 - comb(12 - int(i), K) / comb(12, K) for i in m])
    assert value(f"oracle over {K} of the 12 constant sequences (mean over subsets)") == pytest.approx(100 * at_k)
    every = np.concatenate([C, R, A[:, None]], axis=1)
    assert value("oracle over every sequence rolled") == pytest.approx(100 * every.max(axis=1).mean())
    assert res.row("CM agent (greedy)").success_vs_random.value == pytest.approx(100 * (A - R.mean(axis=1)).mean())
    # leave one scene out: each scene gets the constant best on the other scenes (success, then
    # fewer drops, then the lower index)
    def best(on: np.ndarray) -> int:
        return min(range(12), key=lambda a: (-C[on, a].mean(), Cd[on, a].mean(), a))

    assert len(set(scenes)) >= 2
    loso = [C[t, best(scenes != scenes[t])] for t in range(len(rows))]
    assert value("best constant, chosen leave-one-scene-out") == pytest.approx(100 * np.mean(loso))
    b = best(np.ones(len(rows), dtype=bool))
    assert value(f"best constant, chosen on these TAGs ({names[b]})") == pytest.approx(100 * C[:, b].mean())
    spread = next(s for s in res.spreads if s.sequences == "12 constant" and s.measure == "success")
    assert spread.all_zero.value == pytest.approx(100 * np.mean(C.max(axis=1) == 0))
    assert spread.all_one.value == pytest.approx(100 * np.mean(C.min(axis=1) == 1))
    share = next(s for s in res.shares if s.sequences == "12 constant" and s.measure == "success")
    total = ((C - C.mean()) ** 2).sum()
    if total > 0:
        assert share.tag.value == pytest.approx(100 * 12 * ((C.mean(axis=1) - C.mean()) ** 2).sum() / total)
    # from the perturbed grasps: the flips, and the recorded grasp's succeeding constants scored there
    P = np.array([[ep["perturbed"][(r, f"{n} p0")]["success"] for n in names] for r in rows])  # (t, 12)
    assert res.flips is not None and res.flips.value == pytest.approx(100 * np.mean(P != C))
    picks = np.where(C.max(axis=1, keepdims=True) > 0, C, 1.0)
    assert value("the recorded grasp's oracle picks, from perturbed grasps") == pytest.approx(
        100 * np.mean((P * picks).sum(axis=1) / picks.sum(axis=1)))
    assert value("oracle over the 12 constant sequences, from perturbed grasps") == pytest.approx(
        100 * P.max(axis=1).mean())
    # the agent is deterministic and labelled once: its episodes are the run's labels of these rows
    labels = AffordanceDataset.load(run / "labels" / "CM.npz")
    at = {int(r): i for i, r in enumerate(labels.extras["row"])}
    np.testing.assert_array_equal(A, np.asarray(labels.Y)[[at[r] for r in rows], MEASUREMENT_INDEX["success"]])
    assert "| oracle over the 12 constant sequences |" in (out / "headroom.md").read_text()
    assert (out / "headroom.png").stat().st_size > 0


@pytest.mark.slow
def test_a_rerun_rolls_out_only_the_missing_chunks(studied: tuple[Path, Path, HeadroomResults],
                                                   tmp_path: Path) -> None:
    run, out, res = studied
    again = tmp_path / "out"
    shutil.copytree(out, again)
    parts = sorted((again / "parts").glob("part-*.npz"))
    assert len(parts) == (12 + K + 1 + 12) * 2  # 6 held-out TAGs in chunks of 4 rows: two chunks per sequence
    gone = parts[::7]
    lost = sum(int(read_archive(p, expected_format=CHUNK_FORMAT, supported_versions=(1,))[1]["row"].size) for p in gone)
    for p in gone:
        p.unlink()
    redo = study_headroom(run, split="held-out", random_sequences=K, seed=4, output=again, progress=False)
    assert redo.episodes_rolled == lost > 0
    same = {k: v for k, v in redo.to_json().items() if k not in ("episodes_rolled", "seconds")}
    assert same == {k: v for k, v in res.to_json().items() if k not in ("episodes_rolled", "seconds")}
    assert (again / "episodes.csv").read_text() == (out / "episodes.csv").read_text()
    assert study_headroom(run, split="held-out", random_sequences=K, seed=4, output=again,
                          progress=False).episodes_rolled == 0


@pytest.mark.parametrize(("argv", "says"), [
    (["--split", "train"], "split must be one of test, validation, held-out"),
    (["--random-sequences", "0"], "--random-sequences 0"),
    (["--confidence", "1.5"], "--confidence 1.5"),
    (["--perturbations", "-1"], "--perturbations -1"),
    (["--agent", "nowhere/policy.npz"], "--agent 'nowhere/policy.npz': no such file"),
])
def test_a_bad_flag_is_one_line_and_writes_nothing(argv: list[str], says: str, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "r"
    (run / "tags").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    assert main(["study", "headroom", "--run", str(run), "--output", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gam") and says in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]  # refused before anything was written
