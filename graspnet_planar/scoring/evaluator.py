"""The evaluator's judgement of single grasps: graspnetAPI's point model and SDF force closure.

One home for the steps of graspnetAPI 1.2.11's ``eval_grasp`` that decide a grasp's fate once it
has been selected: assignment to the nearest posed model point (``compute_closest_points``), the
crop to the assigned object's box ± ``crop_margin`` and the point-model collision / empty test
(``collision_detection``), and dex-net's force closure on the object's SDF (``get_grasp_score``).
:func:`judge_objects` runs the collision test of all objects of a view in one pass
(:func:`collide_objects`) and then one SDF contact search for all objects' collision-free grasps
(the same bits as object by object, fewer numpy calls). :func:`benchmark.evaluate.evaluate_view`
calls these functions between its NMS / top-k steps and its precision; the label pipeline
(``rescore.model = "benchmark"``) and ``graspnet-planar audit`` call :meth:`EvaluatorScene.judge`
on every label, with no NMS and no top-k. Every parameter comes from a
:class:`~graspnet_planar.protocol.Protocol`; nothing here holds a number of its own.

The module docstring of :mod:`benchmark.evaluate` says, step by step, why each odd line exists
(float32 poses, graspnetAPI's transform expression, the strict crop).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.arrays import readonly
from graspnet_planar.errors import GeometryError
from graspnet_planar.geometry.points import table_slab_points, voxel_down_sample
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.collision import PointCollisionChecker
from graspnet_planar.scoring.contacts import friction_grid_score
from graspnet_planar.scoring.sdf import SdfContactFinder, StackedSdfContactFinder

if TYPE_CHECKING:
    from graspnet_planar.protocol import Protocol
    from graspnet_planar.scoring.sdf import SignedDistanceField

__all__ = [
    "EvaluatorScene",
    "Judgement",
    "collide_object",
    "collide_objects",
    "judge_objects",
    "nearest_object",
    "stacked_contact_finder",
    "transform_points",
]

_FloatArray = npt.NDArray[np.float64]
_IntArray = npt.NDArray[np.int64]
_BoolArray = npt.NDArray[np.bool_]

#: Grasp depths beyond this (metres) are not tested for collision: such a grasp scores −1.
_MAX_REACH = 1e6
#: Samples per jaw the SDF march examines per pass (results do not depend on it; fewer passes
#: suit the few grasps per object that reach force closure).
SDF_BLOCK = 32
#: Up to this many grasps per object the workspace is thinned to each gripper's box, above it to
#: the box around all of them (thinning changes no count: a point outside every gripper's box is
#: in no region; it makes the KD-tree and the candidate pairs smaller).
_THIN_MAX_GRASPS = 64
#: Up to this many (grasp, point) pairs per object the collision test checks every pair of the
#: crop (no thinning, no KD-tree: the same counts, fewer numpy calls for the evaluator's few grasps
#: per object).
_EXHAUSTIVE_PAIRS = 1 << 17


def transform_points(points: npt.NDArray[Any], trans: npt.NDArray[Any]) -> _FloatArray:
    """``eval_utils.transform_points``: ``np.matmul(trans, [points, 1]ᵀ)ᵀ[:, :3]``."""
    ones = np.ones([points.shape[0], 1], dtype=points.dtype)
    homogeneous = np.concatenate([points, ones], axis=-1)
    return np.matmul(trans, homogeneous.T).T[:, :3]


def nearest_object(query: _FloatArray, scene: _FloatArray, owner: _IntArray, tree: Any) -> _IntArray:
    """``seg_mask[compute_closest_points(query, scene)]`` without the N×M×3 array.

    The KD-tree's two nearest neighbours settle a grasp whose nearest point is clearly nearer
    than the next; near ties (and distances that overflow) are recomputed with graspnetAPI's
    ``np.linalg.norm`` over the candidates in index order, so ``np.argmin`` picks the same point.
    """
    n = query.shape[0]
    if scene.shape[0] == 1:
        return np.zeros(n, dtype=np.int64) + owner[0]
    with np.errstate(over="ignore", invalid="ignore"):
        dist, index = tree.query(query, k=2)
    index = index[:, 0].astype(np.int64)
    radius = dist[:, 0] * (1.0 + 1e-7) + 1e-12
    unsure = np.flatnonzero(~np.isfinite(radius) | ~(dist[:, 1] > radius))
    for row in unsure.tolist():
        if np.isfinite(radius[row]):
            candidates = np.asarray(tree.query_ball_point(query[row], radius[row], return_sorted=True), dtype=np.int64)
        else:
            candidates = np.arange(scene.shape[0])
        with np.errstate(over="ignore", invalid="ignore"):
            norms = np.linalg.norm(query[row][None, :] - scene[candidates], axis=-1)
        index[row] = candidates[np.argmin(norms)]
    return owner[index]


def in_open_box(points: _FloatArray, low: _FloatArray, high: _FloatArray) -> _BoolArray:
    """``collision_detection``'s crop: ``low < p < high`` on every axis (strict)."""
    return (
        (points[:, 0] > low[0]) & (points[:, 0] < high[0])
        & (points[:, 1] > low[1]) & (points[:, 1] < high[1])
        & (points[:, 2] > low[2]) & (points[:, 2] < high[2])
    )  # fmt: skip


