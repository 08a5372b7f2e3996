"""GraspNet-Planar: planar RGB-D grasp labels with grasp depth, built from GraspNet-1Billion.

The core types are importable from here; heavy parts (collision, force closure, shards, models)
live in subpackages that import their dependencies only when used.
"""

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.errors import (
    CameraError,
    ConfigError,
    ConversionError,
    GeometryError,
    GraspArrayError,
    GraspnetPlanarError,
    NonFiniteError,
    OutputError,
    RotationError,
    SourceDataError,
    SubmissionError,
)
from graspnet_planar.grasps import Grasps6D, PlanarGrasps
from graspnet_planar.gripper import GripperSpec

__version__ = "0.1.0"

__all__ = [
    "CameraError",
    "CameraIntrinsics",
    "ConfigError",
    "ConversionError",
    "GeometryError",
    "GraspArrayError",
    "GraspnetPlanarError",
    "Grasps6D",
    "GripperSpec",
    "NonFiniteError",
    "OutputError",
    "PlanarGrasps",
    "RotationError",
    "SourceDataError",
    "SubmissionError",
    "__version__",
]
