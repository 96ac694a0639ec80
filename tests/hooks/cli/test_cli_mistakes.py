"""The command line's mistakes, systematically (as ``tests/affordance/test_damaged_files.py``
does for the core's files): every command, every kind of flag and file a user gets wrong.

Each case of :data:`CASES` runs as its own process (forked by ``cli_mistakes_driver``, which
imports the command line once for the whole table) in a temporary working folder with its own
``runs/``; the oracle, for every case: a non-zero exit, exactly one line on stderr, no
traceback, the line saying what the case expects it to say, and nothing created, changed or
deleted in the working folder outside the case's run folder (``writes``; most cases may write
nothing at all; a folder's ``.lock`` file, the lock's own record, is not counted). A few cases also run through the real ``gam`` entry point, and every float
field of every configuration model is checked to refuse NaN and infinity.

The ``why`` of a case names the item of issue 21's Why list it reproduces ("" for the cases
added beside them).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from affordance.locking import LOCK_NAME
from tests.hooks.tiny_run import tiny_config

ROOT = Path(__file__).resolve().parents[3]


@dataclass(frozen=True)
class Case:
    id: str
    argv: tuple[str, ...]
    says: tuple[str, ...] = ()  # substrings the one error line must contain
    files: tuple[tuple[str, bytes], ...] = ()  # written under the working folder first
    run_folder: bool = False  # runs/r/ holds a valid run's config.json (the tiny run's, named r)
    writes: str | None = None  # the one path (relative) under which the case may change anything
    why: str = ""


def _json(value: Any) -> bytes:
    return json.dumps(value).encode()


RUN = ("run", "--runs-dir", "runs", "--no-progress")
ON_R = (*RUN, "--name", "r", "--config", "runs/r/config.json")  # the existing run folder runs/r
HOLDER_FOLDER = "runs/r"

CASES: list[Case] = [
    # -- gam run: files given with --config, and the run folder's own files --------------------
    Case("run-config-not-utf8", (*RUN, "--config", "c.json"), ("not UTF-8", "c.json"),
         files=(("c.json", b'{"name": "caf\xe9"}'),), why="4: a non-UTF-8 --config"),
    Case("run-config-list", (*RUN, "--config", "c.json"), ("JSON list", "expected an object"),
         files=(("c.json", b"[1, 2]"),), why="4: a JSON list as --config"),
    Case("run-config-null", (*RUN, "--config", "c.json"), ("JSON null",),
         files=(("c.json", b"null"),), why="4: null as --config"),
    Case("run-config-not-json", (*RUN, "--config", "c.json"), ("cannot read run config",),
         files=(("c.json", b'{"name": '),)),
    Case("run-config-missing", (*RUN, "--config", "nowhere.json"), ("nowhere.json",)),
    Case("run-config-nan", (*RUN, "--config", "c.json"), ("map: mlp: learning_rate = nan", "finite"),
         files=(("c.json", b'{"map": {"learning_rate": NaN}}'),), why="5: NaN refused by every config field"),
    Case("run-config-dqn-infinity", (*RUN, "--config", "c.json"), ("learning_rate = inf", "finite"),
         files=(("c.json", b'{"train": {"dqn": {"learning_rate": Infinity}}}'),),
         why="5: --learning-rate inf fails only after training"),
    Case("run-config-is-a-folder", (*RUN, "--config", "cfg"), ("cannot read run config", "Is a directory"),
         files=(("cfg/x", b""),)),
    Case("run-config-negative-seed", (*RUN, "--config", "c.json"), ("seeds: collect = -1",),
         files=(("c.json", _json({"seeds": {"collect": -1, "split": 0, "train": 0, "labels": 0, "map": 0,
                                            "evaluate": [0, 1, 2]}})),)),
    Case("run-config-unknown-field", (*RUN, "--config", "c.json"), ("bogus", "unknown field"),
         files=(("c.json", b'{"bogus": 1}'),)),
    Case("run-folder-config-list", (*RUN, "--name", "r"), ("config.json", "JSON list", "delete"),
         files=(("runs/r/config.json", b"[]"),), why="4: a JSON list as the folder's config.json"),
    Case("run-folder-config-null", (*RUN, "--name", "r"), ("JSON null", "delete"),
         files=(("runs/r/config.json", b"null"),), why="4: null as the folder's config.json"),
    Case("run-status-list", ON_R, ("status.json", "delete it"), files=(("runs/r/status.json", b"[]"),),
         run_folder=True, why="4: a status.json that is a list"),
    Case("run-status-string", ON_R, ("status.json", "delete it"), files=(("runs/r/status.json", b'"done"'),),
         run_folder=True, why="4: a status.json that is a string"),
    Case("run-status-stage-string", ON_R, ("status.json", "'collect'", "delete it"),
         files=(("runs/r/status.json", b'{"collect": "done"}'),), run_folder=True,
         why='4: a status.json {"collect": "done"}'),
    Case("run-status-not-json", ON_R, ("status.json", "delete it"), files=(("runs/r/status.json", b"{"),),
         run_folder=True),
    Case("run-folder-in-use", ON_R, ("in use by process", "on host"), run_folder=True,
         why="2: a second process on a run folder in use"),
    Case("run-stage-without-inputs-leaves-no-folder", ("run", "--runs-dir", "fresh/runs", "--stages", "label",
                                                        "--no-progress"), ("needs stage 'collect'",)),
    Case("run-force-stage-without-inputs-keeps-the-tags", (*ON_R, "--seed", "4", "--force", "--stages", "label"),
         ("needs stage 'collect'",), run_folder=True,
         files=(("runs/r/status.json", _json({"collect": {"fingerprint": tiny_config(name="r").fingerprint("collect"),
                                                           "seconds": 1.0, "finished": 0.0}})),
                ("runs/r/tags/shard.npz", b"kept")),
         why="5: values checked before --force deletes anything"),
    # -- gam run: numbers ----------------------------------------------------------------------
    Case("run-grasps-zero", (*RUN, "--grasps", "0"), ("grasps = 0", ">= 1")),
    Case("run-grasps-negative", (*RUN, "--grasps", "-5"), ("grasps = -5",)),
    Case("run-grasps-not-int", (*RUN, "--grasps", "many"), ("--grasps", "'many'")),
    Case("run-seed-negative", (*RUN, "--seed", "-1"), ("seed = -1",)),
    Case("run-pad-friction-nan", (*RUN, "--pad-friction", "nan"), ("--pad-friction", "finite"),
         why="5: --pad-friction nan accepted"),
    Case("run-grip-force-inf", (*RUN, "--grip-force", "inf"), ("--grip-force", "finite"),
         why="5: --grip-force inf accepted"),
    Case("run-grip-force-negative", (*RUN, "--grip-force", "-1"), ("grip_force = -1",)),
    Case("run-hold-unknown", (*RUN, "--hold", "soft"), ("--hold", "'soft'", "authors", "firm")),
    Case("run-set-hold-unknown", (*RUN, "--set", "hold=soft"), ("hold", "'soft'")),
    Case("run-agent-seeds-zero", (*RUN, "--agent-seeds", "0"), ("seeds = 0",)),
    Case("run-n-seeds-zero", (*RUN, "--n-seeds", "0"), ("n_seeds = 0",)),
    # -- gam run --set SECTION.FIELD=VALUE ------------------------------------------------------
    Case("run-set-no-equals", (*RUN, "--set", "train.steps"), ("--set", "SECTION.FIELD=VALUE")),
    Case("run-set-empty-part", (*RUN, "--set", "train..steps=1"), ("--set", "SECTION.FIELD=VALUE")),
    Case("run-set-unknown-section", (*RUN, "--set", "trian.steps=1"), ("no field 'trian'", "train")),
    Case("run-set-unknown-field", (*RUN, "--set", "map.mlp.hiden_sizes=[8]"),
         ("map.mlp has no field 'hiden_sizes'", "hidden_sizes")),
    Case("run-set-unknown-dqn-field", (*RUN, "--set", "train.dqn.lr=0.1"),
         ("train.dqn has no field 'lr'", "learning_rate")),
    Case("run-set-into-a-value", (*RUN, "--set", "task.name=3C"), ("task is a value",)),
    Case("run-set-bad-value", (*RUN, "--set", "train.steps=many"), ("steps = 'many'", "integer")),
    Case("run-set-nan", (*RUN, "--set", "gripper.grip_force=NaN"), ("grip_force", "finite")),
    Case("run-set-bad-intent", (*RUN, "--set", 'evaluate.intents.CM=[{"type": "nope"}]'),
         ("intents['CM'][0]", "nope")),
    Case("run-set-bad-label", (*RUN, "--set", 'evaluate.intents.CM=["V:0.8"]'), ("V:0.8",)),
    Case("run-force-nan-keeps-the-folder", (*ON_R, "--force", "--pad-friction", "nan"), ("finite",),
         files=(("runs/r/tags/shard.npz", b"kept"), ("runs/r/agents/CM-s7/policy.npz", b"kept")),
         run_folder=True, why="5: values checked before --force deletes anything"),
    Case("run-force-bad-dqn-keeps-the-agents", (*RUN, "--name", "r", "--force", "--config", "c.json"),
         ("learning_rate = inf",),
         files=(("c.json", _json({**tiny_config(name="r").model_dump(mode="json"),
                                  "train": {"dqn": {"learning_rate": math.inf}}})),
                ("runs/r/agents/CM-s7/policy.npz", b"kept")),
         run_folder=True, why="5: values checked before --force deletes anything"),
    # -- gam run: names, lists, workers ----------------------------------------------------------
    Case("run-name-dotdot", (*RUN, "--name", ".."), ("plain folder name", "'..'"),
         why="5: --name .. writes into the parent of --runs-dir"),
    Case("run-name-dot", (*RUN, "--name", "."), ("plain folder name", "'.'"), why="5: --name ."),
    Case("run-name-slash", (*RUN, "--name", "a/b"), ("plain folder name", "'a/b'"), why="5: run names with '/'"),
    Case("run-name-empty", (*RUN, "--name", ""), ("plain folder name",)),
    Case("run-plan-workers-negative", (*RUN, "--scale", "paper", "--plan", "--workers", "-2"),
         ("workers", "-2"), why="5: --plan --workers -2 prints negative times"),
    Case("run-workers-zero", (*RUN, "--workers", "0"), ("workers", "0"), why="5: --workers 0 means all cores"),
    Case("run-stages-comma", (*RUN, "--stages", ","), ("--stages", "','"), why="5: --stages , is a no-op"),
    Case("run-stages-unknown", (*RUN, "--stages", "collect,bogus"), ("'bogus'", "collect,train")),
    Case("run-redo-empty", (*RUN, "--redo", ""), ("--redo",)),
    Case("run-task-unknown", (*RUN, "--task", "9Z"), ("9Z",)),
    Case("run-task-list-unknown", (*RUN, "--task", "2C,9Z"), ("9Z",)),
    Case("run-cross-task-unknown", (*RUN, "--task", "all", "--cross-task", "9Z"), ("9Z",)),
    Case("run-scale-and-config", (*RUN, "--scale", "paper", "--config", "c.json"), ("--scale and --config",),
         files=(("c.json", b"{}"),)),
    Case("run-scale-unknown", (*RUN, "--scale", "huge"), ("--scale", "huge")),
    Case("run-backend-unknown", (*RUN, "--backend", "dask"), ("--backend", "dask")),
    Case("run-address-without-ray", (*RUN, "--address", "auto"), ("address",)),
    Case("run-unknown-flag", (*RUN, "--bogus"), ("--bogus",)),
    Case("run-runs-dir-is-a-file", ("run", "--runs-dir", "f.txt", "--no-progress"), ("f.txt", "Not a directory"),
         files=(("f.txt", b"x"),)),
    # -- gam collect ----------------------------------------------------------------------------
    Case("collect-grasps-zero", ("collect", "--task", "2C", "--grasps", "0", "--out", "runs/c"), ("--grasps", "'0'"),
         why="5: gam collect --grasps 0 exits 0 with an empty dataset"),
    Case("collect-task-unknown", ("collect", "--task", "9Z", "--grasps", "5", "--out", "runs/c"), ("9Z",)),
    Case("collect-workers-zero", ("collect", "--task", "2C", "--grasps", "5", "--out", "runs/c", "--workers", "0"),
         ("workers",)),
    Case("collect-train-nan", ("collect", "--task", "2C", "--grasps", "5", "--out", "runs/c", "--train", "nan"),
         ("--train", "finite")),
    Case("collect-train-above-one", ("collect", "--task", "2C", "--grasps", "5", "--out", "runs/c",
                                     "--train", "1.5"), ("1.5",)),
    Case("collect-scenes-per-shard-zero", ("collect", "--task", "2C", "--grasps", "5", "--out", "runs/c",
                                           "--scenes-per-shard", "0"), ("scenes_per_shard = 0",)),
    Case("collect-max-shards-zero", ("collect", "--task", "2C", "--grasps", "5", "--out", "runs/c",
                                     "--max-shards", "0"), ("--max-shards",)),
    Case("collect-out-under-a-file", ("collect", "--task", "2C", "--grasps", "5", "--out", "f.txt/c"),
         ("f.txt", "Not a directory"), files=(("f.txt", b"x"),)),
    Case("collect-generator-unknown", ("collect", "--task", "2C", "--grasps", "5", "--out", "runs/c", "--generator",
                                       "no_such_module:factory"), ("no_such_module:factory",)),
    Case("collect-into-damaged-tags", ("collect", "--task", "2C", "--grasps", "5", "--out", "runs/r",
                                       "--no-progress"), ("manifest.json",), files=(("runs/r/tags/manifest.json", b"{}"),)),
    Case("collect-missing-out", ("collect", "--task", "2C", "--grasps", "5"), ("--out",)),
    # -- gam train ------------------------------------------------------------------------------
    Case("train-hidden-sizes-not-int", ("train", "--env-id", "CartPole-v1", "--steps", "10", "--out", "o",
                                        "--hidden-sizes", "256,abc"), ("--hidden-sizes", "256,abc"),
         why="4: gam train --hidden-sizes 256,abc"),
    Case("train-hidden-sizes-empty", ("train", "--env-id", "CartPole-v1", "--steps", "10", "--out", "o",
                                      "--hidden-sizes", ""), ("--hidden-sizes",), why='4: gam train --hidden-sizes ""'),
    Case("train-hidden-sizes-zero", ("train", "--env-id", "CartPole-v1", "--steps", "10", "--out", "o",
                                     "--hidden-sizes", "0"), ("--hidden-sizes", ">= 1")),
    Case("train-learning-rate-inf", ("train", "--env-id", "CartPole-v1", "--steps", "10", "--out", "o",
                                     "--learning-rate", "inf"), ("--learning-rate", "finite"),
         why="5: --learning-rate inf fails only after training"),
    Case("train-gamma-nan", ("train", "--env-id", "CartPole-v1", "--steps", "10", "--out", "o", "--gamma", "nan"),
         ("--gamma", "finite")),
    Case("train-gamma-above-one", ("train", "--env-id", "CartPole-v1", "--steps", "10", "--out", "o",
                                   "--gamma", "2"), ("gamma = 2",)),
    Case("train-steps-zero", ("train", "--env-id", "CartPole-v1", "--steps", "0", "--out", "o"), ("--steps",)),
    Case("train-seed-negative", ("train", "--env-id", "CartPole-v1", "--steps", "5", "--out", "o", "--seed", "-3"),
         ("seed = -3",)),
    Case("train-neither-task-nor-env", ("train", "--steps", "10", "--out", "o"), ("exactly one of",)),
    Case("train-task-without-actions", ("train", "--task", "2C", "--steps", "10", "--out", "o"), ("--actions",)),
    Case("train-actions-unknown", ("train", "--task", "2C", "--actions", "xm", "--steps", "10", "--out", "o"),
         ("--actions", "XM")),
    Case("train-env-id-unknown", ("train", "--env-id", "Nope-v9", "--steps", "10", "--out", "o"), ("Nope-v9",)),
    Case("train-task-unknown", ("train", "--task", "9Z", "--actions", "cm", "--steps", "10", "--out", "o"), ("9Z",)),
    Case("train-grasp-reward-alone", ("train", "--task", "2C", "--actions", "cm", "--steps", "10", "--out", "o",
                                      "--grasp-reward", "0.1"), ("--end-to-end",)),
    Case("train-task-without-tags", ("train", "--task", "2C", "--actions", "cm", "--steps", "10", "--out", "o"),
         ("tags",), writes="o"),
    Case("train-from-damaged-tags", ("train", "--task", "2C", "--actions", "cm", "--steps", "10", "--out", "runs/r"),
         ("manifest.json",), files=(("runs/r/tags/manifest.json", b"{}"),)),
    Case("train-out-under-a-file", ("train", "--env-id", "CartPole-v1", "--steps", "10", "--out", "f.txt/o"),
         ("f.txt/o", "Not a directory"), files=(("f.txt", b"x"),)),
    # -- gam features ---------------------------------------------------------------------------
    Case("features-run-missing", ("features", "--run", "nowhere", "--out", "runs/n"), ("nowhere",), writes="runs/n"),
    Case("features-extent-nan", ("features", "--run", "runs/r", "--out", "runs/n", "--extent", "nan"),
         ("--extent", "finite")),
    Case("features-cells-zero", ("features", "--run", "runs/r", "--out", "runs/n", "--cells", "0"), ("cells = 0",)),
    Case("features-from-damaged-tags", ("features", "--run", "runs/r", "--out", "runs/n"), ("manifest.json",),
         files=(("runs/r/tags/manifest.json", b"{}"),)),
    Case("features-out-is-run", ("features", "--run", "runs/r", "--out", "runs/r"), ("--out",), run_folder=True),
    # -- gam render -----------------------------------------------------------------------------
    Case("render-task-unknown", ("render", "--task", "9Z"), ("--task", "9Z")),
    Case("render-width-zero", ("render", "--width", "0"), ("--width",)),
    Case("render-seed-not-int", ("render", "--seed", "x"), ("--seed",)),
    # -- gam study ------------------------------------------------------------------------------
    Case("study-agents-seeds-not-int", ("study", "agents", "--run", "runs/r", "--seeds", "x,y"), ("--seeds", "x,y"),
         why="4: gam study agents --seeds x,y"),
    Case("study-agents-seeds-empty", ("study", "agents", "--run", "runs/r", "--seeds", ""), ("--seeds",)),
    Case("study-agents-seeds-negative", ("study", "agents", "--run", "runs/r", "--seeds", "0,-1"), ("--seeds",)),
    Case("study-unknown", ("study", "everything", "--run", "runs/r"), ("everything",)),
    Case("study-run-missing", ("study", "agents", "--run", "nowhere"), ("nowhere", "not a run folder")),
    Case("study-workers-zero", ("study", "signal", "--run", "runs/r", "--workers", "0"), ("--workers",)),
    Case("study-signal-sigma-nan", ("study", "signal", "--run", "runs/r", "--sigma-position", "nan"),
         ("--sigma-position", "finite")),
    Case("study-tags-zero", ("study", "signal", "--run", "runs/r", "--tags", "0"), ("--tags",)),
    Case("study-scale-sizes-not-int", ("study", "scale", "--run", "runs/r", "--agents-from", "runs/r",
                                       "--sizes", "250,lots"), ("--sizes",)),
    Case("study-scale-budget-inf", ("study", "scale", "--run", "runs/r", "--agents-from", "runs/r",
                                    "--discard-budgets", "inf"), ("--discard-budgets", "finite")),
    Case("study-scale-without-agents-from", ("study", "scale", "--run", "runs/r"), ("--agents-from",),
         files=(("runs/r/tags/manifest.json", b"{}"),)),
    Case("study-signal-unfinished-run", ("study", "signal", "--run", "runs/r", "--no-progress"), ("metrics.json",),
         run_folder=True, files=(("runs/r/tags/manifest.json", b"{}"),)),
    Case("study-scale-agents-from-not-a-run", ("study", "scale", "--run", "runs/r", "--agents-from", "f.txt"),
         ("--agents-from", "f.txt"), files=(("runs/r/tags/manifest.json", b"{}"), ("f.txt", b"x"))),
    Case("study-drops-two-policies", ("study", "drops", "--run", "runs/r", "--policies", "RandomCM,SLM"),
         ("one policy at a time",), files=(("runs/r/tags/manifest.json", b"{}"),)),
    Case("study-agents-flag-of-another-study", ("study", "agents", "--run", "runs/r", "--tags", "5"), ("--tags",),
         why="issue 23: one parser whose flags mean different things per study"),
    Case("study-drops-flag-of-another-study", ("study", "drops", "--run", "runs/r", "--steps", "5"), ("--steps",)),
    Case("study-agents-random-rollouts-zero", ("study", "agents", "--run", "runs/r", "--random-rollouts", "0"),
         ("--random-rollouts", "0")),
    Case("study-agents-unknown-agent", ("study", "agents", "--run", "runs/r", "--agents", "CM,XM"), ("agents", "XM")),
    Case("study-backend-unknown", ("study", "signal", "--run", "runs/r", "--backend", "dask"), ("--backend", "dask")),
    Case("study-agents-steps-zero", ("study", "agents", "--run", "runs/r", "--steps", "0"), ("--steps", "0")),
    Case("study-tasks-unknown-task", ("study", "tasks", "--run", "runs/r", "--tasks", "2C,9Z"), ("9Z",)),
    Case("study-tasks-no-task-folder", ("study", "tasks", "--run", "runs/r"), ("no finished task folder", "r-TASK")),
    Case("study-cross-task-bad-intent", ("study", "cross-task", "--run", "runs/r", "--intents", "I:2"), ("I:2",)),
    Case("study-cross-task-unknown-policy", ("study", "cross-task", "--run", "runs/r", "--policies", "CM,XM"),
         ("XM",)),
    Case("study-cross-task-source-missing", ("study", "cross-task", "--run", "runs/r", "--sources", "3S"),
         ("3S",), files=(("runs/r-2C/report/results.json", b"{}"),)),
    Case("study-cost-negative", ("study", "cost", "--run", "runs/r", "--per-rollout", "-1"), ("--per-rollout",)),
    Case("study-cost-nan", ("study", "cost", "--run", "runs/r", "--per-tag", "nan"), ("--per-tag", "finite")),
    Case("study-cost-no-config", ("study", "cost", "--run", "runs/r"), ("config.json",),
         files=(("runs/r/tags/manifest.json", b"{}"),)),
    Case("study-features-out-missing", ("study", "features", "--run", "runs/r"), ("--out",)),
    Case("study-features-cells-zero", ("study", "features", "--run", "runs/r", "--out", "runs/n", "--cells", "0"),
         ("cells = 0",)),
    Case("study-features-out-is-run", ("study", "features", "--run", "runs/r", "--out", "runs/r"), ("--out",),
         run_folder=True),
    # -- gam bench and the top level --------------------------------------------------------------
    Case("bench-unknown", ("bench", "everything"), ("everything",)),
    Case("bench-unknown-flag", ("bench", "map", "--bogus"), ("--bogus",)),
    Case("command-unknown", ("fly",), ("fly",)),
]


def _snapshot(root: Path) -> dict[str, tuple[Any, ...]]:
    """Every path under ``root`` with its kind, size and contents' digest (directories: kind)."""
    import hashlib

    out: dict[str, tuple[Any, ...]] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root)] = ("dir",)
        for f in filenames:
            if f == LOCK_NAME:
                continue
            p = os.path.join(dirpath, f)
            out[os.path.relpath(p, root)] = ("file", hashlib.sha256(Path(p).read_bytes()).hexdigest())
    return out