def _near_grippers(points: _FloatArray, grasps: Grasps6D, gripper: GripperSpec) -> _BoolArray:
    """(m,) bool: the point lies, within 1e-9 m, in the gripper-frame bounding box of some
    grasp's regions (fingers, palm, closing region); a point outside all of them is in no region.

    Memory: (16, m) per coordinate.
    """
    keep = np.zeros(points.shape[0], dtype=bool)
    tolerance = 1e-9
    back = gripper.palm_back - tolerance
    for start in range(0, len(grasps), 16):
        part = grasps[start : start + 16]
        front = np.maximum(part.depth, -gripper.finger_base) + tolerance
        side = part.width / 2.0 + gripper.finger_thickness + tolerance
        half_height = gripper.finger_height / 2.0 + tolerance
        local = np.matmul(points[None, :, :] - part.translation[:, None, :], part.rotation)  # (n, m, 3)
        x, y, z = local[:, :, 0], local[:, :, 1], local[:, :, 2]
        inside = (np.abs(z) < half_height) & (x > back) & (x < front[:, None]) & (np.abs(y) < side[:, None])
        keep |= inside.any(axis=0)
    return keep


def gripper_reach(grasps: Grasps6D, gripper: GripperSpec) -> _FloatArray:
    """(n,) float64: a radius around each grasp point holding every gripper region (metres).

    The regions span ``−(base + palm) … depth`` along the approach, ``width/2 + thickness``
    along the closing axis and ``height/2`` across, so their farthest point is within the sum.
    """
    reach = (
        np.maximum(grasps.depth, -gripper.palm_back)
        + grasps.width / 2.0
        + gripper.finger_thickness
        + gripper.finger_height / 2.0
    )
    return reach * (1.0 + 1e-9) + 1e-12


def _can_reach(grasps: Grasps6D, reach: _FloatArray, low: _FloatArray, high: _FloatArray) -> _BoolArray:
    """(n,) bool: the gripper may touch the box ``(low, high)`` (False = provably not).

    Grasps deeper than :data:`_MAX_REACH` are not tested in floating point (they can never
    score: their fingertips are that far from every object).
    """
    with np.errstate(over="ignore", invalid="ignore"):
        offset = grasps.translation - np.clip(grasps.translation, low, high)
        distance = np.sqrt((offset * offset).sum(axis=1))
    return (distance <= reach) & (grasps.depth <= _MAX_REACH)


