"""Runs ``gam`` invocations as child processes for ``test_cli_mistakes.py``, fast.

``python -m tests.hooks.cli.cli_mistakes_driver`` reads a JSON list of ``{"argv": [...], "cwd": DIR}``
on stdin, imports the command line once, then forks one child per invocation: the child
changes to ``cwd``, sends its stdout and stderr to files, and runs
:func:`domains.hooks.cli.main` exactly as the ``gam`` entry point does (``sys.exit(main())``:
an exception that escapes is printed with its traceback by the interpreter's hook, exit 1).
Each child is a real process with its own exit status and file descriptors; forking saves the
1-3 s of imports a fresh ``gam`` would pay per case. Prints a JSON list of
``{"code", "stderr", "stdout", "seconds"}`` (``code`` None: killed after the time limit).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import tempfile
import time
import traceback

LIMIT_S = 60.0
_PRELOAD = ("gymnasium", "torch", "domains.hooks.experiments.pipeline", "domains.hooks.experiments.drop_fidelity",
            "domains.hooks.experiments.agents_study", "domains.hooks.experiments.signal",
            "domains.hooks.experiments.data_scale", "domains.hooks.experiments.refeaturize",
            "domains.hooks.experiments.multi_task", "domains.hooks.grasping.collect", "domains.hooks.rl.hook_training",
            "domains.hooks.benchmarks.map")


def _child(argv: list[str], cwd: str, out: str, err: str) -> None:
    code = 1
    try:
        os.chdir(cwd)
        for fd, path in ((1, out), (2, err)):
            f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(f, fd)
            os.close(f)
        sys.argv = ["gam", *argv]
        from domains.hooks.cli import main

        try:
            code = main(argv)
        except SystemExit as exc:  # what sys.exit does at the top of the real entry point
            if exc.code is None:
                code = 0
            elif isinstance(exc.code, int):
                code = exc.code
            else:
                print(exc.code, file=sys.stderr)
                code = 1
        except BaseException:  # the interpreter would print this traceback and exit 1
            traceback.print_exc()
            code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code if isinstance(code, int) else 1)


def main() -> int:
    cases = json.loads(sys.stdin.read())
    from domains.hooks.cli import build_parser

    build_parser()  # every command module imported once, before the forks
    import importlib

    for name in _PRELOAD:  # what the commands import lazily: once here, not once per child
        importlib.import_module(name)
    results = []
    with tempfile.TemporaryDirectory(prefix="gam-mistakes-") as logs:
        for k, case in enumerate(cases):
            out, err = os.path.join(logs, f"{k}.out"), os.path.join(logs, f"{k}.err")
            pid = os.fork()
            if pid == 0:
                _child(case["argv"], case["cwd"], out, err)
            started = time.monotonic()
            deadline = started + LIMIT_S
            status = None
            while time.monotonic() < deadline:
                done, status = os.waitpid(pid, os.WNOHANG)
                if done:
                    break
                time.sleep(0.01)
            else:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                status = None
            code = None if status is None else os.waitstatus_to_exitcode(status)
            with open(out, errors="replace") as fo, open(err, errors="replace") as fe:
                results.append({"code": code, "stdout": fo.read(), "stderr": fe.read(),
                                "seconds": round(time.monotonic() - started, 3)})
    json.dump(results, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
