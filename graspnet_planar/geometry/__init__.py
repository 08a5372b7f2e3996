"""Pure-numpy geometry: rotations, quaternions, the GraspNet label grid. Imports numpy only."""

from graspnet_planar.geometry.rotations import (
    matrix_to_quaternion,
    quaternion_to_matrix,
    rigid_inverse,
    transform_points,
)
from graspnet_planar.geometry.views import (
    GRASP_DEPTHS,
    GRASP_GRID_SHAPE,
    camera_tilt_deg,
    fibonacci_views,
    in_plane_angles,
    viewpoint_rotations,
)

__all__ = [
    "GRASP_DEPTHS",
    "GRASP_GRID_SHAPE",
    "camera_tilt_deg",
    "fibonacci_views",
    "in_plane_angles",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "rigid_inverse",
    "transform_points",
    "viewpoint_rotations",
]
