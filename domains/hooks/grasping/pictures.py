"""Pictures of grasps on a point cloud and of their height-map features (matplotlib, PNG).

``plot_grasps`` draws a top view (points coloured by height, each grasp as its two open pads'
footprints joined by the closing line, numbered by rank, green if it passed the stability
test, red if not, grey if untested) and a 3-D view with the approach axes.
``plot_feature`` shows a grasp's 16 x 16 height map next to the cloud around it.
``plot_recorded_scene`` redraws a recorded scene of a TAG dataset with its TAGs coloured by
any per-TAG verdict (e.g. accepted or rejected by an affordance filter).
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from domains.hooks.figures import save_figure
from domains.hooks.grasping.antipodal import GripperGeometry
from domains.hooks.grasping.features import HeightMapConfig, yaw_axes
from domains.hooks.grasping.protocol import GraspSet

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plot_feature", "plot_grasps", "plot_recorded_scene"]


def _figure(width: float, height: float) -> tuple[ModuleType, Figure]:
    """``matplotlib.pyplot`` on the Agg backend and a new figure of that size (inches)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=(width, height), dpi=110)


def _pad_corners(grasps: GraspSet, i: int, grip: GripperGeometry) -> list[np.ndarray]:
    """World corners (4, 3) of each open pad's face rectangle in the x-y plane of the grasp."""
    fx, fy, _ = grip.pad_half_size
    inner = min(grasps.width[i] / 2.0 + grip.open_clearance, grip.max_opening / 2.0)
    r, p = grasps.rotation_world[i], grasps.position_world[i]
    out = []
    for sign in (1.0, -1.0):
        xs = sign * np.array([inner, inner + 2 * fx, inner + 2 * fx, inner])
        ys = np.array([-fy, -fy, fy, fy])
        local = np.stack([xs, ys, np.zeros(4)], axis=1)
        out.append(local @ r.T + p)
    return out


def plot_grasps(
    points_world: np.ndarray,
    grasps: GraspSet,
    path: str | Path,
    *,
    stable: np.ndarray | None = None,
    title: str = "",
    table_z: float = 0.0,
    gripper: GripperGeometry | None = None,
    extent: float | None = None,
    notes: list[str] | None = None,
    top_title: str = "top view: open pads, closing line, rank",
) -> Path:
    """Save the top and 3-D views of ``grasps`` on ``points_world`` (N, 3) to ``path``;
    green/red by ``stable`` (grey without), each grasp labelled by ``notes[i]`` (default: i)."""
    grip = gripper or GripperGeometry()
    plt, fig = _figure(12.0, 5.6)
    obj = points_world[:, 2] > table_z + 0.002
    pts = points_world[obj]
    centre = pts[:, :2].mean(axis=0) if pts.shape[0] else np.zeros(2)
    half = extent if extent is not None else (
        float(np.abs(pts[:, :2] - centre).max()) + 0.02 if pts.shape[0] else 0.1)
    colours = ["0.5"] * len(grasps) if stable is None else ["tab:green" if s else "tab:red" for s in stable]

    ax = fig.add_subplot(1, 2, 1)
    sc = ax.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2] * 1e3, s=1.0, cmap="viridis", linewidths=0)
    fig.colorbar(sc, ax=ax, label="height above the plate (mm)", fraction=0.046)
    for i in range(len(grasps)):
        for corners in _pad_corners(grasps, i, grip):
            ax.fill(corners[:, 0], corners[:, 1], facecolor=colours[i], edgecolor="k", lw=0.5, alpha=0.8)
        if grasps.contacts_world is not None:
            c = grasps.contacts_world[i]
            ax.plot(c[:, 0], c[:, 1], "-", color=colours[i], lw=1.2)
        p = grasps.position_world[i]
        ax.annotate(str(i) if notes is None else notes[i], p[:2], xytext=(4, 4), textcoords="offset points",
                    fontsize=8, color="k")
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world y (m)")
    ax.set_title(top_title)

    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    sub = pts[:: max(1, pts.shape[0] // 6000)]
    ax3.scatter(sub[:, 0], sub[:, 1], sub[:, 2], c=sub[:, 2], s=1.0, cmap="viridis", linewidths=0)
    for i in range(len(grasps)):
        p, r = grasps.position_world[i], grasps.rotation_world[i]
        a = r[:, 2]
        start = p - 0.04 * a
        ax3.quiver(*start, *(0.04 * a), color=colours[i], arrow_length_ratio=0.25, lw=1.2)
        x = r[:, 0] * (grasps.width[i] / 2.0 + grip.open_clearance)
        seg = np.stack([p - x, p + x])
        ax3.plot(seg[:, 0], seg[:, 1], seg[:, 2], color=colours[i], lw=2.0)
    ax3.set_xlim(centre[0] - half, centre[0] + half)
    ax3.set_ylim(centre[1] - half, centre[1] + half)
    ax3.set_zlim(0.0, max(0.1, float(pts[:, 2].max()) + 0.04) if pts.shape[0] else 0.1)
    ax3.set_box_aspect((1.0, 1.0, 0.6))
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.view_init(elev=35, azim=-60)
    ax3.set_title("approach axes and pad openings")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = save_figure(fig, Path(path))
    plt.close(fig)
    return out


def plot_feature(
    points_world: np.ndarray,
    grasps: GraspSet,
    index: int,
    path: str | Path,
    *,
    config: HeightMapConfig | None = None,
    title: str = "",
) -> Path:
    """Save grasp ``index``'s local height map (the first ``cells**2`` features) beside the
    cloud it was computed from."""
    cfg = config or HeightMapConfig()
    plt, fig = _figure(10.0, 4.6)
    g = grasps.position_world[index]
    u = yaw_axes(grasps.rotation_world[index : index + 1])[0]
    v = np.array([-u[1], u[0]])
    half = cfg.extent / 2.0
    ax = fig.add_subplot(1, 2, 1)
    near = np.all(np.abs(points_world[:, :2] - g[:2]) < 1.6 * half, axis=1)
    pts = points_world[near]
    sc = ax.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2] * 1e3, s=2.0, cmap="viridis", linewidths=0)
    fig.colorbar(sc, ax=ax, label="height (mm)", fraction=0.046)
    square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * half
    outline = g[:2] + square[:, :1] * u + square[:, 1:] * v
    ax.plot(outline[:, 0], outline[:, 1], "w-", lw=1.5)
    ax.arrow(g[0], g[1], 0.6 * half * u[0], 0.6 * half * u[1], color="r", width=0.0008)
    ax.set_aspect("equal")
    ax.set_title("cloud; the map's square, closing axis (red)")
    ax2 = fig.add_subplot(1, 2, 2)
    grid = grasps.features[index][: cfg.cells**2].reshape(cfg.cells, cfg.cells) * 1e3  # the local map
    im = ax2.imshow(grid, origin="lower", cmap="viridis", extent=(-half, half, -half, half))
    fig.colorbar(im, ax=ax2, label="height - grasp height (mm)", fraction=0.046)
    ax2.set_xlabel("along the closing axis (m)")
    ax2.set_ylabel("along the pads (m)")
    ax2.set_title(f"feature: {cfg.cells} x {cfg.cells} height map")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = save_figure(fig, Path(path))
    plt.close(fig)
    return out


