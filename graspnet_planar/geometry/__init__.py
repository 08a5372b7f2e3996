"""Pure-numpy geometry: rotations, quaternions, rigid poses, point sets, the GraspNet label grid.

Imports numpy (and :mod:`graspnet_planar.errors`) only.
"""

from graspnet_planar.geometry.points import table_slab_points, voxel_down_sample
from graspnet_planar.geometry.rotations import (
    check_pose,
    check_rotations,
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
    "check_pose",
    "check_rotations",
    "fibonacci_views",
    "in_plane_angles",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "rigid_inverse",
    "table_slab_points",
    "transform_points",
    "viewpoint_rotations",
    "voxel_down_sample",
]