def _prepare(case: Case, work: Path) -> None:
    work.mkdir(parents=True)
    (work / "runs").mkdir()
    if case.run_folder:
        (work / "runs" / "r").mkdir()
        (work / "runs" / "r" / "config.json").write_text(tiny_config(name="r").model_dump_json())
    for rel, data in case.files:
        (work / rel).parent.mkdir(parents=True, exist_ok=True)
        (work / rel).write_bytes(data)


_HOLDER = """
import sys
from affordance.locking import FolderLock
FolderLock(sys.argv[1], purpose="gam run (test holder)").acquire()
print("locked", flush=True)
sys.stdin.read()
"""


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[dict[str, Any], Path, dict]]]:
    """Every case run once: its result, working folder and the folder's snapshot before."""
    base = tmp_path_factory.mktemp("mistakes")
    works = {}
    for case in CASES:
        works[case.id] = base / case.id / "work"
        _prepare(case, works[case.id])
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(works["run-folder-in-use"] / HOLDER_FOLDER)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        before = {case.id: _snapshot(works[case.id]) for case in CASES}
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        done = subprocess.run([sys.executable, "-m", "tests.hooks.cli.cli_mistakes_driver"], cwd=ROOT, env=env,
                              input=json.dumps([{"argv": list(c.argv), "cwd": str(works[c.id])} for c in CASES]),
                              capture_output=True, text=True, timeout=600, check=False)
        assert done.returncode == 0, done.stderr[-3000:]
        results = json.loads(done.stdout)
        yield {c.id: (r, works[c.id], before[c.id]) for c, r in zip(CASES, results, strict=True)}
    finally:
        holder.kill()
        holder.wait(timeout=30)


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_a_mistake_is_one_line_and_a_non_zero_exit(case: Case, outcomes: dict[str, Any]) -> None:
    result, work, before = outcomes[case.id]
    err = result["stderr"]
    assert result["code"] is not None, f"still running after the time limit; stderr: {err[-2000:]}"
    assert result["code"] != 0, f"exit 0; stdout: {result['stdout'][-500:]}"
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("gam"), lines[0]
    for words in case.says:
        assert words in lines[0], f"{words!r} not in {lines[0]!r}"
    after = _snapshot(work)
    changed = sorted(p for p in set(before) | set(after) if before.get(p) != after.get(p))
    allowed = case.writes
    outside = [p for p in changed if allowed is None or not (p == allowed or p.startswith(allowed + os.sep))]
    assert not outside, f"changed outside the run folder: {outside}"


