"""``gam run`` killed with SIGKILL during its train stage (issue 21): no process of it is left,
and a following ``--force`` run's agents are its own even if a stale worker still wrote."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from domains.hooks.experiments.train_stage import train_mismatches
from domains.hooks.rl.agent import DQNPolicy
from tests.hooks.tiny_run import tiny_config

MARKER = "GAM_TEST_LIFETIME_MARKER"
_CLI = "import sys; from domains.hooks.cli import main; sys.exit(main())"


def _marked(value: str) -> list[int]:
    """Process ids whose environment carries ``MARKER=value``."""
    needle = f"{MARKER}={value}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            env = (entry / "environ").read_bytes()
        except OSError:  # gone, or not ours
            continue
        if needle in env.split(b"\0"):
            found.append(int(entry.name))
    return found


def _config(tmp: Path, name: str, steps: int, learning_rate: float) -> tuple[Path, object]:
    base = tiny_config()
    dqn = {**base.train.dqn, "learning_rate": learning_rate}
    config = tiny_config(name="life", train={**base.train.model_dump(), "steps": steps, "dqn": dqn})
    path = tmp / name
    path.write_text(json.dumps(config.model_dump(mode="json")))
    return path, config


# a stand-in for the executor before issue 21: its workers do not tie themselves to the parent,
# so they outlive a killed ``gam run`` and go on writing (sitecustomize runs in every process)
_NO_LIFETIME = """
import affordance.execution.lifetime as _lifetime
_lifetime.tie_to_parent = lambda *args, **kwargs: None
"""


def _gam(args: list[str], marker: str, pythonpath: str | None = None) -> tuple[list[str], dict[str, str]]:
    env = {**os.environ, MARKER: marker, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    if pythonpath is not None:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (pythonpath, env.get("PYTHONPATH")) if p)
    return [sys.executable, "-c", _CLI, *args], env


def _contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _newest_write(folder: Path) -> float:
    times = []
    for p in folder.rglob("*") if folder.is_dir() else ():
        try:
            times.append(p.stat().st_mtime)
        except OSError:  # replaced or removed meanwhile
            continue
    return max(times, default=0.0)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc to find the processes")
@pytest.mark.parametrize("orphans", [False, True], ids=["executor", "workers-outlive-the-parent"])
def test_sigkill_during_training_leaves_no_process_and_the_next_run_owns_its_agents(tmp_path, orphans):
    """SIGKILL of ``gam run`` (collect, then two agents on two workers): with the executor, no
    process of it is left 5 s later. With workers that outlive their parent (the executor's
    lifetime tie switched off, as before issue 21) the survivors go on training and writing
    while a ``--force`` run with another configuration trains and commits, and after it: its
    agents are still its own (configuration, learning rate, steps), and a third run skips
    train as valid."""
    marker = uuid.uuid4().hex
    long_cfg, _ = _config(tmp_path, "long.json", steps=100_000, learning_rate=1e-4)  # far from done when killed
    short_cfg, short = _config(tmp_path, "short.json", steps=60, learning_rate=5e-4)
    common = ["run", "--runs-dir", str(tmp_path / "runs"), "--name", "life", "--stages", "collect,train",
              "--workers", "2", "--no-progress"]
    run = tmp_path / "runs" / "life"
    agents_dir = run / "agents"
    site = None
    if orphans:
        site = tmp_path / "site"
        site.mkdir()
        (site / "sitecustomize.py").write_text(_NO_LIFETIME)
    survivors: list[int] = []
    try:
        cmd, env = _gam([*common, "--config", str(long_cfg)], marker, None if site is None else str(site))
        with open(tmp_path / "first.log", "wb") as log:
            first = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        # training has started when both workers have written a checkpoint
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and first.poll() is None:
            if len(list(agents_dir.rglob("checkpoint.npz"))) >= 2:
                break
            time.sleep(0.2)
        assert first.poll() is None, (tmp_path / "first.log").read_text()[-2000:]
        assert len(list(agents_dir.rglob("checkpoint.npz"))) >= 2, "training did not start"
        os.kill(first.pid, signal.SIGKILL)  # the parent only: its workers are left to their fate
        first.wait()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and _marked(marker):
            time.sleep(0.1)
        survivors = _marked(marker)
        if orphans:
            assert len(survivors) >= 2, "the stand-in did not keep the workers alive (affordance.execution changed?)"
        else:
            assert survivors == [], f"processes of the killed gam run still alive 5 s after SIGKILL: {survivors}"

        # a following --force run (another configuration) trains its own agents
        cmd, env = _gam([*common, "--config", str(short_cfg), "--force"], marker + "-2")
        second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
        assert second.returncode == 0, second.stdout + second.stderr
        assert "[train] running" in second.stdout
        committed = time.time()
        agents = {a: run / "agents" / f"{a}-s7" for a in ("CM", "HM")}
        snapshot = {a: _contents(f) for a, f in agents.items()}
        if orphans:  # the survivors write again after the commit
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and _newest_write(agents_dir) <= committed:
                time.sleep(0.2)
            assert _newest_write(agents_dir) > committed, "no survivor wrote after the second run"
            assert set(_marked(marker)) >= set(survivors)
        assert {a: _contents(f) for a, f in agents.items()} == snapshot  # nothing wrote into a committed agent
        assert train_mismatches(run, short) == []
        for agent in ("CM", "HM"):
            policy = DQNPolicy.load(run / "agents" / f"{agent}-s7" / "policy.npz")
            assert policy.meta["steps"] == 60 and policy.training_config is not None
            assert policy.training_config["learning_rate"] == 5e-4 and policy.training_config["total_steps"] == 60
        third = subprocess.run(cmd[:-1], env=env, capture_output=True, text=True, timeout=600)
        assert third.returncode == 0, third.stdout + third.stderr
        assert "[train] done earlier and valid: skipped" in third.stdout
    finally:
        for p in _marked(marker):  # whatever the outcome, leave nothing of ours running
            try:
                os.kill(p, signal.SIGKILL)
            except OSError:
                pass


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc to find the processes")
def test_sigkill_during_training_with_environment_workers_leaves_no_process(tmp_path):
    """One agent at a time in the parent with two environment worker processes each
    (train.n_envs = 2, gymnasium's AsyncVectorEnv): after SIGKILL of the parent the
    environment workers end too (their pipe closes), within 5 s."""
    marker = uuid.uuid4().hex
    base = tiny_config()
    config = tiny_config(name="life", train={**base.train.model_dump(), "steps": 100_000, "n_envs": 2})
    (tmp_path / "envs.json").write_text(json.dumps(config.model_dump(mode="json")))
    cmd, env = _gam(["run", "--runs-dir", str(tmp_path / "runs"), "--name", "life", "--stages", "collect,train",
                     "--no-progress", "--config", str(tmp_path / "envs.json")], marker)
    try:
        with open(tmp_path / "run.log", "wb") as log:
            proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + 600
        agents = tmp_path / "runs" / "life" / "agents"
        while time.monotonic() < deadline and proc.poll() is None and not list(agents.rglob("checkpoint.npz")):
            time.sleep(0.2)
        assert proc.poll() is None, (tmp_path / "run.log").read_text()[-2000:]
        assert len(_marked(marker)) >= 3  # the parent and its two environment workers
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and _marked(marker):
            time.sleep(0.1)
        assert _marked(marker) == []
    finally:
        for p in _marked(marker):
            try:
                os.kill(p, signal.SIGKILL)
            except OSError:
                pass


def _spawned_children(parent: int) -> list[int]:
    """Process ids of ``parent``'s multiprocessing-spawned children (the executor's workers)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and b"spawn_main" in cmdline:
            found.append(int(entry.name))
    return found


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc to find the processes")
def test_a_killed_training_worker_is_retried_and_resumes_to_the_same_agents(tmp_path):
    """SIGKILL of one training worker (not the parent) mid-training: the executor gives its
    agent to a new worker, which resumes from the staging folder's last checkpoint; the run
    finishes with the agents (weights and curve.csv bytes) of an uninterrupted run."""
    import numpy as np

    from domains.hooks.experiments.pipeline import run_pipeline

    marker = uuid.uuid4().hex
    base = tiny_config()
    config = tiny_config(name="life", train={**base.train.model_dump(), "steps": 200})
    (tmp_path / "c.json").write_text(json.dumps(config.model_dump(mode="json")))
    cmd, env = _gam(["run", "--runs-dir", str(tmp_path / "runs"), "--name", "life", "--stages", "collect,train",
                     "--workers", "2", "--no-progress", "--config", str(tmp_path / "c.json")], marker)
    agents = tmp_path / "runs" / "life" / "agents"
    try:
        with open(tmp_path / "run.log", "wb") as log:
            proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and proc.poll() is None and not list(agents.rglob("checkpoint.npz")):
            time.sleep(0.1)
        workers = _spawned_children(proc.pid)
        assert proc.poll() is None and len(workers) == 2, (tmp_path / "run.log").read_text()[-2000:]
        os.kill(workers[0], signal.SIGKILL)
        assert proc.wait(timeout=600) == 0, (tmp_path / "run.log").read_text()[-2000:]
    finally:
        for p in _marked(marker):
            try:
                os.kill(p, signal.SIGKILL)
            except OSError:
                pass
    assert train_mismatches(tmp_path / "runs" / "life", config) == []
    straight = tmp_path / "straight"
    shutil.copytree(tmp_path / "runs" / "life", straight / "life", ignore=shutil.ignore_patterns("agents", ".lock"))
    run_pipeline(config, runs_dir=straight, stages=["collect", "train"], workers=1, progress=False,
                 log=lambda _: None)
    for agent in ("CM-s7", "HM-s7"):
        mine, ref = _weights(agents / agent / "policy.npz"), _weights(straight / "life" / "agents" / agent / "policy.npz")
        assert mine.keys() == ref.keys() and all(np.array_equal(mine[k], ref[k]) for k in ref), agent
        assert (agents / agent / "curve.csv").read_bytes() == (straight / "life" / "agents" / agent / "curve.csv").read_bytes()


