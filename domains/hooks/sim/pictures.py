"""Pictures of tangled starts: side view, top view and the grasp camera's depth image.

With OpenGL the side and top views are colour renders; without it (raycast backend) they are
shaded depth images from the same cameras, so a machine without GL still gets pictures.
Files are written atomically (:func:`domains.hooks.figures.save_png`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from domains.hooks.errors import RenderingUnavailableError
from domains.hooks.figures import save_png
from domains.hooks.sim.camera import DepthCamera, depth_to_image, render_rgb
from domains.hooks.sim.scene import SIDE_CAMERA, TOP_CAMERA, HookScene
from domains.hooks.sim.tangles import TangleConfig, make_tangle

__all__ = ["render_tangle", "tangle_panels"]


def _view(scene: HookScene, camera: str, width: int, height: int) -> np.ndarray:
    try:
        return render_rgb(scene, camera, width, height)
    except RenderingUnavailableError:
        with DepthCamera(scene, camera, width, height, backend="raycast", hidden_groups=()) as cam:
            return depth_to_image(cam.depth())


def tangle_panels(scene: HookScene, width: int = 320, height: int = 240) -> dict[str, np.ndarray]:
    """The scene's current state as ``{"side", "top", "depth"}`` (H, W, 3) uint8 images."""
    with DepthCamera(scene, TOP_CAMERA, width, height) as cam:
        depth = cam.depth()
    finite = depth[np.isfinite(depth)]
    far = float(finite.max()) if finite.size else 1.0
    return {
        "side": _view(scene, SIDE_CAMERA, width, height),
        "top": _view(scene, TOP_CAMERA, width, height),
        # shade the top 0.15 m above the plate: the pile, not the table
        "depth": depth_to_image(depth, near=far - 0.15, far=far),
    }


def render_tangle(task: str, seed: int, out_dir: Path | str, *, width: int = 320,
                  height: int = 240, config: TangleConfig | None = None,
                  composite: Path | str | None = None) -> list[Path]:
    """Generate the tangle of ``task`` from ``seed`` and save side / top / depth PNGs into
    ``out_dir`` (``tangle_<task>_seed<seed>_<view>.png``); with ``composite``, also the three
    panels side by side in one file. Returns the written paths."""
    scene = HookScene.build(task, with_gripper=False)
    make_tangle(scene, np.random.default_rng(seed), config)
    panels = tangle_panels(scene, width, height)
    out = Path(out_dir)
    stem = f"tangle_{task.replace('+', 'plus')}_seed{seed}"
    paths = [save_png(image, out / f"{stem}_{view}.png") for view, image in panels.items()]
    if composite is not None:
        paths.append(save_png(np.concatenate(list(panels.values()), axis=1), Path(composite)))
    return paths
