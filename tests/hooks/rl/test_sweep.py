"""The kinematic sweeps of the CM actions (domains/hooks/rl/sweep.py) and the observation that
carries them: they see a hook in an action's way and not one out of it, and they never change
the physics they read."""

from __future__ import annotations

import numpy as np
import pytest

from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.env import HookDisentangleEnv
from domains.hooks.rl.sweep import CLEAR_CAP, FEATURES, ActionSweep

PEN = [FEATURES.index(f) for f in ("pen_max", "pen_sum", "contact_frac", "pen_first", "pen_moves", "pen_lift",
                                   "pen_final")]
CLEAR = FEATURES.index("clear_final")


@pytest.fixture(scope="module")
def env() -> HookDisentangleEnv:
    return HookDisentangleEnv(task="3C", observation="egocentric")


def _clear_the_others(env: HookDisentangleEnv) -> tuple[int, list[int], np.ndarray, np.ndarray]:
    """Reset, then move every hook but the grasped one 0.3 m away: (grasped, others, pos, quat)."""
    env.reset(seed=3)
    g = int(env.episode_task.grasped)
    scene = env.scene
    pos, quat = scene.hook_positions().copy(), scene.hook_quaternions().copy()
    others = [i for i in range(scene.n_hooks) if i != g]
    for k, i in enumerate(others):
        pos[i] = [0.3 if k == 0 else -0.3, 0.3, pos[i, 2]]
    scene.set_hook_poses(pos, quat)
    return g, others, pos, quat


def test_a_hook_in_one_actions_way_shows_in_that_action_alone(env: HookDisentangleEnv) -> None:
    g, others, pos, quat = _clear_the_others(env)
    sweep = ActionSweep(env.physics)
    free = sweep.sweep(g)
    assert free.shape == (12, len(FEATURES))
    assert np.all(free[:, PEN] == 0.0)  # nothing to run into
    assert np.allclose(free[:, CLEAR], CLEAR_CAP)
    # one hook 10 cm along +x from the grasped one: three +x steps (15 cm) reach it, the first
    # (5 cm) does not, and -x moves away from it
    placed = pos.copy()
    placed[others[0]] = pos[g] + np.array([0.10, 0.0, 0.0])
    env.scene.set_hook_poses(placed, quat)
    f = sweep.sweep(g)
    names = env.actions.names
    plus_x, minus_x = f[names.index("+x")], f[names.index("-x")]
    assert plus_x[FEATURES.index("pen_moves")] > 0.005
    assert plus_x[FEATURES.index("pen_first")] == 0.0
    assert plus_x[CLEAR] < CLEAR_CAP
    assert np.all(minus_x[PEN] == 0.0)


def test_the_sweep_reads_the_physics_and_never_writes_it(env: HookDisentangleEnv) -> None:
    env.reset(seed=5)
    data = env.scene.data
    before = (data.qpos.copy(), data.qvel.copy(), data.mocap_pos.copy(), data.ncon)
    sweep = ActionSweep(env.physics)
    first = sweep.sweep(int(env.episode_task.grasped))
    assert np.array_equal(before[0], data.qpos) and np.array_equal(before[1], data.qvel)
    assert np.array_equal(before[2], data.mocap_pos) and before[3] == data.ncon
    assert np.array_equal(first, sweep.sweep(int(env.episode_task.grasped)))  # deterministic


def test_an_episode_with_the_sweep_observation_is_the_same_episode() -> None:
    plain = HookDisentangleEnv(task="3C", observation="egocentric")
    swept = HookDisentangleEnv(task="3C", observation="egocentric-sweep")
    o1, _ = plain.reset(seed=3)
    o2, _ = swept.reset(seed=3)
    assert swept.observation_space.shape == (o1.size + 12 * len(FEATURES),)
    assert np.array_equal(o1, o2[:o1.size])
    for a in (6, 10, 2):
        r1, r2 = plain.step(a), swept.step(a)
        assert np.array_equal(r1[0], r2[0][:o1.size]) and r1[1:4] == r2[1:4]
        assert swept.observation_space.contains(r2[0])
        if r1[2] or r1[3]:
            break


def test_bad_sweep_settings_are_refused(env: HookDisentangleEnv) -> None:
    env.reset(seed=3)
    for kwargs, word in (({"repeats": 0}, "repeats"), ({"substeps": 0}, "substeps"), ({"lift": -0.1}, "lift"),
                         ({"repeats": 1.5}, "repeats")):
        with pytest.raises(InvalidConfigError, match=word):
            ActionSweep(env.physics, **kwargs)
    sweep = ActionSweep(env.physics)
    for bad in (-1, 3, 1.5):
        with pytest.raises(InvalidConfigError, match="grasped hook"):
            sweep.sweep(bad)  # type: ignore[arg-type]