def _copy_of_tiny_run(tmp_path: Path) -> Path:
    from tests.hooks.tiny_run import tiny_run

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny")
    return tmp_path / "tiny"


def _train(root: Path, actions: str, dqn, out: Path) -> None:
    from domains.hooks.rl.hook_training import train_hook_agent

    config = tiny_config()
    train_hook_agent(root, config.task, actions, dqn, max_actions=config.label.max_actions,
                     observation=config.train.observation, out=out, progress=False,
                     extra_meta=config.agent_identity(actions, dqn.seed))


def _weights(path: Path) -> dict[str, object]:
    import numpy as np

    with np.load(path) as z:
        return {k: z[k] for k in z.files if k != "manifest.json"}  # the manifest names the run folder


@pytest.mark.slow
def test_an_agent_of_another_configuration_is_trained_again(tmp_path):
    """The train stage's validation compares each agent with the configuration: an agent
    trained with another learning rate (even one carrying this run's fingerprint, as a stale
    worker's could) makes the stage rerun, with a message naming the field; the agent that
    matches is kept as it is."""
    import numpy as np

    from domains.hooks.experiments.pipeline import run_pipeline
    from tests.hooks.tiny_run import tiny_run

    root = _copy_of_tiny_run(tmp_path)
    config = tiny_config()
    stale = config.train.dqn_config(7).model_copy(update={"learning_rate": 5e-4})
    shutil.rmtree(root / "agents" / "CM-s7")
    _train(root, "CM", stale, root / "agents" / "CM-s7")
    assert any("learning_rate" in p for p in train_mismatches(root, config))
    hm_before = (root / "agents" / "HM-s7" / "policy.npz").read_bytes()
    logs: list[str] = []
    out = run_pipeline(config, runs_dir=tmp_path, stages=["collect", "train"], progress=False, log=logs.append)
    assert out.stages["train"] == "ran"
    assert any("dqn learning_rate is 0.0005, expected 0.0001" in m and "training again" in m for m in logs), logs
    assert train_mismatches(root, config) == []
    assert (root / "agents" / "HM-s7" / "policy.npz").read_bytes() == hm_before  # not trained again
    ref = _weights(tiny_run()[1].folder.agent("CM", 7) / "policy.npz")
    mine = _weights(root / "agents" / "CM-s7" / "policy.npz")
    assert mine.keys() == ref.keys() and all(np.array_equal(mine[k], ref[k]) for k in ref)
    assert not (root / "agents" / ".staging").exists()


