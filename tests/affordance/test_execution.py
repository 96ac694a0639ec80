"""The executor (:mod:`affordance.execution`): the same results for any worker count, a
killed worker's item retried and recorded once, hung items timed out with nothing left
running, workers that end with their parent (SIGKILL included), clear errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from execution_tasks import Hanging, QuickItems, SeededSums, Unbounded

from affordance.errors import (
    AffordanceError,
    InvalidInputError,
    RayUnavailableError,
    WorkerFailedError,
    WorkerTimeoutError,
)
from affordance.execution import (
    DEFAULT_ITEM_TIMEOUT,
    ExecutorOptions,
    WorkerPool,
    imap,
    item_timeout_of,
)

ITEMS = list(range(12))
HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def _expected(seed: int = 0) -> dict[int, float]:
    return {i: float(np.random.default_rng([seed, i]).random(1000).sum()) for i in ITEMS}


def _values(pairs) -> dict[int, float]:
    out: dict[int, float] = {}
    for index, (_pid, value) in pairs:
        assert index not in out, f"item {index} yielded twice"
        out[index] = value
    return out


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (an orphan's zombie is dead: it only
    waits for its new parent to read its status)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return stat.rpartition(")")[2].split()[0] not in ("Z", "X")


def _children() -> set[int]:
    """Live child processes of this one (from /proc; empty where there is none), except
    multiprocessing's resource tracker, which the first spawned process starts for good."""
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[1]) == os.getpid() and fields[0] not in ("Z", "X") and b"resource_tracker" not in cmdline:
            out.add(int(stat.parent.name))
    return out


def _pids(folder: Path) -> set[int]:
    return {int(p.name) for p in folder.iterdir()}


def test_one_and_two_workers_give_the_same_results():
    one = _values(imap(SeededSums(seed=4), ITEMS))
    two = _values(imap(SeededSums(seed=4), ITEMS, ExecutorOptions(workers=2)))
    assert one == two == _expected(4)


def test_a_killed_worker_costs_only_its_item(tmp_path):
    task = SeededSums(kill_item=5, kill_marker=str(tmp_path / "killed"))
    with WorkerPool(task, ExecutorOptions(workers=2)) as pool:
        first = set(pool.pids)
        got = _values(pool.imap(ITEMS))
        after = set(pool.pids)
    assert (tmp_path / "killed").exists()  # a worker really died mid-item
    assert got == _expected(0)  # every item once, with its own result
    assert len(first - after) == 1 and len(after - first) == 1  # one worker replaced, one kept


def test_a_worker_dying_on_every_attempt_ends_in_a_clear_error(tmp_path):
    task = SeededSums(kill_item=2, kill_marker=str(tmp_path / "m"), always_kill=True)
    with pytest.raises(WorkerFailedError, match=r"work item 2 lost its worker 2 times \(retry limit 1\)") as info:
        list(imap(task, ITEMS, ExecutorOptions(workers=2, max_retries=1)))
    assert "the item: 2;" in str(info.value) and "killed by SIGKILL" in str(info.value)
    assert isinstance(info.value, AffordanceError) and isinstance(info.value, RuntimeError)


@pytest.mark.parametrize("workers", [1, 2])
def test_an_error_in_run_is_raised_as_it_was_and_not_retried(workers):
    with pytest.raises(ValueError, match="negative item -3"):
        list(imap(SeededSums(), [0, 1, -3, 4], ExecutorOptions(workers=workers)))


def test_workers_keep_their_state_between_maps_and_stop_early():
    with WorkerPool(SeededSums(), ExecutorOptions(workers=2)) as pool:
        pids = set(pool.pids)
        stream = pool.imap(iter(range(1000)))  # lazy: only what idle workers ask for is read
        first = [next(stream) for _ in range(3)]
        stream.close()
        again = _values(pool.imap(ITEMS))
        assert {pid for _, (pid, _) in first} <= pids
        assert again == _expected(0)


