"""Fixed scenes and the antipodal generator's output on them, recorded once
(``python tests/hooks/grasping/antipodal_reference.py`` rewrites ``data/antipodal_reference.npz``), so a
refactor of the generator can be checked to return exactly the same candidates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from grasping_scenes import render_boxes

from domains.hooks.grasping import AntipodalConfig, AntipodalGenerator, HeightMapConfig

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "antipodal_reference.npz"
SEEDS = (0, 1, 2, 3)
FIELDS = ("position_world", "rotation_world", "width", "score", "features", "contacts_world")


def scene(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """3-5 bars from ``seed``: random centres, yaws and heights, so they cross and pile up."""
    rng = np.random.default_rng(seed)
    boxes = []
    for level in range(int(rng.integers(3, 6))):
        centre = (*rng.uniform(-0.04, 0.04, size=2), 0.007 + 0.014 * (level % 2))
        half = (float(rng.uniform(0.03, 0.06)), 0.007, 0.007)
        boxes.append((centre, half, float(rng.uniform(0.0, np.pi))))
    return render_boxes(boxes, width=240, height=180)


def generate(seed: int) -> dict[str, np.ndarray]:
    """The generator's grasps and stage counts on :func:`scene` (``seed``), k = 10, with the
    local height map alone (the features of the recording; the context map has its own tests)."""
    cloud, pose = scene(seed)
    gen = AntipodalGenerator(AntipodalConfig(features=HeightMapConfig()))
    gs, stats = gen.generate_with_stats(cloud, pose, k=10, rng=np.random.default_rng(seed))
    out = {f: np.asarray(getattr(gs, f)) for f in FIELDS}
    out["stats"] = np.array([getattr(stats, f) for f in stats.__dataclass_fields__], dtype=np.int64)
    return out


if __name__ == "__main__":  # pragma: no cover
    arrays = {f"{seed}_{k}": v for seed in SEEDS for k, v in generate(seed).items()}
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REFERENCE, **arrays)
    print(REFERENCE, {s: int(arrays[f"{s}_width"].shape[0]) for s in SEEDS},
          {s: arrays[f"{s}_stats"].tolist() for s in SEEDS})