def dexnet_frame(
    rotation: _FloatArray,
    translation: _FloatArray,
    depth: _FloatArray,
    pose: npt.NDArray[np.float32],
    object_index: _IntArray | None = None,
) -> tuple[_FloatArray, _FloatArray]:
    """Fingertip centres and closing axes in the object frame, as ``collision_detection`` builds
    its dex-net grasps.

    graspnetAPI does it one grasp at a time: ``center = np.dot(R, [depth, 0, 0]) + t``, then
    ``transform_points(center, np.linalg.inv(obj_pose))`` and ``np.dot(obj_pose[:3, :3].T, R)[:, 1]``.
    Here all at once with the same per-grasp operations: ``R[:, 0]·depth`` (the two zero terms of
    the dot product add exactly), then one stacked ``np.matmul`` of the float32 inverse with each
    homogeneous centre, a (4, 4) by (4, 1) product per grasp as in graspnetAPI (so the rounding is
    the same; checked bit for bit against the per-grasp loop in ``tests/scoring/test_evaluator.py``).

    Parameters
    ----------
    rotation : (n, 3, 3) float
    translation : (n, 3) float
    depth : (n,) float
        The grasps, camera frame.
    pose : (4, 4) or (k, 4, 4) float32
        Object → camera: one pose for every grasp, or k poses with ``object_index``.
    object_index : (n,) int, optional
        With k poses: each grasp's pose (the inverse of each pose with grasps is computed once).
    """
    n = rotation.shape[0]
    pose = np.asarray(pose)
    if object_index is None:
        inverse = np.linalg.inv(pose)  # float32, as np.linalg.inv(obj_pose) in graspnetAPI
        inverse_each = np.broadcast_to(inverse, (n, 4, 4))
        transposed = pose[:3, :3].T[None]
    else:  # the poses of the objects with grasps only (as graspnetAPI inverts them)
        used, each = np.unique(object_index, return_inverse=True)
        inverse_each = np.linalg.inv(pose[used])[each]
        transposed = np.ascontiguousarray(np.swapaxes(pose[used, :3, :3], 1, 2))[each]
    center = rotation[:, :, 0] * depth[:, None] + translation
    homogeneous = np.concatenate([center, np.ones((n, 1))], axis=1)[:, :, None]
    centers = np.matmul(inverse_each, homogeneous)[:, :3, 0]
    axes = np.matmul(transposed, rotation)[:, :, 1]
    return np.ascontiguousarray(centers, dtype=np.float64), np.ascontiguousarray(axes, dtype=np.float64)


def _near_union_box(points: _FloatArray, grasps: Grasps6D, gripper: GripperSpec) -> _BoolArray:
    """(m,) bool: the point lies, within 1e-9 m, in the axis-aligned box around every grasp's
    gripper (fingers, palm, closing region); a point outside it is in no region of any grasp.
    O(n + m): the cheap thinning for many grasps."""
    tolerance = 1e-9
    back = gripper.palm_back
    front = np.maximum(grasps.depth, -gripper.finger_base)
    center_local = np.zeros((len(grasps), 3))
    center_local[:, 0] = (back + front) / 2.0
    half_local = np.stack([(front - back) / 2.0, grasps.width / 2.0 + gripper.finger_thickness,
                           np.full(len(grasps), gripper.finger_height / 2.0)], axis=1)  # fmt: skip
    center = grasps.translation + np.einsum("nij,nj->ni", grasps.rotation, center_local)
    half = np.einsum("nij,nj->ni", np.abs(grasps.rotation), half_local) * (1.0 + 1e-9) + tolerance
    low, high = (center - half).min(axis=0), (center + half).max(axis=0)
    return np.all((points >= low) & (points <= high), axis=1)


def stacked_contact_finder(finders: Sequence[SdfContactFinder]) -> StackedSdfContactFinder:
    """The objects' SDFs side by side, for :func:`judge_objects` (by position in ``finders``)."""
    return StackedSdfContactFinder([f.sdf for f in finders], block_samples=SDF_BLOCK)