def test_options_are_validated():
    with pytest.raises(InvalidInputError, match="workers must be an integer >= 1, got 0"):
        ExecutorOptions(workers=0)
    with pytest.raises(InvalidInputError, match="backend must be one of local, ray, got 'dask'"):
        ExecutorOptions(backend="dask")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="address 'auto' is only used by the ray backend"):
        ExecutorOptions(address="auto")
    for bad in (0, -1.0, float("nan"), float("inf"), True, "1"):
        with pytest.raises(InvalidInputError, match="item_timeout must be a positive number of seconds or None"):
            ExecutorOptions(item_timeout=bad)  # type: ignore[arg-type]


def test_asking_for_ray_without_ray_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(RayUnavailableError, match=r"pip install 'gam\[ray\]'") as info:
        list(imap(SeededSums(), ITEMS, ExecutorOptions(workers=2, backend="ray")))
    assert isinstance(info.value, AffordanceError) and isinstance(info.value, ImportError)


# -- timeouts ------------------------------------------------------------------------------------
def test_the_item_timeout_comes_from_the_caller_then_the_task_then_the_default(tmp_path):
    plain, unbounded, quick = Hanging(str(tmp_path)), Unbounded(str(tmp_path)), QuickItems(str(tmp_path))
    assert item_timeout_of(ExecutorOptions(), plain) == DEFAULT_ITEM_TIMEOUT
    assert item_timeout_of(ExecutorOptions(), unbounded) is None
    assert item_timeout_of(ExecutorOptions(), quick) == 0.5
    assert item_timeout_of(ExecutorOptions(item_timeout=7), unbounded) == 7.0
    assert item_timeout_of(ExecutorOptions(item_timeout=None), quick) is None


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_a_hung_item_ends_the_map_with_a_timeout_error_and_nothing_left_running(tmp_path, workers):
    if workers == 1 and signal.getitimer(signal.ITIMER_REAL)[0]:
        pytest.skip("another timer is armed (a timeout plugin): the in-process item timeout stands aside")
    task = Hanging(str(tmp_path), hang=(3,))
    options = ExecutorOptions(workers=workers, item_timeout=1.0, max_retries=1)
    got: list[int] = []
    before = _children()
    with WorkerPool(task, options) as pool:
        started = set(pool.pids)
        with pytest.raises(WorkerTimeoutError, match=r"work item 3 ran past its timeout of 1 s on 2 attempt") as info:
            got.extend(i for i, _ in pool.imap(range(8)))
        left = _children() - before  # the failed map itself stopped every worker
    assert "The item: 3." in str(info.value)
    assert isinstance(info.value, TimeoutError) and isinstance(info.value, WorkerFailedError)
    assert 3 not in got
    if workers > 1:  # every process that ever ran an item of this pool is gone, and no other is left
        ran = _pids(tmp_path) | started
        assert len(ran) >= 2 and not [pid for pid in ran if _alive(pid)]
        assert not left


def test_a_slow_item_within_its_timeout_is_kept_and_a_timed_out_one_retried_on_a_fresh_worker(tmp_path):
    task = Hanging(str(tmp_path), slow=(1,), slow_s=0.3)
    got = dict(imap(task, range(4), ExecutorOptions(workers=2, item_timeout=5.0)))
    assert got == {i: i for i in range(4)}


# -- lifetimes -----------------------------------------------------------------------------------
_ORPHAN_SCRIPT = """
import sys, threading
from affordance.execution import ExecutorOptions, WorkerPool
from execution_tasks import Hanging

def main():
    with WorkerPool(Hanging(sys.argv[1], hang=(0, 1)), ExecutorOptions(workers=2, item_timeout=None)) as pool:
        print(" ".join(map(str, pool.pids)), flush=True)
        for _ in pool.imap(range(2)):  # both workers busy in an item that never ends
            pass

if __name__ == "__main__":
    if sys.argv[2] == "thread":  # no parent-death signal: the watchdog alone ends the workers
        t = threading.Thread(target=main)
        t.start()
        t.join()
    else:
        main()
"""


