"""DGCAN-CD: a model-free collision check of predicted planar grasps against the observed depth.

The DGCAN paper's best rows ("DGCAN-CD") drop the predictions whose gripper would collide with the
scene as the depth camera sees it. The check is graspnet-baseline's ``ModelFreeCollisionDetector``
(``utils/collision_detector.py``), re-implemented here with the project's gripper:

1. the depth image becomes a camera-frame point cloud (every pixel with a reading), voxel-down-sampled
   to one point per ``voxel_size`` cube (open3d's rule, as
   :func:`graspnet_planar.scoring.collision.voxel_down_sample`);
2. each planar grasp becomes its top-down 6-DoF grasp (:func:`graspnet_planar.conversions.planar_to_grasps6d`:
   fingertips at ``d``, grasp point ``δ = gripper.grasp_depth`` behind them, approach = camera +z);
3. in the gripper frame (x approach, y closing axis, z = x × y, origin at the grasp point) the points
   inside four parts are counted — the two fingers, the palm ("bottom") and the volume the palm
   sweeps through on its way in ("shifting", ``approach_dist`` long behind the palm) — all of
   height ``h`` (the grasp's finger size, metres);
4. the count divided by the parts' volume in voxels (``volume / voxel_size³``) is graspnet-baseline's
   "global IoU"; a grasp collides when it exceeds ``collision_thresh``.

The inequalities (strict or not, per part) are graspnet-baseline's. Its gripper has a fixed finger
length of 0.06 m and a palm as thick as a finger (0.01 m); here the dimensions come from
:class:`graspnet_planar.gripper.GripperSpec` — fingers from ``−finger_base`` to the fingertips
(``δ + finger_base`` long: 0.04 m by default), a palm ``palm_thickness`` thick, fingers
``finger_thickness`` thick. ``GripperSpec.graspnet_baseline_detector()`` (``finger_base = 0.04``)
reproduces graspnet-baseline's geometry exactly at ``δ = 0.02`` m; ``graspnet-planar zoo predict
--collision-filter`` uses it. The DGCAN-CD settings are ``voxel_size = 0.01`` m,
``approach_dist = 0.05`` m, ``collision_thresh = 0.01`` (the defaults).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.conversions import planar_to_grasps6d
from graspnet_planar.errors import ConfigError, GraspArrayError
from graspnet_planar.grasps import PlanarGrasps
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.collision import voxel_down_sample

__all__ = ["collision_free", "collision_ious", "depth_point_cloud"]


def depth_point_cloud(depth_m: npt.ArrayLike, intrinsics: CameraIntrinsics) -> npt.NDArray[np.float64]:
    """The camera-frame points of every pixel with a depth reading.

    Parameters
    ----------
    depth_m : (H, W) float
        Depth, metres; 0 or non-finite = no reading. ``H × W`` must be the intrinsics' image size.
    intrinsics : CameraIntrinsics

    Returns
    -------
    (m, 3) float64
        Points, metres, row-major pixel order.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    size = (int(intrinsics.height), int(intrinsics.width))
    if depth.ndim != 2 or depth.shape != size:
        raise GraspArrayError(
            f"the depth image must be {size[1]}x{size[0]} (the intrinsics' size), got shape {depth.shape}"
        )
    rows, cols = np.nonzero(np.isfinite(depth) & (depth > 0))
    uv = np.stack([cols, rows], axis=1).astype(np.float64)
    return intrinsics.back_project(uv, depth[rows, cols])


