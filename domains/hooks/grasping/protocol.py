"""The task-agnostic grasp (TAG) generator protocol and the grasp containers.

A TAG generator maps a point cloud seen by a camera to its best ``k`` grasps. Any object with a
``name``, a ``feature_dim`` and a ``generate`` method of the signature below plugs in (a
structural :class:`typing.Protocol`; no inheritance needed). :func:`check_tag_generator` is the
conformance check a user runs on their own generator.

Gripper frame convention (every rotation here is ``parent_from_grasp``, columns are the grasp
axes expressed in the parent frame):

* origin: the grasp centre, the midpoint between the two contact points (where the centres of
  the two finger pads meet the object);
* ``x`` (column 0): the closing axis, from contact 0 towards contact 1; the fingers close along
  +-x. A grasp and its 180 degree turn about ``z`` are the same physical grasp;
* ``z`` (column 2): the approach axis, the direction the gripper travels while approaching,
  from the palm into the object (a top-down grasp has ``z = (0, 0, -1)`` in the world);
* ``y = z x x`` (column 1): along the pads' faces, across the closing motion.

Poses are given in the camera frame and in the world frame; ``world = T_wc @ camera`` with
``T_wc`` the camera pose (world from camera, 4 x 4).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from affordance.errors import CheckFailedError, NonFiniteError, ShapeError

__all__ = [
    "POSE_DIM",
    "Grasp",
    "GraspSet",
    "TAGGenerator",
    "as_pose_matrix",
    "check_rotations",
    "check_tag_generator",
    "map_inputs",
    "pose_vectors",
]

POSE_DIM = 12
"""Columns of a grasp's pose in the MAP input: position (3) + row-major rotation (9)."""