def collide_object(
    grasps: Grasps6D,
    reachable: _BoolArray,
    box: tuple[_FloatArray, _FloatArray],
    scene_points: _FloatArray,
    table_points: _FloatArray,
    protocol: Protocol,
) -> tuple[_BoolArray, _BoolArray]:
    """``collision_detection`` for the grasps assigned to one object: the crop and the point test.

    Parameters
    ----------
    grasps : Grasps6D
        n grasps in the camera frame (widths already clipped).
    reachable : (n,) bool
        :func:`_can_reach` of the grasps and ``box``: only these are tested (the others touch
        nothing: no collision, empty).
    box : ((3,), (3,)) float
        The object's crop box: its posed model points' bounds ± ``protocol.crop_margin``.
    scene_points : (m, 3) float
        Every posed, voxelised model point of the view (camera frame).
    table_points : (t, 3) float
        The posed table slab (camera frame); only the points inside ``box`` are read.
    protocol : Protocol
        ``gripper`` and ``empty_threshold`` are read.

    Returns
    -------
    collision, empty : (n,) bool
    """
    n = len(grasps)
    low, high = box
    collision = np.zeros(n, dtype=bool)
    empty = np.full(n, protocol.empty_threshold > 0)
    check = np.flatnonzero(reachable)
    if check.size == 0:
        return collision, empty
    tested = grasps if check.size == n else grasps[check]
    # the crop (strict, graspnetAPI's); for a few grasps, thinned to the points near some gripper
    # (points outside every gripper's bounding box lie in no region, so no count changes)
    workspace = np.concatenate([scene_points[in_open_box(scene_points, low, high)],
                                table_points[in_open_box(table_points, low, high)]])  # fmt: skip
    exhaustive = check.size * workspace.shape[0] <= _EXHAUSTIVE_PAIRS
    if exhaustive:
        pass
    elif check.size <= _THIN_MAX_GRASPS:
        workspace = workspace[_near_grippers(workspace, tested, protocol.gripper)]
    else:
        workspace = workspace[_near_union_box(workspace, tested, protocol.gripper)]
    checker = PointCollisionChecker(
        workspace, protocol.gripper, empty_threshold=protocol.empty_threshold, exhaustive=exhaustive
    )
    result = checker.check(tested)
    collision[check], empty[check] = result.collision, result.empty
    return collision, empty


def collide_objects(
    grasps: Grasps6D,
    object_index: _IntArray,
    reachable: _BoolArray,
    low: _FloatArray,
    high: _FloatArray,
    scene_points: _FloatArray,
    table_points: _FloatArray,
    protocol: Protocol,
) -> tuple[_BoolArray, _BoolArray]:
    """:func:`collide_object` for every object of a view at once: the same collision and empty.

    The crops of all objects are one (objects, points) comparison (``in_open_box``'s strict test
    on every axis); every object whose (reachable grasp, cropped point) pairs fit the exhaustive
    budget (:data:`_EXHAUSTIVE_PAIRS`, as in :func:`collide_object`; objects with more than
    :data:`_THIN_MAX_GRASPS` grasps are not even cropped here) becomes one group, its
    reachable grasps with exactly its own crop, and one
    :meth:`~graspnet_planar.scoring.collision.PointCollisionChecker.count_groups` tests them all
    (per group the z broadcast, then the region test of every group's slab pairs at once: the
    same counts and bits as the per-object checker). Objects over the budget go through
    :func:`collide_object` one by one (the thinned paths).

    Parameters
    ----------
    grasps : Grasps6D
        n grasps in the camera frame (widths already clipped).
    object_index : (n,) int
        Each grasp's object: a row of ``low`` and ``high``.
    reachable : (n,) bool
        :func:`_can_reach` of each grasp and its object's box: only these are tested.
    low, high : (k, 3) float
        The objects' crop boxes (rows of objects without grasps are not read).
    scene_points : (m, 3) float
    table_points : (t, 3) float
        As for :func:`collide_object`.
    protocol : Protocol
        ``gripper`` and ``empty_threshold`` are read.

    Returns
    -------
    collision, empty : (n,) bool
    """
    n = len(grasps)
    collision = np.zeros(n, dtype=bool)
    empty = np.full(n, protocol.empty_threshold > 0)
    check = np.flatnonzero(reachable)
    if check.size == 0:
        return collision, empty
    objects, slot, grasp_count = np.unique(object_index[check], return_inverse=True, return_counts=True)
    # an object with many grasps (the label pipeline's hundreds) is over the budget for any crop
    # but the smallest: it goes to collide_object without the batched crop (the same counts)

    def alone(obj: int) -> None:
        members = np.flatnonzero(object_index == obj)
        collision[members], empty[members] = collide_object(
            grasps[members], reachable[members], (low[obj], high[obj]), scene_points, table_points, protocol
        )

    for obj in objects[grasp_count > _THIN_MAX_GRASPS].tolist():
        alone(obj)
    few = grasp_count <= _THIN_MAX_GRASPS
    if not few.all():
        objects, grasp_count = objects[few], grasp_count[few]
        check, slot = check[few[slot]], (np.cumsum(few) - 1)[slot[few[slot]]]
    if check.size == 0:
        return collision, empty
    points = np.concatenate([scene_points, table_points])
    crop = np.ones((objects.size, points.shape[0]), dtype=bool)
    for axis in range(3):  # in_open_box of every object's box, (objects, points)
        coordinate = points[None, :, axis]
        crop &= (coordinate > low[objects, axis, None]) & (coordinate < high[objects, axis, None])
    crop_size = crop.sum(axis=1)
    exhaustive = grasp_count * crop_size <= _EXHAUSTIVE_PAIRS
    for obj in objects[~exhaustive].tolist():
        alone(obj)
    groups = []
    for position in np.flatnonzero(exhaustive & (crop_size > 0)).tolist():
        groups.append((check[slot == position], np.flatnonzero(crop[position])))
    if not groups:
        return collision, empty
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():  # in no crop (every comparison with NaN or ±inf fails one side), never paired
        points = np.where(finite[:, None], points, 0.0)
    checker = PointCollisionChecker(
        points, protocol.gripper, empty_threshold=protocol.empty_threshold, exhaustive=True
    )
    hit, inner = checker.count_groups(grasps, groups)
    tested = np.concatenate([members for members, _ in groups])
    collision[tested] = hit[tested]
    empty[tested] = inner[tested] < protocol.empty_threshold
    return collision, empty


