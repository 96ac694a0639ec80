"""Tangled starts: deterministic, settled, on the plate, non-penetrating, entangled."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from domains.hooks.errors import InvalidConfigError, TangleGenerationError
from domains.hooks.sim.config import PhysicsConfig
from domains.hooks.sim.geometry import PLATE_HALF_SIZE, PLATE_TOP_Z
from domains.hooks.sim.scene import HookScene, build_spec
from domains.hooks.sim.tangles import (
    TangleConfig,
    entanglement,
    hook_penetration,
    make_tangle,
    random_quaternions,
    tangle_from_attempt_seed,
)


@pytest.fixture(scope="module")
def scene_3c() -> HookScene:
    return HookScene.build("3C", with_gripper=False)


def _deepest_hook_hook_contact(scene: HookScene, state: np.ndarray, with_gripper: bool = False) -> float:
    """Independent check: a fresh model without sleeping, contacts from one forward pass."""
    check = HookScene.build(scene.task, PhysicsConfig(sleep=False), with_gripper=with_gripper)
    check.set_state(state)
    d = check.data
    depth = 0.0
    for c in d.contact[: d.ncon] if d.ncon else []:
        h1, h2 = check.hook_of_geom[c.geom1], check.hook_of_geom[c.geom2]
        if h1 >= 0 and h2 >= 0 and h1 != h2:
            depth = max(depth, -c.dist)
    return depth


def test_deterministic_from_seed(scene_3c: HookScene) -> None:
    a = make_tangle(scene_3c, np.random.default_rng(7))
    b = make_tangle(scene_3c, np.random.default_rng(7))
    np.testing.assert_array_equal(a.state, b.state)
    assert a.attempts == b.attempts and a.attempt_seed == b.attempt_seed
    c = make_tangle(scene_3c, np.random.default_rng(8))
    assert not np.array_equal(a.hook_pos, c.hook_pos)


def test_attempt_seed_reproduces_in_one_attempt(scene_3c: HookScene) -> None:
    for seed in range(6):
        first = make_tangle(scene_3c, np.random.default_rng(seed))
        if first.attempts > 1:
            break
    assert first.attempts > 1  # seeds 0..5 include a rejected first attempt
    again = tangle_from_attempt_seed(scene_3c, first.attempt_seed)
    assert again.attempts == 1
    np.testing.assert_array_equal(again.state, first.state)


@pytest.mark.parametrize("task", ["2C", "4C", "3C+", "3S"])
def test_settled_on_plate_without_penetration(task: str) -> None:
    scene = HookScene.build(task, with_gripper=False)
    for seed in range(3):
        result = make_tangle(scene, np.random.default_rng(seed))
        assert _deepest_hook_hook_contact(scene, result.state) <= 1e-3
        # settled: a further 0.2 s moves no keypoint by more than two millimetres, and the
        # hooks are then still on the plate
        scene.set_state(result.state)
        before = scene.keypoints()
        scene.step(100)
        assert np.abs(scene.keypoints() - before).max() < 2e-3
        assert np.all(np.abs(scene.hook_positions()[:, :2]) < PLATE_HALF_SIZE)
        assert np.all(scene.hook_positions()[:, 2] > PLATE_TOP_Z)
        # piled up: every hook touches another hook or lies within reach of one
        assert np.linalg.norm(result.hook_pos - result.hook_pos.mean(0), axis=1).max() < 0.12


def test_leaves_scene_in_the_result_state(scene_3c: HookScene) -> None:
    result = make_tangle(scene_3c, np.random.default_rng(3))
    np.testing.assert_array_equal(scene_3c.get_state(), result.state)
    np.testing.assert_array_equal(scene_3c.hook_positions(), result.hook_pos)


def _independent_lift_fraction(scene: HookScene, state: np.ndarray) -> tuple[float, np.ndarray]:
    """Entanglement measured without :func:`entanglement`: a fresh model (no sleeping) with a
    mocap body welded (stiff weld, one at a time) to each hook in turn, raised 0.1 m in 0.5 s;
    the share of hooks whose lift raises another hook's centre by more than 0.02 m, and the
    (n, n) rises."""
    spec = build_spec(scene.task.name, PhysicsConfig(sleep=False), with_gripper=False)
    spec.worldbody.add_body(name="lifter", mocap=True)
    for i in range(scene.n_hooks):  # weld: body frames coincide (relpose identity)
        spec.add_equality(type=mujoco.mjtEq.mjEQ_WELD, name1="lifter", name2=f"hook{i}",
                          objtype=mujoco.mjtObj.mjOBJ_BODY, active=False, solref=[0.004, 1.0],
                          data=[0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0])
    m = spec.compile()
    d = mujoco.MjData(m)
    scene.set_state(state)
    qpos, qvel = scene.data.qpos.copy(), scene.data.qvel.copy()
    bodies = [m.body(f"hook{i}").id for i in range(scene.n_hooks)]
    steps = round(0.5 / m.opt.timestep)
    rises = np.zeros((scene.n_hooks, scene.n_hooks))
    for i in range(scene.n_hooks):
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = qpos, qvel
        d.eq_active[:] = 0
        d.eq_active[i] = 1
        mujoco.mj_forward(m, d)
        start = d.xpos[bodies].copy()
        d.mocap_pos[0], d.mocap_quat[0] = d.xpos[bodies[i]], d.xquat[bodies[i]]
        for _ in range(steps):
            d.mocap_pos[0, 2] += 0.1 / steps
            mujoco.mj_step(m, d)
        rises[i] = d.xpos[bodies, 2] - start[:, 2]
    dragged = (rises > 0.02) & ~np.eye(scene.n_hooks, dtype=bool)
    return float(dragged.any(axis=1).mean()), rises


DOCUMENTED_3CPLUS_ENTANGLEMENT = 0.775
"""docs/results/simulation.md: mean entanglement of 3C+ starts over 200 seeds (standard error 0.016)."""


@pytest.mark.slow
def test_entangled_as_documented_by_an_independent_lift_test() -> None:
    """12 seeds: the per-seed spread (about 0.23) gives a standard error of about 0.065, so the
    mean must lie within 0.2 (3 standard errors) of the documented 0.775; the library's own
    measure must agree with the independent one within 0.1 on the same starts."""
    scene = HookScene.build("3C+", with_gripper=False)
    independent, library = [], []
    for seed in range(12):
        result = make_tangle(scene, np.random.default_rng(seed))
        fraction, rises = _independent_lift_fraction(scene, result.state)
        assert np.all(np.diag(rises) > 0.09)  # the weld really lifted each hook
        independent.append(fraction)
        e = entanglement(scene, result.state)
        assert 0.0 <= e.strict_fraction <= e.fraction
        library.append(e.fraction)
        np.testing.assert_array_equal(scene.get_state(), result.state)  # left as found
    assert abs(np.mean(independent) - DOCUMENTED_3CPLUS_ENTANGLEMENT) <= 0.2, independent
    assert abs(np.mean(library) - np.mean(independent)) <= 0.1, (library, independent)


def test_separated_hooks_are_not_entangled() -> None:
    scene = HookScene.build("2C", with_gripper=False)
    scene.set_hook_poses(np.array([[-0.07, 0.0, 0.007], [0.07, 0.0, 0.007]]), np.tile([1.0, 0, 0, 0], (2, 1)))
    scene.step(200)
    e = entanglement(scene, scene.get_state())
    assert e.fraction == 0.0 and e.strict_fraction == 0.0
    assert np.abs(e.rise[0, 1]) < 1e-3 and np.abs(e.rise[1, 0]) < 1e-3


def test_hanging_hook_counts_as_strictly_entangled() -> None:
    """A C hook hung by its back bar on another's arm: lifting the carrier lifts it."""
    scene = HookScene.build("2C", with_gripper=False)
    # hook 0 lies flat, arms up; hook 1 stands on edge, its back bar resting across
    # hook 0's left arm (x = 0.043) from the far side, arms down around it.
    flat = [1.0, 0.0, 0.0, 0.0]
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    hanging = [0.0, c, s, 0.0]  # half turn about (1, 1, 0): back bar along y, arms down (-z)
    scene.set_hook_poses(np.array([[0.0, 0.0, 0.007], [0.043, 0.0, 0.05 + 0.007 + 0.0005]]),
                         np.array([flat, hanging]))
    scene.step(300)
    e = entanglement(scene, scene.get_state())
    assert e.rise[0, 1] > 0.05 and e.hanging[0, 1]
    assert e.fraction == e.strict_fraction == 0.5  # lifting hook 1 leaves hook 0 on the plate


