"""Gripper–scene collision: an exact mesh backend (python-fcl) and graspnetAPI's point model.

Both backends answer the same question for a batch of 6-DoF grasps (a :class:`Grasps6D` in the
scene frame): does the gripper — the two fingers and the palm, plus the approach sweep behind the
palm when asked — touch the scene (``collision``), and is the space between the fingers free of
the objects (``empty``)? The gripper is :class:`GripperSpec`'s boxes (see :mod:`graspnet_planar.gripper`
for the gripper frame: x = approach, y = closing axis, z = x × y, origin = the grasp point).

:class:`MeshCollisionChecker`
    Exact solid-against-solid tests of the gripper boxes against closed triangle meshes and
    the table (a half-space or a box). Surface contact is decided by fcl (one BVH per object,
    built once; one box whose size and pose change per query), containment (a box entirely
    inside an object touches no surface) by a ray-parity occupancy test of one point of the box,
    and everything that can be decided in numpy (transforms, the table, AABB and OBB broad
    phases) is decided there for all grasps at once. Exact up to fcl's tolerance and the float32
    coordinates of the occupancy test (a point within ~1e-7 m of a surface).
:class:`PointCollisionChecker`
    graspnetAPI's evaluation model (``graspnetAPI.utils.eval_utils.collision_detection``):
    scene points (voxelised object surfaces plus a table slab) against the same boxes with
    graspnetAPI's strict/non-strict inequalities; empty if fewer than ``empty_threshold`` points
    lie between the fingers.

fcl and open3d are imported here, when a mesh checker is built; ``import graspnet_planar`` does
not load them.
"""

from graspnet_planar.geometry.points import (
    GRASPNET_TABLE_GRID,
    GRASPNET_TABLE_SIZE,
    table_slab_points,
    voxel_down_sample,
)
from graspnet_planar.scoring.collision.mesh import MeshCollisionChecker
from graspnet_planar.scoring.collision.points import (
    GRASPNET_EMPTY_THRESHOLD,
    GRASPNET_VOXEL_SIZE,
    PointCollisionChecker,
    sample_surface_points,
)
from graspnet_planar.scoring.collision.result import COLLISION_PARTS, CollisionChecker, CollisionResult

__all__ = [
    "COLLISION_PARTS",
    "GRASPNET_EMPTY_THRESHOLD",
    "GRASPNET_TABLE_GRID",
    "GRASPNET_TABLE_SIZE",
    "GRASPNET_VOXEL_SIZE",
    "CollisionChecker",
    "CollisionResult",
    "MeshCollisionChecker",
    "PointCollisionChecker",
    "sample_surface_points",
    "table_slab_points",
    "voxel_down_sample",
]
