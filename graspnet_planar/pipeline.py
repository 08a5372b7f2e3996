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
4. projection to 6-D rectangles (:func:`graspnet_planar.conversions.planar_from_grasps6d`),
   rounded to the float32 a ``planar-v1`` submission stores (:func:`as_submitted`), keeping
   those whose centre lies in the image (:func:`in_image`);
5. re-scoring **of the grasp the benchmark will score**: each rectangle is turned back into a
   6-DoF grasp exactly as the planar track does (:func:`round_trip`: ``planar_to_grasps6d`` with
   the protocol's grasp depth δ, width ``w·d/f``), and that grasp is judged — by the evaluator's
   own functions (``rescore.model = "benchmark"``: :class:`~graspnet_planar.scoring.evaluator.EvaluatorScene`,
   the point model, the empty rule and SDF force closure, parameters from ``rescore.protocol``)
   or by :func:`rescore` (``"exact"``: fcl against every posed mesh and the table, mesh-ray force
   closure). New μ; failures removed;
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
from graspnet_planar.conversions import center_depths_from_image, planar_from_grasps6d, planar_to_grasps6d
from graspnet_planar.geometry.rotations import rigid_inverse
from graspnet_planar.geometry.views import camera_tilt_deg, fibonacci_views, viewpoint_rotations
from graspnet_planar.grasps import Grasps6D, PlanarGrasps, canonical_angle
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.protocol import Protocol, get_protocol
from graspnet_planar.scoring.contacts import label_score
from graspnet_planar.scoring.evaluator import EvaluatorScene
from graspnet_planar.sources.graspnet import GraspLabels

__all__ = [
    "SUBMISSION_DTYPE",
    "SceneGeometry",
    "ViewPoses",
    "as_submitted",
    "build_view_labels",
    "in_image",
    "judge_with_evaluator",
    "refine",
    "reorient",
    "rescore",
    "round_trip",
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


def _exact_friction(grasps: Grasps6D, geometry: SceneGeometry, config: RescoreConfig) -> npt.NDArray[np.float64]:
    """(n,) μ under the exact models (−1: collision or no force closure)."""
    from graspnet_planar.scoring.force_closure import ForceClosure

    mu = np.full(len(grasps), -1.0)
    if len(grasps) == 0:
        return mu
    free = ~geometry.collision.check(grasps).collision
    for object_id in np.unique(grasps.object_id[free]):
        sel = np.flatnonzero(free & (grasps.object_id == object_id))
        fc = ForceClosure(geometry.finders[int(object_id)], friction_coefficients=config.friction_coefficients,
                          gripper=geometry.gripper)  # fmt: skip
        mu[sel] = fc.evaluate(grasps[sel], geometry.pose_of[int(object_id)]).score
    return mu


def rescore(grasps: Grasps6D, geometry: SceneGeometry, config: RescoreConfig) -> Grasps6D:
    """The exact model (``rescore.model = "exact"``): collision with every posed mesh and the table
    (fcl), then mesh-ray force closure on each grasp's own object; new μ and score; failures removed.

    Parameters
    ----------
    grasps : Grasps6D
        Table frame; ``object_id`` names the object each grasp holds.
    """
    if len(grasps) == 0:
        return grasps
    mu = _exact_friction(grasps, geometry, config)
    keep = mu > 0
    return grasps[keep].replace(friction_coefficient=mu[keep], score=label_score(mu[keep]))


@dataclass(frozen=True, eq=False)
class ViewPoses:
    """A view's poses as the evaluator reads them (``rescore.model = "benchmark"``).

    Attributes
    ----------
    object_poses : (k, 4, 4) float
        Object → camera, from the view's XML, paired with the evaluator scene's ``object_ids`` by
        position (rounded through float32 by the evaluator, as graspnetAPI stores them).
    table_pose : (4, 4) float
        Table → camera: ``np.linalg.inv(cam0_wrt_table @ camera_poses[view])`` (the evaluator's).
    """

    object_poses: npt.NDArray[np.float64]
    table_pose: npt.NDArray[np.float64]


def judge_with_evaluator(
    grasps: Grasps6D, evaluator: EvaluatorScene, poses: ViewPoses
) -> npt.NDArray[np.float64]:
    """(n,) μ the evaluator gives each grasp (camera frame), −1 for a failure.

    A grasp the evaluator assigns to another object than the one it was labelled on (its grasp
    point is nearer to that object's model points) is a failure too: the benchmark would score it
    against the other object.
    """
    judgement = evaluator.judge(grasps, poses.object_poses, poses.table_pose)
    return np.where(judgement.object_id == grasps.object_id, judgement.friction_coefficient, -1.0)


# --------------------------------------------------------------------------- stage 4
#: The dtype a planar-v1 submission stores its rows in (``benchmark.submission``'s ``write_dtype``;
#: a test pins the two together): labels are rounded to it, so a label exported as a submission
#: reaches the evaluator as the very numbers it was judged with.
SUBMISSION_DTYPE = np.float32


def as_submitted(planar: PlanarGrasps) -> PlanarGrasps:
    """The rectangles rounded through :data:`SUBMISSION_DTYPE` (``u, v, d, w, h, θ``), as a
    ``planar-v1`` submission stores them."""

    def rounded(a: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        return a.astype(SUBMISSION_DTYPE).astype(np.float64)

    return planar.replace(u=rounded(planar.u), v=rounded(planar.v), d=rounded(planar.d), w=rounded(planar.w),
                          h=rounded(planar.h), theta=rounded(planar.theta))  # fmt: skip


def round_trip(planar: PlanarGrasps, camera: CameraIntrinsics, protocol: Protocol) -> Grasps6D:
    """The 6-DoF grasps the benchmark scores for these rectangles (camera frame): the planar
    track's ``planar_to_grasps6d`` with ``protocol.grasp_depth``."""
    return planar_to_grasps6d(planar, camera, grasp_depth=protocol.grasp_depth)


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
    geometry: SceneGeometry | EvaluatorScene,
    config: PipelineConfig,
    depth_image: npt.NDArray[np.uint16] | None = None,
    *,
    poses: ViewPoses | None = None,
) -> PlanarGrasps:
    """Stages 2b–6 for one view: the view's GraspNet-Planar rectangles.

    Parameters
    ----------
    candidates : Grasps6D
        :func:`source_grasps` of every object of the scene, table frame.
    camera_to_table : (4, 4) float
        The view's camera pose.
    geometry : SceneGeometry or EvaluatorScene
        The scene's exact models (``rescore.model = "exact"``) or the evaluator's
        (``"benchmark"``, built for ``rescore.protocol``).
    depth_image : (H, W) uint16, optional
        Needed when ``config.refine.enabled``.
    poses : ViewPoses
        The view's poses as the evaluator reads them (``"benchmark"`` only).
    """
    protocol = get_protocol(config.rescore.protocol)
    axis = camera_to_table[:3, 2]
    chosen = select_grasps(candidates, axis, config.grasps.max_approach_deg)
    upright = reorient(chosen, axis).transformed(rigid_inverse(camera_to_table))
    planar = in_image(as_submitted(planar_from_grasps6d(upright, camera)), camera)
    scored = round_trip(planar, camera, protocol)
    if config.rescore.model == "benchmark":
        if not isinstance(geometry, EvaluatorScene) or poses is None:
            raise ValueError("rescore.model = 'benchmark' needs an EvaluatorScene and the view's ViewPoses")
        if geometry.protocol.name != protocol.name:
            raise ValueError(f"the EvaluatorScene was built for {geometry.protocol.name}, not {protocol.name}")
        mu = judge_with_evaluator(scored, geometry, poses)
    else:
        if not isinstance(geometry, SceneGeometry):
            raise ValueError("rescore.model = 'exact' needs a SceneGeometry")
        mu = _exact_friction(scored.transformed(camera_to_table), geometry, config.rescore)
    keep = mu > 0
    planar = planar[keep].replace(friction_coefficient=mu[keep], score=label_score(mu[keep]))
    if config.refine.enabled:
        if depth_image is None:
            raise ValueError("refine.enabled needs the view's depth image")
        planar = refine(planar, depth_image, camera, config.refine)
    return planar