def _env() -> dict[str, str]:
    path = os.pathsep.join([str(HERE), str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])
    return {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1"}


@pytest.mark.parametrize("where", ["main", "thread"])
def test_workers_end_when_their_parent_is_killed(tmp_path, where):
    script = tmp_path / "orphans.py"
    script.write_text(_ORPHAN_SCRIPT)
    pid_folder = tmp_path / "pids"
    pid_folder.mkdir()
    parent = subprocess.Popen([sys.executable, str(script), str(pid_folder), where], stdout=subprocess.PIPE,
                              text=True, env=_env(), cwd=tmp_path)
    try:
        workers = [int(p) for p in parent.stdout.readline().split()]
        assert len(workers) == 2
        deadline = time.monotonic() + 60
        while len(_pids(pid_folder)) < 2 and time.monotonic() < deadline:  # both inside their item
            time.sleep(0.05)
        assert all(_alive(pid) for pid in workers)
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    deadline = time.monotonic() + 10
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [pid for pid in workers if _alive(pid)]


_NO_MAIN_GUARD = """
from affordance.errors import WorkerFailedError
from affordance.execution import ExecutorOptions, imap
from execution_tasks import SeededSums

try:
    print(sorted(imap(SeededSums(), range(4), ExecutorOptions(workers=2))))
except WorkerFailedError as err:
    print(repr(str(err)))
    raise SystemExit(3)
"""


@pytest.mark.slow
def test_a_script_without_a_main_guard_is_reported_with_the_workers_own_error(tmp_path):
    script = tmp_path / "unguarded.py"
    script.write_text(textwrap.dedent(_NO_MAIN_GUARD))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=_env(),
                          cwd=tmp_path, timeout=120)
    assert done.returncode == 3, done.stderr
    error = eval(done.stdout.strip().splitlines()[-1])  # the WorkerFailedError's message
    assert error.startswith("a worker process could not start, so work item")
    assert "RuntimeError" in error and "bootstrapping phase" in error  # the worker's own Python error
    assert 'put its top-level work under `if __name__ == "__main__":`' in error
    assert "died without" not in error


_RAY_DRIVER = """
import sys
from affordance.execution import ExecutorOptions, WorkerPool
from execution_tasks import Hanging

if __name__ == "__main__":
    options = ExecutorOptions(workers=2, backend="ray", item_timeout=None)
    with WorkerPool(Hanging(sys.argv[1], hang=(0, 1)), options) as pool:
        print(" ".join(map(str, pool.pids)), flush=True)
        for _ in pool.imap(range(2)):
            pass
"""


def _descendants(root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out: set[int] = set()
    todo = [root]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in out:
                out.add(child)
                todo.append(child)
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


@pytest.mark.slow
def test_ray_actors_and_the_local_instance_end_when_the_driver_is_killed(tmp_path):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")
    script = tmp_path / "driver.py"
    script.write_text(_RAY_DRIVER)
    pid_folder = tmp_path / "pids"
    pid_folder.mkdir()
    driver = subprocess.Popen([sys.executable, str(script), str(pid_folder)], stdout=subprocess.PIPE, text=True,
                              env=_env(), cwd=tmp_path)
    try:
        actors = {int(p) for p in driver.stdout.readline().split()}
        assert len(actors) == 2
        deadline = time.monotonic() + 120
        while len(_pids(pid_folder)) < 2 and time.monotonic() < deadline:  # both inside their item
            time.sleep(0.05)
        ray_processes = _descendants(driver.pid)
        core = {pid for pid in ray_processes if "gcs_server" in _cmdline(pid) or "raylet" in _cmdline(pid)}
    finally:
        driver.send_signal(signal.SIGKILL)
        driver.wait()
    assert len(core) == 2 and actors <= ray_processes  # the instance was this driver's
    deadline = time.monotonic() + 30
    while any(_alive(pid) for pid in actors | core) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [pid for pid in actors | core if _alive(pid)]


def test_a_task_that_cannot_be_pickled_is_refused_with_what_is_expected():
    unpicklable = Hanging(pid_folder="x", hang=(lambda: 0,))  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="a worker task must be picklable"):
        list(imap(unpicklable, range(2), ExecutorOptions(workers=2)))