def pose_vectors(position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Grasp positions (n, 3) and rotations (n, 3, 3) as the MAP input's pose part, (n, 12)
    float64: position, then the rotation flattened row-major (docs/reference.md, *MAP*)."""
    pos = np.asarray(position, dtype=np.float64).reshape(-1, 3)
    rot = np.asarray(rotation, dtype=np.float64).reshape(-1, 9)
    return np.concatenate([pos, rot], axis=1)


def map_inputs(position: np.ndarray, rotation: np.ndarray, features: np.ndarray) -> np.ndarray:
    """The MAP input of n grasps: :func:`pose_vectors` (camera frame) then the latent feature
    (n, d), as one (n, 12 + d) float64 array. Every producer of MAP inputs goes through here."""
    feats = np.asarray(features, dtype=np.float64)
    return np.concatenate([pose_vectors(position, rotation), feats.reshape(feats.shape[0], -1)], axis=1)


def as_pose_matrix(pose: np.ndarray | tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """A rigid transform as a (4, 4) float64 matrix.

    Accepts a (4, 4) homogeneous matrix or a ``(position (3,), rotation (3, 3))`` pair.
    Raises :class:`ShapeError` for anything else and :class:`NonFiniteError` for NaN/inf.
    """
    if isinstance(pose, tuple):
        if len(pose) != 2:
            raise ShapeError(f"a pose pair must be (position, rotation), got {len(pose)} items")
        pos = np.asarray(pose[0], dtype=np.float64)
        rot = np.asarray(pose[1], dtype=np.float64)
        if pos.shape != (3,) or rot.shape != (3, 3):
            raise ShapeError(
                f"a pose pair needs position (3,) and rotation (3, 3), got {pos.shape} and {rot.shape}"
            )
        mat = np.eye(4)
        mat[:3, :3] = rot
        mat[:3, 3] = pos
    else:
        mat = np.array(pose, dtype=np.float64)
        if mat.shape != (4, 4):
            raise ShapeError(f"a pose matrix must be (4, 4), got {mat.shape}")
    if not np.all(np.isfinite(mat)):
        raise NonFiniteError("the pose holds NaN or infinity")
    if not np.allclose(mat[3], (0.0, 0.0, 0.0, 1.0)):
        raise ShapeError(f"the last row of a pose matrix must be (0, 0, 0, 1), got {mat[3]}")
    check_rotations(mat[None, :3, :3], what="pose rotation")
    return mat


def check_rotations(rot: np.ndarray, *, what: str = "rotation", tol: float = 1e-5) -> None:
    """Raise :class:`ShapeError` unless ``rot`` (n, 3, 3) holds proper rotations
    (``R^T R = I`` and ``det R = +1`` within ``tol``)."""
    if rot.ndim != 3 or rot.shape[1:] != (3, 3):
        raise ShapeError(f"{what} must be (n, 3, 3), got {rot.shape}")
    if rot.shape[0] == 0:
        return
    err = np.abs(np.einsum("nji,njk->nik", rot, rot) - np.eye(3)).max()
    det = np.linalg.det(rot)
    if err > tol or np.abs(det - 1.0).max() > tol:
        raise ShapeError(
            f"{what} is not a proper rotation: max |R^T R - I| = {err:.2e}, "
            f"det in [{det.min():.6f}, {det.max():.6f}], expected orthonormal with det +1"
        )


@dataclass(frozen=True)
class Grasp:
    """One grasp: pose in the camera and world frames, width (m), score, latent feature."""

    position_camera: np.ndarray  # (3,)
    rotation_camera: np.ndarray  # (3, 3)
    position_world: np.ndarray  # (3,)
    rotation_world: np.ndarray  # (3, 3)
    width: float
    score: float
    feature: np.ndarray  # (d,) float32

    @property
    def approach_world(self) -> np.ndarray:
        """The approach axis (column 2 of the world rotation), (3,)."""
        return self.rotation_world[:, 2]

    @property
    def closing_world(self) -> np.ndarray:
        """The closing axis (column 0 of the world rotation), (3,)."""
        return self.rotation_world[:, 0]


@dataclass(frozen=True)
class GraspSet:
    """``k`` grasps as arrays, best first.

    ``contacts_world`` (k, 2, 3) is optional: generators that know their contact points
    (the antipodal one does) report them, learned ones may not.
    """

    position_camera: np.ndarray  # (k, 3) float64
    rotation_camera: np.ndarray  # (k, 3, 3) float64
    position_world: np.ndarray  # (k, 3) float64
    rotation_world: np.ndarray  # (k, 3, 3) float64
    width: np.ndarray  # (k,) float64, metres between the contacts
    score: np.ndarray  # (k,) float64, higher is better
    features: np.ndarray  # (k, d) float32
    contacts_world: np.ndarray | None = None  # (k, 2, 3) float64

    def __post_init__(self) -> None:
        k = self.width.shape[0] if self.width.ndim == 1 else -1
        expected = {
            "position_camera": (k, 3),
            "rotation_camera": (k, 3, 3),
            "position_world": (k, 3),
            "rotation_world": (k, 3, 3),
            "width": (k,),
            "score": (k,),
        }
        for name, shape in expected.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise ShapeError(f"GraspSet.{name} must be {shape} (k = len(width)), got {arr.shape}")
        if self.features.ndim != 2 or self.features.shape[0] != k:
            raise ShapeError(f"GraspSet.features must be (k={k}, d), got {self.features.shape}")
        if self.contacts_world is not None and self.contacts_world.shape != (k, 2, 3):
            raise ShapeError(
                f"GraspSet.contacts_world must be ({k}, 2, 3), got {self.contacts_world.shape}"
            )
        for name in (*expected, "features"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise NonFiniteError(f"GraspSet.{name} holds NaN or infinity")
        check_rotations(self.rotation_world, what="GraspSet.rotation_world")
        check_rotations(self.rotation_camera, what="GraspSet.rotation_camera")

    @classmethod
    def from_world(
        cls,
        position_world: np.ndarray,
        rotation_world: np.ndarray,
        width: np.ndarray,
        score: np.ndarray,
        features: np.ndarray,
        camera_pose: np.ndarray,
        contacts_world: np.ndarray | None = None,
    ) -> GraspSet:
        """Build a set from world-frame poses; the camera-frame poses follow from
        ``camera_pose`` (world from camera): ``p_c = R_wc^T (p_w - t_wc)``, ``R_c = R_wc^T R_w``."""
        t_wc = as_pose_matrix(camera_pose)
        r_wc, p_wc = t_wc[:3, :3], t_wc[:3, 3]
        pw = np.asarray(position_world, dtype=np.float64).reshape(-1, 3)  # (k, 3)
        rw = np.asarray(rotation_world, dtype=np.float64).reshape(-1, 3, 3)  # (k, 3, 3)
        return cls(
            position_camera=(pw - p_wc) @ r_wc,
            rotation_camera=np.einsum("ji,njk->nik", r_wc, rw),
            position_world=pw,
            rotation_world=rw,
            width=np.asarray(width, dtype=np.float64).reshape(-1),
            score=np.asarray(score, dtype=np.float64).reshape(-1),
            features=np.asarray(features, dtype=np.float32),
            contacts_world=None
            if contacts_world is None
            else np.asarray(contacts_world, dtype=np.float64).reshape(-1, 2, 3),
        )

    @classmethod
    def empty(cls, feature_dim: int) -> GraspSet:
        """A set with no grasps and ``feature_dim`` feature columns."""
        return cls(
            position_camera=np.zeros((0, 3)),
            rotation_camera=np.zeros((0, 3, 3)),
            position_world=np.zeros((0, 3)),
            rotation_world=np.zeros((0, 3, 3)),
            width=np.zeros(0),
            score=np.zeros(0),
            features=np.zeros((0, feature_dim), dtype=np.float32),
            contacts_world=np.zeros((0, 2, 3)),
        )

    def __len__(self) -> int:
        return int(self.width.shape[0])

    def __getitem__(self, i: int) -> Grasp:
        return Grasp(
            position_camera=self.position_camera[i],
            rotation_camera=self.rotation_camera[i],
            position_world=self.position_world[i],
            rotation_world=self.rotation_world[i],
            width=float(self.width[i]),
            score=float(self.score[i]),
            feature=self.features[i],
        )

    def pose_vectors(self, frame: str = "camera") -> np.ndarray:
        """Position and row-major flattened rotation, (k, 12): the MAP input's pose part
        (docs/reference.md, *MAP*: camera frame)."""
        if frame not in ("camera", "world"):
            raise ShapeError(f"frame must be 'camera' or 'world', got {frame!r}")
        if frame == "camera":
            return pose_vectors(self.position_camera, self.rotation_camera)  # (k, 12)
        return pose_vectors(self.position_world, self.rotation_world)


@runtime_checkable
class TAGGenerator(Protocol):
    """What a TAG generator provides.

    ``generate(cloud, camera_pose, *, k, rng, normals)``:

    * ``cloud`` (N, 3) float: points in the camera frame (metres);
    * ``camera_pose``: world from camera, (4, 4) or ``(position, rotation)``;
    * ``k``: at most this many grasps are returned, best first (scores non-increasing);
    * ``rng``: the generator's only source of randomness (same seed -> same grasps);
    * ``normals`` (N, 3) or None: per-point normals in the camera frame when the caller has them.

    Returns a :class:`GraspSet` whose ``features`` have ``feature_dim`` columns. ``name`` and
    ``feature_dim`` are read, never set: plain attributes or read-only properties both do.
    """

    @property
    def name(self) -> str: ...

    @property
    def feature_dim(self) -> int: ...

    def generate(
        self,
        cloud: np.ndarray,
        camera_pose: np.ndarray,
        *,
        k: int = 10,
        rng: np.random.Generator | None = None,
        normals: np.ndarray | None = None,
    ) -> GraspSet: ...


def _fail(msg: str) -> None:
    raise CheckFailedError(f"check_tag_generator: {msg}")


def check_tag_generator(
    generator: object,
    cloud: np.ndarray,
    camera_pose: np.ndarray,
    *,
    k: int = 10,
    seed: int = 0,
) -> GraspSet:
    """Check that ``generator`` honours the :class:`TAGGenerator` protocol on one cloud.

    Checks: the attributes exist; the input cloud is not modified; the result is a
    :class:`GraspSet` of at most ``k`` grasps with ``feature_dim`` features; scores are finite and
    non-increasing; widths are positive; the camera and world poses agree through
    ``camera_pose``; two calls with the same seed return identical grasps. Raises
    :class:`~affordance.errors.CheckFailedError` naming the first violation; returns the grasps.
    """
    if not isinstance(generator, TAGGenerator):
        _fail(f"{type(generator).__name__} lacks name / feature_dim / generate")
    gen: TAGGenerator = generator  # type: ignore[assignment]
    if not isinstance(gen.name, str) or not gen.name:
        _fail(f"name must be a non-empty string, got {gen.name!r}")
    if not isinstance(gen.feature_dim, int) or gen.feature_dim < 0:
        _fail(f"feature_dim must be a non-negative int, got {gen.feature_dim!r}")
    t_wc = as_pose_matrix(camera_pose)
    cloud = np.asarray(cloud, dtype=np.float64)
    before = cloud.copy()
    out = gen.generate(cloud, t_wc, k=k, rng=np.random.default_rng(seed))
    if not np.array_equal(cloud, before):
        _fail("generate modified the input cloud in place")
    if not isinstance(out, GraspSet):
        _fail(f"generate must return a GraspSet, got {type(out).__name__}")
    if len(out) > k:
        _fail(f"asked for at most k={k} grasps, got {len(out)}")
    if out.features.shape[1] != gen.feature_dim:
        _fail(f"features have {out.features.shape[1]} columns, feature_dim says {gen.feature_dim}")
    if out.features.dtype != np.float32:
        _fail(f"features must be float32, got {out.features.dtype}")
    if len(out) and np.any(np.diff(out.score) > 1e-12):
        _fail(f"scores must be non-increasing (best first), got {out.score}")
    if np.any(out.width <= 0.0):
        _fail(f"widths must be positive, got {out.width}")
    r_wc, p_wc = t_wc[:3, :3], t_wc[:3, 3]
    pw = out.position_camera @ r_wc.T + p_wc
    rw = np.einsum("ij,njk->nik", r_wc, out.rotation_camera)
    if not (np.allclose(pw, out.position_world, atol=1e-9) and np.allclose(rw, out.rotation_world, atol=1e-9)):
        _fail("camera-frame and world-frame poses disagree through camera_pose")
    again = gen.generate(cloud, t_wc, k=k, rng=np.random.default_rng(seed))
    if not isinstance(again, GraspSet) or len(again) != len(out) or not (
        np.array_equal(again.position_world, out.position_world)
        and np.array_equal(again.rotation_world, out.rotation_world)
        and np.array_equal(again.features, out.features)
    ):
        _fail(f"two calls with seed {seed} returned different grasps (not deterministic)")
    return out