def test_hook_lying_on_top_is_not_hanging() -> None:
    scene = HookScene.build("2C", with_gripper=False)
    flat = [1.0, 0.0, 0.0, 0.0]
    # hook 1 lies flat on hook 0, rotated 90 degrees about z, resting across both arms
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    scene.set_hook_poses(np.array([[0.0, 0.0, 0.007], [0.0, 0.0, 0.05 + 0.007 + 0.0005]]),
                         np.array([flat, [c, 0.0, 0.0, s]]))
    scene.step(300)
    e = entanglement(scene, scene.get_state())
    assert e.rise[0, 1] > 0.05  # carried along
    assert not e.hanging[0, 1] and e.strict_fraction == 0.0


def test_gripper_is_parked_and_restored() -> None:
    scene = HookScene.build("2C")
    contype = scene.model.geom_contype.copy()
    gravity = scene.model.opt.gravity.copy()
    result = make_tangle(scene, np.random.default_rng(0))
    np.testing.assert_array_equal(scene.model.geom_contype, contype)
    np.testing.assert_array_equal(scene.model.opt.gravity, gravity)
    assert scene.sleep_enabled
    base = scene.model.body("gripper/base").id
    assert scene.data.xpos[base][2] > 0.5  # still parked far above the pile
    assert _deepest_hook_hook_contact(scene, result.state, with_gripper=True) <= 1e-3


def test_config_and_errors(scene_3c: HookScene) -> None:
    with pytest.raises(ValueError, match="Extra inputs"):
        TangleConfig(spreed=0.01)
    with pytest.raises(InvalidConfigError, match=r"numpy\.random\.Generator"):
        make_tangle(scene_3c, 0)  # type: ignore[arg-type]
    impossible = TangleConfig(max_separation_steps=1, max_attempts=2)
    with pytest.raises(TangleGenerationError, match=r"in 2 attempts \(failure codes \[1, 1\]"):
        make_tangle(scene_3c, np.random.default_rng(0), impossible)


def test_hook_penetration_reads_hook_pairs_only(scene_3c: HookScene) -> None:
    rng = np.random.default_rng(0)
    scene_3c.set_hook_poses(np.tile([0.0, 0.0, 0.1], (3, 1)), random_quaternions(rng, 3))
    assert hook_penetration(scene_3c) > 1e-3  # all three at one point
    scene_3c.set_hook_poses(np.array([[0, 0, 0.3], [0, 0, 0.5], [0, 0, 0.7]]), random_quaternions(rng, 3))
    mujoco.mj_forward(scene_3c.model, scene_3c.data)
    assert hook_penetration(scene_3c) == 0.0
