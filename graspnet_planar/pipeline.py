"""The GraspNet-Planar label pipeline (the DGCAN paper's "GraspNet-Planar Database" section).

Pure stages, one per step, composed by :func:`build_view_labels` and driven per scene and camera
by :func:`build_shard`:

1. :func:`select_views` — views whose viewing axis is within ``views.max_tilt_deg`` of the
   downward table normal;
2. :func:`source_grasps` — an object's labels that are valid in the source (0 < μ ≤
   ``grasps.max_friction``, not in scene collision), as 6-DoF grasps in the table frame (once per
   scene: this does not depend on the view); :func:`select_grasps` — those whose approach is
   within ``grasps.max_approach_deg`` of the view's camera axis;
3. :func:`reorient` — approach := the camera axis; the closing axis projected into the image
   plane; **the fingertip centre, width and grasp depth are kept** (the jaws close on the same
   line of the object, so the contacts stay where the label found them as far as the new axis
   allows; the grasp point moves to ``fingertip − depth·camera_axis``);
4. :func:`rescore` — collision of the gripper with every posed mesh and the table (exact mesh
   backend), then force closure on the mesh of the grasp's object; new μ; failures removed;
5. projection to 6-D rectangles (:func:`graspnet_planar.conversions.planar_from_grasps6d`),
   keeping those whose centre lies in the image (:func:`in_image`);
6. :func:`refine` (optional) — depth sanity against the observed depth, top fraction by score,
   planar NMS by fingertip distance and closing angle.

Files are read and written only by :func:`build_shard` (through ``sources`` and ``shards``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.config import GraspSelectionConfig, PipelineConfig, RefineConfig, RescoreConfig
from graspnet_planar.conversions import center_depths_from_image, planar_from_grasps6d
from graspnet_planar.geometry.rotations import rigid_inverse
from graspnet_planar.geometry.views import camera_tilt_deg, fibonacci_views, viewpoint_rotations
from graspnet_planar.grasps import Grasps6D, PlanarGrasps, canonical_angle
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.contacts import label_score
from graspnet_planar.sources.graspnet import GraspLabels

__all__ = [
    "SceneGeometry",
    "build_view_labels",
    "in_image",
    "refine",
    "reorient",
    "rescore",
    "select_grasps",
    "select_views",
    "source_grasps",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- stage 1
def select_views(camera_to_table: npt.ArrayLike, max_tilt_deg: float) -> npt.NDArray[np.int64]:
    """Indices of the views whose camera tilt (:func:`camera_tilt_deg`) is below ``max_tilt_deg``.

    Parameters
    ----------
    camera_to_table : (v, 4, 4) float
    """
    return np.flatnonzero(camera_tilt_deg(camera_to_table) < max_tilt_deg)


# --------------------------------------------------------------------------- stage 2
def source_grasps(
    labels: GraspLabels,
    scene_collision: npt.NDArray[np.bool_],
    object_to_table: npt.NDArray[np.float64],
    object_id: int,
    config: GraspSelectionConfig,
) -> Grasps6D:
    """An object's labels valid in the source, as 6-DoF grasps in the table frame.

    Valid: ``0 < μ ≤ config.max_friction`` and not in the scene's collision mask. ``source_index``
    is the flat index of the slot in the object's ``(n, 300, 12, 4)`` label grid.
    """
    mu = labels.scores
    if scene_collision.shape != mu.shape:
        raise ValueError(f"object {object_id}: collision mask {scene_collision.shape} != labels {mu.shape}")
    flat = np.flatnonzero((mu > 0) & (mu <= config.max_friction) & ~scene_collision)
    point, view, _, _ = np.unravel_index(flat, mu.shape)
    offsets = labels.offsets.reshape(-1, 3)[flat].astype(np.float64)
    local = viewpoint_rotations(-fibonacci_views()[view], offsets[:, 0])
    rot = object_to_table[:3, :3]
    return Grasps6D(
        rotation=np.einsum("ij,njk->nik", rot, local),
        translation=labels.points[point].astype(np.float64) @ rot.T + object_to_table[:3, 3],
        width=offsets[:, 2],
        depth=offsets[:, 1],
        score=label_score(mu.reshape(-1)[flat]),
        friction_coefficient=mu.reshape(-1)[flat].astype(np.float64),
        object_id=np.full(len(flat), object_id),
        source_index=flat,
        rotation_tolerance=1e-4,
    )


def select_grasps(grasps: Grasps6D, camera_axis: npt.ArrayLike, max_approach_deg: float) -> Grasps6D:
    """Grasps whose approach is within ``max_approach_deg`` of ``camera_axis`` (same frame)."""
    axis = np.asarray(camera_axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    return grasps[grasps.approach_axis @ axis >= np.cos(np.radians(max_approach_deg))]


# --------------------------------------------------------------------------- stage 3
def reorient(grasps: Grasps6D, camera_axis: npt.ArrayLike) -> Grasps6D:
    """Top-down versions of grasps: approach := ``camera_axis``, closing axis projected onto the
    plane orthogonal to it, fingertip centre, width and depth kept (see the module docstring).

    Grasps whose closing axis is parallel to the camera axis cannot be re-oriented and are dropped.
    """
    x = np.asarray(camera_axis, dtype=np.float64)
    x = x / np.linalg.norm(x)
    y = grasps.closing_axis - np.outer(grasps.closing_axis @ x, x)
    norm = np.linalg.norm(y, axis=1)
    keep = norm > 1e-6
    grasps, y = grasps[keep], y[keep] / norm[keep, None]
    xs = np.broadcast_to(x, y.shape)
    rotation = np.stack([xs, y, np.cross(xs, y)], axis=2)
    fingertip = grasps.fingertip_center
    return grasps.replace(rotation=rotation, translation=fingertip - grasps.depth[:, None] * x)


# --------------------------------------------------------------------------- stage 4
@dataclass
class SceneGeometry:
    """The posed meshes of a scene in the table frame, with the engines built once per scene.

    Attributes
    ----------
    object_ids : sequence of int
    meshes : sequence of (vertices (v, 3), faces (f, 3))
        Object frame.
    poses : (k, 4, 4) float
        Object → table.
    """

    object_ids: Sequence[int]
    meshes: Sequence[tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]]
    poses: npt.NDArray[np.float64]
    gripper: GripperSpec = GripperSpec()  # noqa: RUF009 - frozen dataclass
    approach_sweep: bool = False

    def __post_init__(self) -> None:
        from graspnet_planar.scoring.collision import MeshCollisionChecker
        from graspnet_planar.scoring.force_closure import MeshContactFinder
        from graspnet_planar.scoring.scene import CollisionScene, PosedMesh, Table

        scene = CollisionScene(
            [PosedMesh(v, f, p, i) for i, (v, f), p in zip(self.object_ids, self.meshes, self.poses, strict=True)],
            Table(np.eye(4)),
        )
        self.collision = MeshCollisionChecker(scene, self.gripper, approach_sweep=self.approach_sweep)
        self.finders = {
            int(i): MeshContactFinder(v, f, threads=1) for i, (v, f) in zip(self.object_ids, self.meshes, strict=True)
        }
        self.pose_of = {int(i): p for i, p in zip(self.object_ids, self.poses, strict=True)}


def rescore(grasps: Grasps6D, geometry: SceneGeometry, config: RescoreConfig) -> Grasps6D:
    """Collision, then force closure on each grasp's own object; new μ and score; failures removed.

    Parameters
    ----------
    grasps : Grasps6D
        Table frame; ``object_id`` names the object each grasp holds.
    """
    from graspnet_planar.scoring.force_closure import ForceClosure

    if len(grasps) == 0:
        return grasps
    free = ~geometry.collision.check(grasps).collision
    mu = np.full(len(grasps), -1.0)
    for object_id in np.unique(grasps.object_id[free]):
        sel = np.flatnonzero(free & (grasps.object_id == object_id))
        fc = ForceClosure(geometry.finders[int(object_id)], friction_coefficients=config.friction_coefficients,
                          gripper=geometry.gripper)  # fmt: skip
        mu[sel] = fc.evaluate(grasps[sel], geometry.pose_of[int(object_id)]).score
    keep = mu > 0
    return grasps[keep].replace(friction_coefficient=mu[keep], score=label_score(mu[keep]))


# --------------------------------------------------------------------------- stage 5
def in_image(planar: PlanarGrasps, camera: CameraIntrinsics) -> PlanarGrasps:
    """The rectangles whose centre lies in the image, ``u ∈ [−0.5, W − 0.5)``, ``v ∈ [−0.5, H − 0.5)``
    (pixel centres at integers): a label whose fingertip centre is outside the picture cannot be
    seen by a planar detector (and a submission may not contain it)."""
    inside = (
        (planar.u >= -0.5) & (planar.u < camera.width - 0.5) & (planar.v >= -0.5) & (planar.v < camera.height - 0.5)
    )
    return planar[inside]


# --------------------------------------------------------------------------- stage 6
def _planar_nms(
    planar: PlanarGrasps, camera: CameraIntrinsics, distance: float, angle_deg: float
) -> npt.NDArray[np.int64]:
    order = np.argsort(-planar.score, kind="stable")
    points = camera.back_project(planar.center, planar.d)[order]
    theta = planar.theta[order]
    alive = np.ones(len(order), dtype=bool)
    keep = []
    limit = np.radians(angle_deg)
    for i in range(len(order)):
        if not alive[i]:
            continue
        keep.append(order[i])
        near = np.linalg.norm(points[i + 1 :] - points[i], axis=1) < distance
        dtheta = np.abs(canonical_angle(theta[i + 1 :] - theta[i]))
        alive[i + 1 :] &= ~(near & (dtheta < limit))
    return np.sort(np.asarray(keep, dtype=np.int64))


def refine(
    planar: PlanarGrasps,
    depth_image: npt.NDArray[np.uint16],
    camera: CameraIntrinsics,
    config: RefineConfig,
) -> PlanarGrasps:
    """Depth sanity, top fraction by score, then planar NMS (see :class:`RefineConfig`)."""
    if len(planar) == 0:
        return planar
    observed = center_depths_from_image(depth_image, planar.center, camera)
    gap = planar.d - observed
    sane = (observed > 0) & (gap <= config.max_depth_below_surface) & (gap >= -config.max_depth_above_surface)
    planar = planar[sane]
    if len(planar) == 0:
        return planar
    count = max(1, int(np.ceil(config.top_fraction * len(planar))))
    planar = planar[np.sort(np.argsort(-planar.score, kind="stable")[:count])]
    return planar[_planar_nms(planar, camera, config.nms_distance, config.nms_angle_deg)]


# --------------------------------------------------------------------------- one view
def build_view_labels(
    candidates: Grasps6D,
    camera_to_table: npt.NDArray[np.float64],
    camera: CameraIntrinsics,
    geometry: SceneGeometry,
    config: PipelineConfig,
    depth_image: npt.NDArray[np.uint16] | None = None,
) -> PlanarGrasps:
    """Stages 2b–6 for one view: the view's GraspNet-Planar rectangles.

    Parameters
    ----------
    candidates : Grasps6D
        :func:`source_grasps` of every object of the scene, table frame.
    camera_to_table : (4, 4) float
        The view's camera pose.
    depth_image : (H, W) uint16, optional
        Needed when ``config.refine.enabled``.
    """
    axis = camera_to_table[:3, 2]
    chosen = select_grasps(candidates, axis, config.grasps.max_approach_deg)
    upright = rescore(reorient(chosen, axis), geometry, config.rescore)
    planar = in_image(planar_from_grasps6d(upright.transformed(rigid_inverse(camera_to_table)), camera), camera)
    if config.refine.enabled:
        if depth_image is None:
            raise ValueError("refine.enabled needs the view's depth image")
        planar = refine(planar, depth_image, camera, config.refine)
    return planar