def judge_objects(
    grasps: Grasps6D,
    object_index: _IntArray,
    boxes: Mapping[int, tuple[_FloatArray, _FloatArray]],
    scene_points: _FloatArray,
    table_points: _FloatArray,
    poses: npt.NDArray[np.float32],
    contact_search: StackedSdfContactFinder,
    protocol: Protocol,
) -> tuple[_BoolArray, _BoolArray, _FloatArray, _BoolArray]:
    """``collision_detection`` and ``get_grasp_score`` for a view's grasps, each on its assigned object.

    The reach test (each grasp against its object's box) runs for all grasps at once, the crops and
    the collision test of all objects in one pass (:func:`collide_objects`, each grasp against its
    own object's crop, the counts of :func:`collide_object`); then the
    grasps that are neither colliding nor empty go, all objects together, through the dex-net
    frames, one SDF contact search (:class:`~graspnet_planar.scoring.sdf.StackedSdfContactFinder`,
    the same bits as one search per object) and the friction grid. Every step is per grasp, with
    that grasp's box, pose and SDF: the same numbers as object by object.

    Parameters
    ----------
    grasps : Grasps6D
        n grasps in the camera frame (widths already clipped).
    object_index : (n,) int
        Each grasp's object: a position in ``poses`` and ``contact_search.sdfs``.
    boxes : mapping int → ((3,), (3,)) float
        The crop box of every object in ``object_index`` (posed model points' bounds ± margin).
    scene_points : (m, 3) float
        Every posed, voxelised model point of the view (camera frame).
    table_points : (t, 3) float
        The posed table slab (camera frame).
    poses : (k, 4, 4) float32
        Object → camera, as graspnetAPI stores them.
    contact_search : StackedSdfContactFinder
        The objects' ``textured.sdf`` grids, by position.
    protocol : Protocol
        ``gripper``, ``empty_threshold`` and ``friction_coefficients`` are read.

    Returns
    -------
    collision, empty : (n,) bool
    friction_coefficient : (n,) float64
        Smallest passing μ of the protocol's list, −1 for a failure.
    reachable : (n,) bool
        The gripper may touch its object's crop box (False: nothing between the fingers).
    """
    n = len(grasps)
    friction = np.full(n, -1.0)
    if n == 0:
        return np.zeros(0, dtype=bool), np.full(0, protocol.empty_threshold > 0), friction, np.zeros(0, dtype=bool)
    objects = np.unique(object_index).tolist()
    low = np.zeros((objects[-1] + 1, 3))
    high = np.zeros((objects[-1] + 1, 3))
    for i in objects:
        low[i], high[i] = boxes[i]
    reachable = _can_reach(grasps, gripper_reach(grasps, protocol.gripper), low[object_index], high[object_index])
    collision, empty = collide_objects(
        grasps, object_index, reachable, low, high, scene_points, table_points, protocol
    )
    tested = np.flatnonzero(reachable & ~collision & ~empty)
    if tested.size:
        centers, axes = dexnet_frame(
            grasps.rotation[tested], grasps.translation[tested], grasps.depth[tested], poses, object_index[tested]
        )
        contacts = contact_search.find_contacts(object_index[tested], centers, axes, grasps.width[tested])
        friction[tested] = friction_grid_score(contacts, protocol.friction_coefficients)
    return collision, empty, friction, reachable


