"""Hook geometry and the task table against docs/reference.md, *Hook geometry*."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from domains.hooks.errors import HookDomainError, UnknownTaskError
from domains.hooks.sim.geometry import (
    HOOK_BAR_HALF_WIDTH,
    HOOK_TYPES,
    PLATE_HALF_SIZE,
    TASKS,
    TaskSpec,
    get_task,
    hook_boxes,
    hook_keypoint_names,
    hook_keypoints,
    hook_mass,
)


def test_c_hook_matches_reference() -> None:
    back, left, right = hook_boxes("C")
    assert back.half_size == (0.05, 0.007, 0.007) and back.mass == 0.02 and back.pos == (0, 0, 0)
    assert left.half_size == right.half_size == (0.007, 0.007, 0.025)
    assert left.pos == (0.043, 0.0, 0.018) and right.pos == (-0.043, 0.0, 0.018)
    assert left.mass == right.mass == 0.01
    assert hook_mass("C") == pytest.approx(0.04)


def test_c_plus_hook_matches_reference() -> None:
    boxes = hook_boxes("C+")
    assert len(boxes) == 5
    assert boxes[1].half_size == (0.007, 0.007, 0.03)
    ends = [b for b in boxes if b.half_size == (0.015, 0.007, 0.007)]
    assert len(ends) == 2 and all(b.pos[2] == 0.046 for b in ends)
    # end bars point inward from the arms and their tops are flush with the arm tops
    assert all(abs(b.pos[0]) < 0.043 for b in ends)
    assert boxes[1].pos[2] + boxes[1].half_size[2] == pytest.approx(0.046 + 0.007)


def test_s_hook_matches_reference() -> None:
    centre, up, down, top, bottom = hook_boxes("S")
    assert centre.half_size == (0.025, 0.007, 0.007) and centre.mass == 0.02
    assert (up.pos[0], up.pos[2]) == (0.018, 0.032) and (down.pos[0], down.pos[2]) == (-0.018, -0.032)
    assert top.pos[2] == 0.064 and bottom.pos[2] == -0.064
    np.testing.assert_allclose(hook_keypoints("S"), [
        [0, 0, 0], [0.011, 0, 0.032], [0, 0, 0.057], [-0.011, 0, -0.032], [0, 0, -0.057]])


@pytest.mark.parametrize("hook_type", HOOK_TYPES)
def test_bars_have_square_section_and_connect(hook_type: str) -> None:
    boxes = hook_boxes(hook_type)
    for box in boxes:
        assert sorted(box.half_size)[:2] == [HOOK_BAR_HALF_WIDTH] * 2
    # every box touches or overlaps another (axis-aligned extents intersect)
    lo = np.array([np.subtract(b.pos, b.half_size) for b in boxes])
    hi = np.array([np.add(b.pos, b.half_size) for b in boxes])
    touching = {i: set() for i in range(len(boxes))}
    for i, j in itertools.combinations(range(len(boxes)), 2):
        if np.all(lo[i] <= hi[j] + 1e-12) and np.all(lo[j] <= hi[i] + 1e-12):
            touching[i].add(j)
            touching[j].add(i)
    seen, frontier = {0}, [0]
    while frontier:
        for j in touching[frontier.pop()] - seen:
            seen.add(j)
            frontier.append(j)
    assert seen == set(range(len(boxes))), f"{hook_type} hook is not one connected piece"


@pytest.mark.parametrize("hook_type", HOOK_TYPES)
def test_keypoints_centre_first_and_inside_the_hook(hook_type: str) -> None:
    kp = hook_keypoints(hook_type)
    assert kp.shape == (len(hook_keypoint_names(hook_type)), 3)
    assert hook_keypoint_names(hook_type)[0] == "centre"
    np.testing.assert_array_equal(kp[0], 0.0)
    extent = np.max([np.abs(b.pos) + b.half_size for b in hook_boxes(hook_type)], axis=0)
    assert np.all(np.abs(kp) <= extent)


def test_tasks() -> None:
    assert list(TASKS) == ["2C", "3C", "4C", "3C+", "3S"]
    assert get_task("4C").hook_types == ("C",) * 4
    assert get_task("3C+").n_hooks == 3
    custom = TaskSpec("1S", ("S",))
    assert get_task(custom) is custom
    assert PLATE_HALF_SIZE == 0.15


def test_unknown_task_error_lists_valid_names() -> None:
    with pytest.raises(UnknownTaskError, match=r"unknown task '5C'; expected one of '2C', '3C'"):
        get_task("5C")
    with pytest.raises(KeyError):
        get_task("C")
    with pytest.raises(HookDomainError, match="unknown hook type 'Z'"):
        hook_boxes("Z")  # type: ignore[arg-type]
    with pytest.raises(UnknownTaskError):
        get_task(TaskSpec("bad", ("Q",)))  # type: ignore[arg-type]