@pytest.mark.slow
def test_a_killed_invocations_staging_folder_is_resumed(tmp_path):
    """An agent left half-trained in an earlier invocation's staging folder (same
    configuration) resumes from its checkpoint and ends bitwise equal to the agent trained in
    one go; a staging folder of another configuration is deleted."""
    import numpy as np

    from domains.hooks.experiments.pipeline import run_pipeline
    from domains.hooks.experiments.train_stage import STAGING
    from tests.hooks.tiny_run import tiny_run

    root = _copy_of_tiny_run(tmp_path)
    config = tiny_config()
    staging = root / "agents" / STAGING
    ref = tiny_run()[1].folder.agent("CM", 7)
    (root / "agents" / "CM-s7").rename(tmp_path / "moved-away")
    _train(root, "CM", config.train.dqn_config(7).model_copy(update={"total_steps": 20}), staging / "CM-s7.1-dead")
    _train(root, "CM", config.train.dqn_config(7).model_copy(update={"learning_rate": 5e-4, "total_steps": 20}),
           staging / "CM-s7.2-other")
    for name in ("CM-s7.1-dead", "CM-s7.2-other"):  # which folder goes on shows in the committed one
        (staging / name / "came-from").write_text(name)
    out = run_pipeline(config, runs_dir=tmp_path, stages=["collect", "train"], redo=["train"], progress=False,
                       log=lambda _: None)
    assert out.stages["train"] == "ran"
    mine = _weights(root / "agents" / "CM-s7" / "policy.npz")
    expected = _weights(ref / "policy.npz")
    assert all(np.array_equal(mine[k], expected[k]) for k in expected)
    assert (root / "agents" / "CM-s7" / "curve.csv").read_bytes() == (ref / "curve.csv").read_bytes()
    assert (root / "agents" / "CM-s7" / "came-from").read_text() == "CM-s7.1-dead"  # resumed, not restarted
    assert not staging.exists()