@dataclass(frozen=True, eq=False)
class Judgement:
    """The evaluator's verdict on each of n grasps.

    Attributes
    ----------
    object_index : (n,) int64
        Position of the assigned object (nearest posed model point) in the scene's ``object_ids``.
    object_id : (n,) int64
    collision, empty : (n,) bool
    friction_coefficient : (n,) float64
        Smallest passing μ of the protocol's list, −1 for a failure (collision, empty, no contacts,
        no force closure at the largest μ).
    """

    object_index: _IntArray
    object_id: _IntArray
    collision: _BoolArray
    empty: _BoolArray
    friction_coefficient: _FloatArray

    @property
    def free(self) -> _BoolArray:
        """(n,) bool: neither in collision nor empty."""
        return ~self.collision & ~self.empty

    @property
    def success(self) -> _BoolArray:
        """(n,) bool: the grasp scores a μ of the list."""
        return self.friction_coefficient > 0


@dataclass(frozen=True, eq=False)
class EvaluatorScene:
    """What the evaluator prepares once per scene: voxelised model points, SDF contact finders and
    the table slab, for a given protocol.

    Attributes
    ----------
    object_ids : (k,) int64
    model_points : tuple of (m_i, 3) float64
        ``nontextured.ply`` points voxel-downsampled to ``protocol.voxel_size``, object frame.
    contact_finders : tuple of SdfContactFinder
    table_points : (t, 3) float64
        The table slab in the table frame (``protocol.table_size``, ``protocol.table_grid``).
    protocol : Protocol
    contact_search : StackedSdfContactFinder
        The same SDFs side by side, for one contact search per view (built on first use).
    """

    object_ids: _IntArray
    model_points: tuple[_FloatArray, ...]
    contact_finders: tuple[SdfContactFinder, ...]
    table_points: _FloatArray
    protocol: Protocol

    @classmethod
    def build(
        cls,
        object_ids: Sequence[int],
        points: Sequence[npt.ArrayLike],
        sdfs: Sequence[SignedDistanceField],
        protocol: Protocol,
    ) -> EvaluatorScene:
        """Voxelise each object's points and build its SDF contact finder, as ``eval_scene``'s set-up.

        Parameters
        ----------
        object_ids : sequence of int
        points : sequence of (m_i, 3) float
            Each object's ``nontextured.ply`` points, object frame.
        sdfs : sequence of SignedDistanceField
            Each object's ``textured.sdf``.
        protocol : Protocol
        """
        if not len(object_ids) == len(points) == len(sdfs):
            raise GeometryError(f"{len(object_ids)} object ids, {len(points)} point sets, {len(sdfs)} SDFs")
        model_points, finders = [], []
        for cloud, sdf in zip(points, sdfs, strict=True):
            model_points.append(readonly(voxel_down_sample(np.asarray(cloud, dtype=np.float64), protocol.voxel_size)))
            finder = SdfContactFinder(sdf, block_samples=SDF_BLOCK)
            # build the SDF's lookup tables now (set-up), not during the first view
            finder.find_contacts(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), np.zeros(1))
            finders.append(finder)
        table = table_slab_points(*protocol.table_size, grid_size=protocol.table_grid)  # centred under the top
        return cls(
            object_ids=readonly(np.asarray(object_ids, dtype=np.int64)),
            model_points=tuple(model_points),
            contact_finders=tuple(finders),
            table_points=readonly(table),
            protocol=protocol,
        )

    @cached_property
    def contact_search(self) -> StackedSdfContactFinder:
        return stacked_contact_finder(self.contact_finders)

    def posed(self, object_poses: npt.ArrayLike) -> tuple[list[_FloatArray], _FloatArray, _IntArray]:
        """Posed model points (graspnetAPI's transform of the float32 poses), their concatenation and
        the owner (position in ``object_ids``) of each point."""
        poses = np.asarray(object_poses, dtype=np.float32)
        posed = [transform_points(points, poses[i]) for i, points in enumerate(self.model_points)]
        scene = np.concatenate(posed) if posed else np.zeros((0, 3))
        owner = np.concatenate([np.full(len(p), i, dtype=np.int64) for i, p in enumerate(posed)] or [np.zeros(0, int)])
        return posed, scene, owner

    def judge(
        self,
        grasps: Grasps6D,
        object_poses: npt.ArrayLike,
        table_pose: npt.ArrayLike,
        *,
        stored_dtype: npt.DTypeLike = np.float32,
    ) -> Judgement:
        """Judge each grasp as the evaluator judges a selected grasp (no NMS, no top-k cut).

        Width clip to ``[0, protocol.max_width]`` in ``stored_dtype``, assignment to the nearest
        posed model point, then :func:`judge_objects` (collision per assigned object, one contact
        search for all).

        Parameters
        ----------
        grasps : Grasps6D
            n grasps in the view's camera frame.
        object_poses : (k, 4, 4) float
            Object → camera poses of the view, paired with ``object_ids`` by position (rounded
            through float32, as graspnetAPI stores them).
        table_pose : (4, 4) float
            Table → camera: ``np.linalg.inv(cam0_wrt_table @ camera_poses[view])``.
        stored_dtype : dtype
            The dtype the grasps reach the evaluator in (planar-v1 submissions: float32).
        """
        from graspnet_planar.kdtree import ckdtree

        cKDTree = ckdtree()

        protocol = self.protocol
        n = len(grasps)
        poses = np.asarray(object_poses, dtype=np.float32)
        if poses.shape != (len(self.object_ids), 4, 4):
            raise GeometryError(f"object_poses must have shape ({len(self.object_ids)}, 4, 4), got {poses.shape}")
        object_index = np.zeros(n, dtype=np.int64)
        collision = np.zeros(n, dtype=bool)
        empty = np.zeros(n, dtype=bool)
        friction = np.full(n, -1.0)
        posed, scene, owner = self.posed(poses)
        if n == 0 or scene.shape[0] == 0:  # no model points: nothing can lie between the fingers
            return Judgement(object_index, np.full(n, -1, dtype=np.int64), collision, np.full(n, n > 0), friction)
        limit = float(np.asarray(protocol.max_width, dtype=stored_dtype))
        width = np.where(grasps.width > limit, limit, grasps.width)
        grasps = grasps.replace(width=np.where(width < 0, 0.0, width))
        object_index = nearest_object(grasps.translation, scene, owner, cKDTree(scene))
        table = transform_points(self.table_points, np.asarray(table_pose, dtype=np.float64))
        margin = protocol.crop_margin
        boxes = {i: (posed[i].min(axis=0) - margin, posed[i].max(axis=0) + margin)
                 for i in np.unique(object_index).tolist()}  # fmt: skip
        collision, empty, friction, _ = judge_objects(
            grasps, object_index, boxes, scene, table, poses, self.contact_search, protocol
        )
        return Judgement(object_index, self.object_ids[object_index], collision, empty, friction)
