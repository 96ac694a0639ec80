"""Task-agnostic grasps (TAGs): the generator protocol, the default CPU antipodal generator,
latent scene features, the stability test and the recorded TAG dataset.

Light to import: the simulator-bound parts (:mod:`~domains.hooks.grasping.stability`,
:mod:`~domains.hooks.grasping.collect`) import MuJoCo and are not re-exported here.
"""

from domains.hooks.grasping.antipodal import AntipodalConfig, AntipodalGenerator, GripperGeometry
from domains.hooks.grasping.dataset import (
    TAGDataset,
    TAGDatasetError,
    TAGIntegrityError,
    TAGManifest,
    TAGSplit,
)
from domains.hooks.grasping.features import HeightMapConfig, HeightMapFeatures
from domains.hooks.grasping.protocol import (
    Grasp,
    GraspSet,
    TAGGenerator,
    as_pose_matrix,
    check_tag_generator,
)
from domains.hooks.grasping.split import SPLITS, SplitConfig, assign_splits

__all__ = [
    "SPLITS",
    "AntipodalConfig",
    "AntipodalGenerator",
    "Grasp",
    "GraspSet",
    "GripperGeometry",
    "HeightMapConfig",
    "HeightMapFeatures",
    "SplitConfig",
    "TAGDataset",
    "TAGDatasetError",
    "TAGGenerator",
    "TAGIntegrityError",
    "TAGManifest",
    "TAGSplit",
    "as_pose_matrix",
    "assign_splits",
    "check_tag_generator",
]