def _planar(grasps: npt.ArrayLike) -> PlanarGrasps:
    arr = np.asarray(grasps, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise GraspArrayError(f"grasps must be (N, 7) rows (u, v, d, w, h, theta, score), got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        raise GraspArrayError(f"grasp row {bad[0]} holds NaN or infinity ({bad.size} such rows)")
    return PlanarGrasps(u=arr[:, 0], v=arr[:, 1], d=arr[:, 2], w=arr[:, 3], h=arr[:, 4], theta=arr[:, 5])


def collision_ious(
    grasps: npt.ArrayLike,
    points: npt.ArrayLike,
    intrinsics: CameraIntrinsics,
    *,
    gripper: GripperSpec | None = None,
    voxel_size: float = 0.01,
    approach_dist: float = 0.05,
) -> npt.NDArray[np.float64]:
    """graspnet-baseline's "global collision IoU" of each planar grasp against (voxelised) points.

    Parameters
    ----------
    grasps : (N, 7) float
        ``(u, v, d, w, h, θ, score)`` in the pixels of ``intrinsics``.
    points : (m, 3) float
        Scene points, camera frame, metres (already voxel-down-sampled).
    intrinsics : CameraIntrinsics
    gripper : GripperSpec, optional
    voxel_size : float
        Voxel side the points were down-sampled with, metres (turns volumes into point counts).
    approach_dist : float
        Length of the swept volume behind the palm, metres (at least the finger thickness).

    Returns
    -------
    (N,) float64
        Points inside the gripper parts / the parts' volume in voxels.
    """
    spec = gripper if gripper is not None else GripperSpec()
    if not (math.isfinite(voxel_size) and voxel_size > 0):
        raise ConfigError(f"voxel_size must be a positive length in metres, got {voxel_size!r}")
    if not (math.isfinite(approach_dist) and approach_dist >= 0):
        raise ConfigError(f"approach_dist must be a non-negative length in metres, got {approach_dist!r}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    six = planar_to_grasps6d(_planar(grasps), intrinsics, grasp_depth=spec.grasp_depth)
    n = len(six)
    if n == 0:
        return np.zeros(0)
    approach = max(float(approach_dist), spec.finger_thickness)
    thick = spec.finger_thickness
    height = np.asarray(six.height, dtype=np.float64)  # the grasps' finger size, metres
    half_width = six.width / 2.0
    half_height = height / 2.0
    tip = np.asarray(six.depth, dtype=np.float64)  # fingertips at x = depth
    # graspnet-baseline's detector: regions of GripperSpec's parts, but each grasp's own finger size,
    # its own approach length and its own strict/non-strict borders, so GripperSpec.boxes() (one
    # height, the spec's sweep) does not describe it; the lengths still come from the spec
    finger_back = -np.full(n, spec.finger_base)  # fingers from x = -finger_base to the tips
    palm_back = np.full(n, spec.palm_back)
    sweep_back = palm_back - approach
    finger_length = tip - finger_back

    counts = np.zeros(n)
    if pts.shape[0]:
        from scipy.spatial import cKDTree

        # broad phase: a top-down gripper covers the disc of radius |(w/2 + t, h/2)| around its axis
        radius = np.hypot(half_width + thick, half_height) + 1e-9
        tree = cKDTree(pts[:, :2])
        neighbours = tree.query_ball_point(six.translation[:, :2], r=radius)
        sizes = np.fromiter((len(i) for i in neighbours), dtype=np.int64, count=n)
        if sizes.sum():
            grasp = np.repeat(np.arange(n), sizes)
            point = np.concatenate([np.asarray(i, dtype=np.int64) for i in neighbours])
            rel = pts[point] - six.translation[grasp]
            local = np.einsum("kj,kji->ki", rel, six.rotation[grasp])  # (p - t) · R = gripper-frame coords
            x, y, z = local[:, 0], local[:, 1], local[:, 2]
            hw, hh = half_width[grasp], half_height[grasp]
            in_height = (z > -hh) & (z < hh)
            in_finger_x = (x > finger_back[grasp]) & (x < tip[grasp])
            outer = (y > -(hw + thick)) & (y < hw + thick)
            left = in_height & in_finger_x & (y > -(hw + thick)) & (y < -hw)
            right = in_height & in_finger_x & (y < hw + thick) & (y > hw)
            bottom = in_height & outer & (x <= finger_back[grasp]) & (x > palm_back[grasp])
            shifting = in_height & outer & (x <= palm_back[grasp]) & (x > sweep_back[grasp])
            hit = left | right | bottom | shifting
            counts = np.bincount(grasp[hit], minlength=n).astype(np.float64)
    span = six.width + 2.0 * thick
    volume = 2.0 * height * finger_length * thick + height * span * spec.palm_thickness + height * span * approach
    return counts / (volume / voxel_size**3 + 1e-6)


def collision_free(
    grasps: npt.ArrayLike,
    depth_m: npt.ArrayLike,
    intrinsics: CameraIntrinsics,
    *,
    gripper: GripperSpec | None = None,
    voxel_size: float = 0.01,
    approach_dist: float = 0.05,
    collision_thresh: float = 0.01,
) -> npt.NDArray[np.bool_]:
    """Which planar grasps do not collide with the scene the depth image shows (DGCAN-CD).

    Parameters
    ----------
    grasps : (N, 7) float
        ``(u, v, d, w, h, θ, score)`` in the ORIGINAL image's pixels (``d`` metres, ``θ`` radians).
    depth_m : (H, W) float
        The observed depth, metres, 0 = no reading (the raw depth, not a filled one).
    intrinsics : CameraIntrinsics
        Of that image.
    gripper : GripperSpec, optional
        Default ``GripperSpec()`` (the evaluation's gripper);
        :meth:`GripperSpec.graspnet_baseline_detector` is graspnet-baseline's geometry, which DGCAN-CD used.
    voxel_size : float
        Down-sampling voxel, metres.
    approach_dist : float
        Swept length behind the palm, metres.
    collision_thresh : float
        A grasp collides when its collision IoU (:func:`collision_ious`) exceeds this.

    Returns
    -------
    (N,) bool
        True = keep (no collision).
    """
    if not (math.isfinite(collision_thresh) and collision_thresh >= 0):
        raise ConfigError(f"collision_thresh must be a non-negative number, got {collision_thresh!r}")
    arr = np.asarray(grasps, dtype=np.float64)
    if arr.ndim == 2 and arr.shape[0] == 0 and arr.shape[1] == 7:
        return np.zeros(0, dtype=bool)
    if not (math.isfinite(voxel_size) and voxel_size > 0):
        raise ConfigError(f"voxel_size must be a positive length in metres, got {voxel_size!r}")
    cloud = voxel_down_sample(depth_point_cloud(depth_m, intrinsics), voxel_size)
    ious = collision_ious(arr, cloud, intrinsics, gripper=gripper, voxel_size=voxel_size, approach_dist=approach_dist)
    return ~(ious > collision_thresh)