def test_every_case_of_the_issue_is_in_the_table() -> None:
    """Issue 21's Why items 2, 4 and 5 (their CLI cases), each reproduced by a case."""
    listed = {
        "2: a second process on a run folder in use", "4: a non-UTF-8 --config", "4: a JSON list as --config",
        "4: null as --config", "4: a JSON list as the folder's config.json", "4: null as the folder's config.json",
        "4: a status.json that is a list", "4: a status.json that is a string",
        '4: a status.json {"collect": "done"}', "4: gam train --hidden-sizes 256,abc",
        '4: gam train --hidden-sizes ""', "4: gam study agents --seeds x,y", "5: --pad-friction nan accepted",
        "5: --grip-force inf accepted", "5: --learning-rate inf fails only after training",
        "5: --name .. writes into the parent of --runs-dir", "5: --name .", "5: run names with '/'",
        "5: --plan --workers -2 prints negative times", "5: --workers 0 means all cores",
        "5: --stages , is a no-op", "5: gam collect --grasps 0 exits 0 with an empty dataset",
        "5: values checked before --force deletes anything", "5: NaN refused by every config field",
    }
    assert listed <= {c.why for c in CASES}
    commands = {c.argv[0] for c in CASES}
    assert {"run", "collect", "train", "features", "render", "study", "bench"} <= commands