def test_the_train_bar_sums_the_agents_and_shows_each(tmp_path):
    """The parent's bar reads each worker's progress file (in its staging folder, or in the
    final folder once committed): the steps are summed, each agent gets its line."""
    from domains.hooks.experiments.train_stage import PROGRESS_FILE, _Agent, _Board

    cm = _Agent("CM", 7, "{}", tmp_path / "CM-s7", tmp_path / "staging" / "CM-s7.1-x", {})
    hm = _Agent("HM", 7, "{}", tmp_path / "HM-s7", tmp_path / "staging" / "HM-s7.1-x", {})
    for folder, step, success in ((cm.work, 100, 0.25), (hm.final, 400, None)):
        folder.mkdir(parents=True)
        (folder / PROGRESS_FILE).write_text(json.dumps(
            {"step": step, "total_steps": 400, "steps_per_s": 9.6, "epsilon": 0.5, "success": success,
             "greedy_return": -1.0 if success is None else 2.0}))
    board = _Board([cm, hm], [400, 400], enabled=False)
    board.refresh()
    assert board.bar.n == 500
    assert board.bar.postfix == "CM-s7 100/400 10/s eps 0.50 success 0.25 | HM-s7 400/400 10/s eps 0.50 return -1.00"
    board.close()


@pytest.mark.slow
def test_an_agent_folder_linked_in_is_replaced_but_its_target_kept(tmp_path):
    """An agent folder that is a symbolic link to another run's agent of another
    configuration: the stage trains this run's agent in a real folder and leaves the link's
    target as it was."""
    from domains.hooks.experiments.pipeline import run_pipeline

    root = _copy_of_tiny_run(tmp_path)
    config = tiny_config()
    elsewhere = tmp_path / "elsewhere" / "CM-s7"
    shutil.rmtree(root / "agents" / "CM-s7")
    _train(root, "CM", config.train.dqn_config(7).model_copy(update={"learning_rate": 5e-4}), elsewhere)
    before = _contents(elsewhere)
    (root / "agents" / "CM-s7").symlink_to(elsewhere, target_is_directory=True)
    out = run_pipeline(config, runs_dir=tmp_path, stages=["collect", "train"], progress=False, log=lambda _: None)
    assert out.stages["train"] == "ran"
    assert not (root / "agents" / "CM-s7").is_symlink() and train_mismatches(root, config) == []
    assert _contents(elsewhere) == before
