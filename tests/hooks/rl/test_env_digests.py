"""Whole episodes of the hook environments, digested step by step, equal those recorded before
the environment was restructured (physics, tasks and observation builders; issue 23 item 2).

``data/env_digests.json`` holds one SHA-256 (first 16 hex digits) per episode, made with the
code of commit 0c0087e, the last one before the restructuring:

* 400 random-action episodes of :class:`HookDisentangleEnv`: five tasks, CM and HM, seeds 0-39
  (fresh tangle, scripted grasp, the actions, the final lift), world observation;
* 80 egocentric ones: five tasks, CM and HM, seeds 100-107;
* 20 random-action episodes of :class:`EndToEndHookEnv`: 2C and 3C, CM and HM, seeds 0-4;
* 20 episodes of :class:`HookRolloutSimulator` (2C and 3C, seeds 0-4, the env's lift after
  three actions or an SLM lift after one), digesting ``measure()``.

Each digest covers the reset's state, observation and info, then per step the MuJoCo state,
the observation bytes, the reward and every info value (``repr``, so floats bit for bit).
The fast test checks one episode of each kind; the whole set is ``slow`` (a few minutes).
To remake the file after a change that is meant to alter trajectories, run
``python -m tests.hooks.rl.test_env_digests tests/hooks/data/env_digests.json`` and say why in
the commit.

Contact-rich episodes are chaotic in the last bit, and MuJoCo's arithmetic is not the same on
every CPU: on an x86-64 CPU with AVX-512 22 of the 174 episodes of the slow test came out
different from the recording, with numpy, OpenBLAS, torch and llvmpipe held to their AVX2
paths (``tests/simd_paths.py``). So the recording is per platform (:func:`platform_key`):
``env_digests.json`` was made on x86-64 without AVX-512, ``env_digests-x86_64-avx512.json`` on
an AVX-512 machine (AMD EPYC, 2026-12-21) by the code of commit 5878fe5, whose environment code
is 0c0087e's in behaviour (the first file's test passed on it in CI). A platform with no
recording skips, naming the command that makes one; ``GAM_DIGEST_PLATFORM`` overrides the key.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from domains.hooks.sim.gripper import hold_config
from tests.simd_paths import AVX2_PATHS, has_avx512, is_x86_64, pin_avx2_paths

DATA = Path(__file__).resolve().parents[1] / "data"


def platform_key() -> str:
    """The recording this machine's episodes compare with: the machine's architecture, with
    ``-avx512`` on an x86-64 CPU that has AVX-512F (``GAM_DIGEST_PLATFORM`` overrides it)."""
    if os.environ.get("GAM_DIGEST_PLATFORM"):
        return os.environ["GAM_DIGEST_PLATFORM"]
    if is_x86_64():
        return "x86_64-avx512" if has_avx512() else "x86_64"
    return platform.machine().lower()


def recording(key: str) -> Path:
    """The digest file of platform ``key`` (``env_digests.json`` is x86-64's without AVX-512)."""
    return DATA / ("env_digests.json" if key == "x86_64" else f"env_digests-{key}.json")


def _recorded() -> dict[str, str]:
    key = platform_key()
    path = recording(key)
    if not path.exists():
        known = ", ".join(sorted(p.name for p in DATA.glob("env_digests*.json")))
        pytest.skip(f"no episode recording for platform {key!r} (recorded: {known}); make one with "
                    f"python -m tests.hooks.rl.test_env_digests {path.relative_to(DATA.parents[2])} "
                    "on a commit whose trajectories are the recorded ones")
    return json.loads(path.read_text())


TASKS = ("2C", "3C", "4C", "3C+", "3S")
SPACES = ("CM", "HM")


def _cases() -> Iterator[tuple[str, str, str, str, int]]:
    """(kind, task, action space, observation, seed) of every recorded episode."""
    for task in TASKS:
        for space in SPACES:
            for seed in range(40):
                yield "separation", task, space, "world", seed
    for task in TASKS:
        for space in SPACES:
            for seed in range(100, 108):
                yield "separation", task, space, "egocentric", seed
    for task in ("2C", "3C"):
        for space in SPACES:
            for seed in range(5):
                yield "end_to_end", task, space, "world", seed
    for task in ("2C", "3C"):
        for lift_after in (0, 1):
            for seed in range(5):
                yield "rollout", task, "CM", f"lift{lift_after}", seed


def _key(case: tuple[str, str, str, str, int]) -> str:
    return "/".join(map(str, case))


class _Digest:
    def __init__(self) -> None:
        self._h = hashlib.sha256()

    def add(self, *parts: Any) -> None:
        for p in parts:
            self._h.update(p.tobytes() if isinstance(p, np.ndarray) else repr(p).encode())
            self._h.update(b"|")

    def hex(self) -> str:
        return self._h.hexdigest()[:16]


def _info(info: dict[str, Any]) -> list[tuple[str, Any]]:
    return sorted((k, v.tolist() if isinstance(v, np.ndarray) else v) for k, v in info.items())


_ENVS: dict[tuple[str, str, str, str], Any] = {}
FIRM = hold_config("firm")  # the hold the digests were recorded with, named (not the run's default hold)


def _env(kind: str, task: str, space: str, observation: str) -> Any:
    from domains.hooks.rl.end_to_end import EndToEndHookEnv
    from domains.hooks.rl.env import HookDisentangleEnv

    key = (kind, task, space, observation)
    if key not in _ENVS:
        if kind == "end_to_end":
            _ENVS[key] = EndToEndHookEnv(task=task, action_space=space, gripper=FIRM)  # type: ignore[arg-type]
        else:
            obs = observation if kind == "separation" else "world"
            _ENVS[key] = HookDisentangleEnv(task=task, action_space=space, observation=obs,  # type: ignore[arg-type]
                                            gripper=FIRM)
    return _ENVS[key]


def episode_digest(case: tuple[str, str, str, str, int]) -> str:
    """The digest of one recorded episode (module docstring)."""
    kind, task, space, observation, seed = case
    env = _env(kind, task, space, observation)
    d = _Digest()
    rng = np.random.default_rng(seed)
    if kind == "rollout":
        from domains.hooks.experiments.rollouts import HookRolloutSimulator, SceneState, TAGAction
        from domains.hooks.rl.baselines import FinalLift

        env.reset(seed=seed)
        start = env.current_start
        sim = HookRolloutSimulator(env)
        sim.reset_to(SceneState(7, np.asarray(start.state)), np.random.default_rng(seed + 1000))
        obs, done = sim.step(TAGAction(3, 7, start))
        d.add(obs)
        lift_after = int(observation[-1])
        for t in range(env.max_actions):
            action: Any = FinalLift(0.1) if lift_after and t == lift_after else int(rng.integers(env.action_space.n))
            obs, done = sim.step(action)
            d.add(env.scene.get_state(), obs if obs is not None else "none", done)
            if done:
                break
        d.add(sorted(sim.measure().items()))
        return d.hex()
    obs, info = env.reset(seed=seed)
    d.add(env.scene.get_state(), obs, _info(info))
    for _ in range(env.max_actions):
        obs, reward, term, trunc, info = env.step(int(rng.integers(env.action_space.n)))
        d.add(env.scene.get_state(), obs, reward, term, trunc, _info(info))
        if term or trunc:
            break
    return d.hex()


def _check(cases: list[tuple[str, str, str, str, int]]) -> None:
    recorded = _recorded()
    differ = [_key(c) for c in cases if episode_digest(c) != recorded[_key(c)]]
    assert not differ, f"{len(differ)} of {len(cases)} episodes differ from the recording: {differ[:10]}"


def test_one_episode_of_each_kind_equals_the_recording():
    cases = list(_cases())
    assert len(cases) == 520
    firsts: dict[str, tuple[str, str, str, str, int]] = {}
    for c in cases:
        firsts.setdefault(c[0] + c[3], c)
    _check(list(firsts.values()))


@pytest.mark.slow
def test_a_third_of_the_recorded_episodes_is_unchanged():
    """Every third recorded episode, of every kind (the suite's budget: all 520 take about 3
    minutes here; ``GAM_ALL_DIGESTS=1`` checks every one, as a change to the env should)."""
    cases = list(_cases())
    _check(cases if os.environ.get("GAM_ALL_DIGESTS") == "1" else cases[::3])


if __name__ == "__main__":
    env = dict(os.environ)
    pin_avx2_paths(env)
    if any(env.get(k) != os.environ.get(k) for k in AVX2_PATHS):  # numpy is loaded: again, with the tests' paths
        os.execve(sys.executable, [sys.executable, "-m", "tests.hooks.rl.test_env_digests", *sys.argv[1:]], env)
    out = {_key(c): episode_digest(c) for c in _cases()}
    Path(sys.argv[1]).write_text(json.dumps(out, indent=0, sort_keys=True) + "\n")
    print(f"{len(out)} episodes recorded in {sys.argv[1]}")