def _gam() -> list[str]:
    found = shutil.which("gam")
    return [found] if found else [sys.executable, "-c", "import sys; from domains.hooks.cli import main; "
                                                        "sys.exit(main())"]


@pytest.mark.parametrize("argv, says", [
    (["run", "--config", "c.json", "--no-progress"], "not UTF-8"),
    (["run", "--pad-friction", "nan"], "finite"),
    (["train", "--env-id", "CartPole-v1", "--steps", "10", "--out", "o", "--hidden-sizes", "256,abc"], "256,abc"),
], ids=["config-not-utf8", "pad-friction-nan", "hidden-sizes"])
def test_the_real_entry_point_gives_one_line(tmp_path: Path, argv: list[str], says: str) -> None:
    (tmp_path / "c.json").write_bytes(b"\xff\xfe{}")
    done = subprocess.run([*_gam(), *argv], cwd=tmp_path, capture_output=True, text=True, timeout=300, check=False)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and says in lines[0], done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]


# -- every float field of every configuration model refuses NaN and infinity -------------------
def _config_models() -> list[type]:
    import importlib
    import pkgutil

    import domains.hooks
    from domains.hooks.config import FrozenConfig

    for info in pkgutil.walk_packages(domains.hooks.__path__, "domains.hooks."):
        if ".benchmarks" in info.name or info.name.endswith("__main__"):
            continue
        importlib.import_module(info.name)
    seen: list[type] = []
    todo = list(FrozenConfig.__subclasses__())
    while todo:
        cls = todo.pop()
        if cls not in seen:
            seen.append(cls)
            todo += cls.__subclasses__()
    return sorted(seen, key=lambda c: c.__qualname__)


