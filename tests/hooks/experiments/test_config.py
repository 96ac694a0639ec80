"""FrozenConfig: every domain config reports a bad value as one line naming the field, the value
given and what is expected (no pydantic multi-line text, no web link)."""

from __future__ import annotations

import pytest

from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig
from domains.hooks.sim.config import PhysicsConfig


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda: RunConfig(grasps=0), "invalid RunConfig: grasps = 0: expected >= 1"),
        (lambda: RunConfig(grasps="many"), "invalid RunConfig: grasps = 'many': expected a valid integer"),
        (lambda: RunConfig(colect={}), "invalid RunConfig: colect = {}: unknown field"),
        (lambda: RunConfig(collect={"camera_backend": "x"}),
         "invalid RunConfig: collect: camera_backend = 'x': expected 'auto', 'gl' or 'raycast'"),
        (lambda: RunConfig(collect={"train": 0.9}),
         "invalid RunConfig: collect: train 0.9 + validation 0.2 must leave test scenes"),
        (lambda: PhysicsConfig(iterations=0, impratio=-1.0),
         "invalid PhysicsConfig: impratio = -1.0: expected > 0; iterations = 0: expected >= 1"),
    ],
)
def test_bad_values_are_one_line(make, expected) -> None:
    with pytest.raises(InvalidConfigError) as info:
        make()
    text = str(info.value)
    assert text.startswith(expected), text
    assert "\n" not in text and "https://" not in text and "errors.pydantic" not in text