def scene_pictures(task: str, scene_id: int, out_dir: str | Path, *, seed: int = 0) -> list[Path]:
    """Pictures of scene ``scene_id`` of a collection (``SeedSequence([seed, scene_id])``):
    its top-10 grasps with their stability-test outcomes, and the best grasp's feature.
    Writes ``grasps_<task>_<scene>.png`` and ``grasps_<task>_<scene>_feature.png``."""
    from domains.hooks.grasping.collect import CollectConfig, _Worker
    from domains.hooks.sim.tangles import make_tangle

    worker = _Worker(CollectConfig(task=task, seed=seed))
    rng = np.random.default_rng(np.random.SeedSequence([seed, scene_id]))
    tangle = make_tangle(worker.scene, rng, worker.config.tangle)
    cloud = worker.camera.point_cloud(frame="camera")
    pose = worker.camera.world_from_camera()
    grasps = worker.generator.generate(cloud.points, pose, k=worker.config.grasps_per_scene, rng=rng)
    stable = np.array([
        worker.test.run(tangle.state, grasps.position_world[i], grasps.rotation_world[i], grasps.width[i]).stable
        for i in range(len(grasps))
    ], dtype=bool)
    world = cloud.points @ pose[:3, :3].T + pose[:3, 3]
    name = f"grasps_{task.replace('+', 'plus')}_{scene_id}"
    out = Path(out_dir)
    title = (f"{task}, scene {scene_id}: {len(grasps)} grasps, {int(stable.sum())} stable "
             "(green) / failed (red)")
    return [
        plot_grasps(world, grasps, out / f"{name}.png", stable=stable, title=title),
        plot_feature(world, grasps, 0, out / f"{name}_feature.png", title=f"{task}, scene {scene_id}, grasp 0"),
    ]


def plot_recorded_scene(tags_path: str | Path, scene_id: int, verdict: dict[int, bool], path: str | Path, *,
                        notes: dict[int, str] | None = None, title: str = "",
                        top_title: str = "top view: green accepted, red rejected") -> Path:
    """Redraw scene ``scene_id`` of the TAG dataset at ``tags_path`` from its recorded settled
    state (the camera's point cloud, re-rendered) with the TAGs of ``verdict`` (dataset row ->
    True for green, False for red) and their ``notes``; rows of other scenes are an error."""
    from domains.hooks.errors import InvalidConfigError
    from domains.hooks.grasping.collect import CollectConfig, _resolved_backend
    from domains.hooks.grasping.dataset import TAGDataset
    from domains.hooks.sim.camera import DepthCamera
    from domains.hooks.sim.scene import HookScene

    ds = TAGDataset.open(tags_path)
    cfg = CollectConfig(**{**ds.manifest.collect_config, "task": ds.manifest.task})
    sid = ds.column("scene_id")
    rows = np.array(sorted(verdict), dtype=np.int64)
    if rows.size == 0 or rows.min() < 0 or rows.max() >= sid.size or np.any(sid[rows] != scene_id):
        raise InvalidConfigError(f"verdict must name rows of scene {scene_id} of {tags_path}")
    table = ds.scene_table()
    at = np.flatnonzero(table["scene_id"] == scene_id)
    scene = HookScene.build(cfg.task, cfg.physics, cfg.scene)
    scene.set_state(np.asarray(table["state"][at[0]]))
    camera = DepthCamera(scene, "top", backend=_resolved_backend(cfg.camera_backend))
    world = camera.point_cloud(frame="world").points
    cols = {n: np.asarray(ds.column(n))[rows] for n in ("position_camera", "rotation_camera", "position_world",
                                                         "rotation_world", "width", "score", "features")}
    grasps = GraspSet(**cols)
    return plot_grasps(world, grasps, path, stable=np.array([verdict[int(r)] for r in rows]), title=title,
                       gripper=cfg.generator.gripper, top_title=top_title,
                       notes=None if notes is None else [notes.get(int(r), "") for r in rows])


if __name__ == "__main__":  # python -m domains.hooks.grasping.pictures TASK SCENE OUT_DIR
    import sys

    for written in scene_pictures(sys.argv[1], int(sys.argv[2]), sys.argv[3]):
        print(written)