def _float_fields(model: type) -> list[tuple[str, Any]]:
    """(field, a non-finite value of its shape) for every field that holds floats."""
    out = []
    for name, info in model.model_fields.items():  # type: ignore[attr-defined]
        ann = info.annotation
        args = [a for a in typing.get_args(ann) if a is not type(None)]
        if ann is float or (len(args) == 1 and args[0] is float and typing.get_origin(ann) is not tuple):
            out.append((name, math.nan))
        elif typing.get_origin(ann) is tuple and float in typing.get_args(ann):
            default = info.get_default(call_default_factory=True)
            if isinstance(default, tuple) and default:
                out.append((name, (math.inf, *default[1:])))
    return out


def test_every_float_field_of_every_config_refuses_nan_and_infinity() -> None:
    from domains.hooks.errors import InvalidConfigError

    models = _config_models()
    checked = 0
    for model in models:
        for name, bad in _float_fields(model):
            for value in (bad, math.inf if not isinstance(bad, tuple) else (math.nan, *bad[1:])):
                with pytest.raises(InvalidConfigError, match=f"{name}"):
                    model(**{name: value})
                checked += 1
    assert {"GripperConfig", "DQNConfig", "PhysicsConfig", "MapSection", "CollectSection"} <= {
        m.__name__ for m in models}
    assert checked >= 40, checked


# -- a trained agent given for the other action space ---------------------------------------------
def _fake_policy(path: Path, n_actions: int, actions: str) -> Path:
    """A ``policy.npz`` of a (zero) Q network with ``n_actions`` outputs, as training writes it."""
    import torch

    from domains.hooks.rl.dqn import save_policy

    obs_dim = 8

    class Net:
        def state_dict(self) -> dict[str, Any]:
            return {"mlp.0.weight": torch.zeros(n_actions, obs_dim), "mlp.0.bias": torch.zeros(n_actions),
                    "shift": torch.zeros(obs_dim), "scale": torch.ones(obs_dim)}

    return save_policy(path, Net(), obs_dim, n_actions, [], {"task": "2C", "actions": actions})


def test_an_hm_agent_given_as_the_cm_agent_names_the_agent_its_file_and_the_spaces(tmp_path: Path) -> None:
    from domains.hooks.errors import InvalidConfigError
    from domains.hooks.experiments.labels import RolloutJob, check_agent_actions, run_rollouts
    from domains.hooks.sim.actions import make_action_space

    n_cm, n_hm = len(make_action_space("CM")), len(make_action_space("HM"))
    hm = _fake_policy(tmp_path / "HM-s0" / "policy.npz", n_hm, "HM")
    job = RolloutJob(tags_path=str(tmp_path / "tags"), task="2C", policy="CM", slm_lift_height=0.1, max_actions=3,
                     n_rollouts=1, seed=0, agent_path=str(hm))
    with pytest.raises(InvalidConfigError) as info:
        run_rollouts([(job, [0])], lambda k, r: None)  # refused before any worker or rollout
    message = str(info.value)
    assert str(hm) in message and "'CM'" in message
    assert f"HM action space ({n_hm} actions)" in message and f"CM action space ({n_cm} actions)" in message
    check_agent_actions(RolloutJob(**{**job.__dict__, "policy": "HM"}))  # its own action space: accepted
    relabelled = _fake_policy(tmp_path / "odd" / "policy.npz", n_hm, "CM")  # meta and network disagree
    with pytest.raises(InvalidConfigError, match=f"{n_hm} actions"):
        check_agent_actions(RolloutJob(**{**job.__dict__, "agent_path": str(relabelled)}))


@pytest.mark.slow
def test_a_run_whose_cm_agent_is_the_hm_agent_is_refused_by_the_cli(tmp_path: Path) -> None:
    from tests.hooks.tiny_run import tiny_run

    root, _ = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(root / "tiny", run)
    cm, hm = (next((run / "agents").glob(f"{a}-s*")) / "policy.npz" for a in ("CM", "HM"))
    shutil.copyfile(hm, cm)
    done = subprocess.run([*_gam(), "study", "drops", "--run", str(run), "--policies", "CM", "--tags", "2",
                           "--no-progress", "--workers", "1"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=600, check=False)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert str(cm) in lines[0] and "HM action space" in lines[0] and "CM action space" in lines[0]
    assert not (run / "drops").exists()
