"""The exact mesh backend: gripper boxes against closed meshes and the table (python-fcl + ray parity)."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import GeometryError
from graspnet_planar.geometry.rotations import matrix_to_quaternion
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperBoxes, GripperSpec
from graspnet_planar.scoring.collision.result import (
    COLLISION_PARTS,
    CollisionResult,
    _BoolArray,
    _FloatArray,
    _no_grasps,
    _validated_grasps,
    _validated_gripper,
)
from graspnet_planar.scoring.scene import CollisionScene, Table

__all__ = ["MeshCollisionChecker"]

logger = logging.getLogger(__name__)

#: The point of each box whose occupancy is tested before fcl runs (as fractions of the box's half
#: extents along the gripper axes). One point of a box decides containment (a box that meets no
#: surface is entirely inside or entirely outside a closed one), and a point inside an object is
#: a contact that fcl need not find. Fingers, palm and sweep: the centre. Closing region: a point
#: 70 % of the way from its centre to the fingertip face, where the grasped object usually is.
#: Measured on the benchmark scene: these beat other points and more points per box.
_PART_PROBES: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),)
_CLOSING_PROBES: tuple[tuple[float, float, float], ...] = ((0.7, 0.0, 0.0),)


# ---------------------------------------------------------------------------------------------
# small vectorised geometry


@dataclass(frozen=True)
class _WorldBoxes:
    """One gripper part for a batch of grasps, in the scene frame."""

    center: _FloatArray  # (n, 3) box centres, scene frame
    half_extent: _FloatArray  # (n, 3) half sides along the gripper's x, y, z
    aabb_half: _FloatArray  # (n, 3) half sides of the scene-frame AABB


def _world_boxes(rotation: _FloatArray, translation: _FloatArray, boxes: GripperBoxes) -> _WorldBoxes:
    center = translation + np.einsum("nij,nj->ni", rotation, boxes.center)
    aabb_half = np.einsum("nij,nj->ni", np.abs(rotation), boxes.half_extent)
    return _WorldBoxes(center, boxes.half_extent, aabb_half)


def _boxes_touch_box(
    center: _FloatArray,
    axes: _FloatArray,
    half_extent: _FloatArray,
    box_pose: _FloatArray,
    box_half_extent: _FloatArray,
) -> _BoolArray:
    """Separating-axis test of oriented boxes against other oriented boxes (touching counts).

    Parameters
    ----------
    center : (n, 3) float
        Box centres, scene frame.
    axes : (n, 3, 3) float
        Box axes as columns, scene frame.
    half_extent : (n, 3) float
        Half sides along those axes.
    box_pose : (4, 4) or (n, 4, 4) float
        The other box's frame (its centre is the origin) → scene frame: one for all, or one per row.
    box_half_extent : (3,) or (n, 3) float
        The other box's half sides.

    Returns
    -------
    (n,) bool
        True where the closed boxes intersect.
    """
    n = center.shape[0]
    pose = np.broadcast_to(box_pose, (n, 4, 4))
    frame = pose[:, :3, :3]
    # component-major (3, n) and (3, 3, n) arrays: the per-axis terms below are then contiguous
    a = np.broadcast_to(box_half_extent, (n, 3)).T
    b = half_extent.T
    rel = np.einsum("ni,nij->jn", center - pose[:, :3, 3], frame)  # centres in the other box's frame
    rot = np.einsum("nji,njk->ikn", frame, axes)  # rot[i, k] = e_i · a_k
    abs_rot = np.abs(rot) + 1e-12  # guards the cross-product axes of parallel edges
    # the other box's axes e_i, then this box's axes a_k
    separated = np.any(np.abs(rel) > a + np.einsum("ikn,kn->in", abs_rot, b), axis=0)
    separated |= np.any(np.abs(np.einsum("in,ikn->kn", rel, rot)) > b + np.einsum("ikn,in->kn", abs_rot, a), axis=0)
    # the nine cross products e_i × a_k
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for k in range(3):
            k1, k2 = (k + 1) % 3, (k + 2) % 3
            radius_a = a[i1] * abs_rot[i2, k] + a[i2] * abs_rot[i1, k]
            radius_b = b[k1] * abs_rot[i, k2] + b[k2] * abs_rot[i, k1]
            dist = np.abs(rel[i2] * rot[i1, k] - rel[i1] * rot[i2, k])
            separated |= dist > radius_a + radius_b
    return ~separated


def _bounding_box(vertices: _FloatArray) -> tuple[_FloatArray, _FloatArray]:
    """An oriented box holding every vertex: principal axes of the vertices, or the AABB if smaller.

    Returns
    -------
    pose : (4, 4) float64
        Box frame (centre at the origin) → the vertices' frame.
    half_extent : (3,) float64
        Half sides, grown by a relative 1e-9 so rounding never puts a vertex outside.
    """
    frames = [np.eye(3)]
    if vertices.shape[0] >= 3:
        _, vectors = np.linalg.eigh(np.cov(vertices.T))
        if np.linalg.det(vectors) < 0:
            vectors[:, 2] *= -1
        frames.append(vectors)
    boxes = []
    for frame in frames:
        local = vertices @ frame
        low, high = local.min(axis=0), local.max(axis=0)
        pose = np.eye(4)
        pose[:3, :3] = frame
        pose[:3, 3] = frame @ ((low + high) / 2.0)
        half = (high - low) / 2.0
        half = half + 1e-9 * (np.abs(local).max() + half) + 1e-12
        boxes.append((float(np.prod(half)), pose, half))
    _, pose, half = min(boxes, key=lambda box: box[0])
    return pose, half


def _table_hits(table: Table, rotation: _FloatArray, part: _WorldBoxes) -> _BoolArray:
    """(n,) bool: the part touches the table (half-space: its lowest corner is at or below the top)."""
    if table.size is None:
        normal = table.normal
        # lowest point of the box along the table normal, relative to the table top
        proj = np.abs(np.einsum("i,nij->nj", normal, rotation))  # |n · a_j|, (n, 3)
        lowest = (part.center - table.pose[:3, 3]) @ normal - np.einsum("nj,nj->n", proj, part.half_extent)
        return lowest <= 0.0
    size = np.asarray(table.size, dtype=np.float64)
    box_pose = table.pose @ _translation_matrix((0.0, 0.0, -size[2] / 2.0))
    return _boxes_touch_box(part.center, rotation, part.half_extent, box_pose, size / 2.0)


def _translation_matrix(offset: Sequence[float]) -> _FloatArray:
    out = np.eye(4)
    out[:3, 3] = offset
    return out


def _is_closed(faces: npt.NDArray[np.int64]) -> bool:
    """Every edge is shared by exactly two faces (what ray parity needs; winding does not matter)."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


# ---------------------------------------------------------------------------------------------
# the exact mesh backend


class MeshCollisionChecker:
    """Exact collision of the gripper boxes with posed watertight meshes and a table.

    Parameters
    ----------
    scene : CollisionScene
        Posed object meshes (scene frame) and an optional table. Meshes should be watertight:
        surface contact is exact for any triangle soup, but "a part lies entirely inside an
        object" is decided by ray parity, which needs a closed surface (a warning is logged for
        an open mesh).
    gripper : GripperSpec
        Gripper dimensions; every box comes from :meth:`GripperSpec.boxes`.
    approach_sweep : bool
        Also count contact of the approach sweep (the palm's cross-section swept
        ``gripper.approach_sweep`` metres back from the palm) as a collision.

    Notes
    -----
    A part (closed box) collides with an object iff it meets the object's surface or lies inside
    it. Per part, for all grasps at once where possible:

    1. the table, in numpy (half-space: the box's lowest corner along the table normal is at or
       below the top; finite table: a separating-axis box–box test);
    2. a broad phase in numpy: the part's scene-frame AABB against every object's AABB, then
       (fingers, palm, sweep) a separating-axis test against the object's oriented bounding box
       (principal axes of its vertices); no overlap → no contact;
    3. occupancy (batched ray parity with 3 rays, open3d) of one point of the part (the centre;
       for the closing region a point toward the fingertips, where the object usually is):
       inside an object → contact. That point also decides containment exactly: a box that
       meets no surface is either entirely inside or entirely outside a closed surface;
    4. the remaining (part, object) pairs go to fcl (box against the object's BVH, a surface
       test), grasp by grasp, stopping at a grasp's first contact.

    Objects are one fcl ``BVHModel`` each, in the scene frame, built once (a per-object BVH lets
    the broad phase hand fcl only the object a part is near). The gripper is one ``fcl.Box``
    whose sides and pose are set per query: python-fcl lets a box's sides change in place, so no
    geometry is built per grasp; a query costs ~2 µs of Python (setters and call) plus the BVH
    traversal. ``last_stats`` counts the work of the last :meth:`check`.

    A checker holds fcl and open3d objects: it is neither thread-safe nor picklable; build one
    per scene inside each worker process.
    """

    def __init__(
        self,
        scene: CollisionScene,
        gripper: GripperSpec = GripperSpec(),  # noqa: B008 - frozen dataclass, safe default
        *,
        approach_sweep: bool = False,
    ) -> None:
        if not isinstance(scene, CollisionScene):
            raise GeometryError(f"scene must be a CollisionScene, got {type(scene).__name__}")
        import fcl
        import open3d as o3d

        self._gripper = _validated_gripper(gripper)
        self._approach_sweep = bool(approach_sweep)
        self._parts = COLLISION_PARTS + (("approach_sweep",) if self._approach_sweep else ())
        self._table = scene.table
        self._fcl = fcl
        tensor: Any = o3d.core.Tensor
        self._o3d_tensor = tensor
        self._objects: list[Any] = []
        self._occupancy: list[Any] = []
        lows, highs, obb_poses, obb_halves = [], [], [], []
        for mesh in scene.meshes:
            vertices = mesh.scene_vertices
            faces = mesh.faces
            if not _is_closed(faces):
                logger.warning(
                    "mesh of object %d is not watertight: containment (a part entirely inside it) "
                    "is decided by ray parity and may be wrong",
                    mesh.object_id,
                )
            bvh = fcl.BVHModel()
            bvh.beginModel(vertices.shape[0], faces.shape[0])
            bvh.addSubModel(vertices, faces)
            bvh.endModel()
            self._objects.append(fcl.CollisionObject(bvh, fcl.Transform()))
            raycaster = o3d.t.geometry.RaycastingScene()
            raycaster.add_triangles(tensor(vertices.astype(np.float32)), tensor(faces.astype(np.uint32)))
            self._occupancy.append(raycaster)
            used = vertices[np.unique(faces)]
            lows.append(used.min(axis=0))
            highs.append(used.max(axis=0))
            obb_pose, obb_half = _bounding_box(used)
            obb_poses.append(obb_pose)
            obb_halves.append(obb_half)
        self._aabb_low = np.array(lows).reshape(-1, 3)
        self._aabb_high = np.array(highs).reshape(-1, 3)
        self._obb_pose = np.array(obb_poses).reshape(-1, 4, 4)
        self._obb_half = np.array(obb_halves).reshape(-1, 3)
        self._box = fcl.Box(1.0, 1.0, 1.0)
        self._box_object = fcl.CollisionObject(self._box, fcl.Transform())
        self._request = fcl.CollisionRequest(num_max_contacts=1, enable_contact=False)
        self._result = fcl.CollisionResult()
        #: counters of the last check() call, for benchmarks and tests
        self.last_stats: dict[str, int] = {}

    @property
    def gripper(self) -> GripperSpec:
        """The gripper the checker tests."""
        return self._gripper

    @property
    def approach_sweep(self) -> bool:
        """Whether contact of the approach sweep counts as a collision."""
        return self._approach_sweep

    def check(self, grasps: Grasps6D) -> CollisionResult:
        """Collision and emptiness of each grasp.

        Parameters
        ----------
        grasps : Grasps6D
            n grasps in the scene frame (metres). Only rotation, translation, width and depth are
            read; the finger height is ``gripper.finger_height``.

        Returns
        -------
        CollisionResult
            ``collision``: a finger, the palm (or the sweep when enabled) touches an object or
            the table. ``empty``: the closing region neither meets an object's surface nor lies
            inside an object (the table does not count).
        """
        grasps = _validated_grasps(grasps)
        n = len(grasps)
        self.last_stats = {"grasps": n, "occupancy_queries": 0, "fcl_calls": 0, "fcl_hits": 0}
        if n == 0:
            return _no_grasps()
        rotation = grasps.rotation
        boxes = self._gripper.boxes(grasps.width, grasps.depth)
        parts = [_world_boxes(rotation, grasps.translation, boxes[name]) for name in self._parts]
        closing = _world_boxes(rotation, grasps.translation, boxes["closing_region"])

        collision = np.zeros(n, dtype=bool)
        if self._table is not None:
            for part in parts:
                collision |= _table_hits(self._table, rotation, part)
        quaternions = matrix_to_quaternion(rotation)
        collision |= self._touches_objects(
            parts, rotation, quaternions, skip=collision, probes=_PART_PROBES, use_obb=True
        )
        # the closing region is probed near the fingertips, where the grasped object usually is
        filled = self._touches_objects(
            [closing], rotation, quaternions, skip=np.zeros(n, dtype=bool), probes=_CLOSING_PROBES, use_obb=False
        )
        return CollisionResult(collision, ~filled)

    # -----------------------------------------------------------------------------------------
    def _touches_objects(
        self,
        parts: list[_WorldBoxes],
        rotation: _FloatArray,
        quaternions: _FloatArray,
        skip: _BoolArray,
        probes: tuple[tuple[float, float, float], ...],
        use_obb: bool,
    ) -> _BoolArray:
        """(n,) bool: any of the parts meets any object (surface or containment).

        ``probes`` (at least one) are points of each part box, as fractions of its half extents
        along its axes, whose occupancy is tested before fcl runs: one inside an object is a
        contact, and any one of them decides containment (a box that meets no surface lies inside
        an object iff each of its points does). ``use_obb`` adds the oriented-bounding-box
        broad phase (it pays where many parts pass near objects without touching them).
        """
        if not probes:
            raise ValueError("at least one probe point is needed to decide containment")
        n = skip.shape[0]
        hit = np.zeros(n, dtype=bool)
        n_objects = self._aabb_low.shape[0]
        if n_objects == 0:
            return hit
        # broad phase: (n, parts, objects) AABB overlap, closed intervals
        low = np.stack([p.center - p.aabb_half for p in parts], axis=1)[:, :, None, :]
        high = np.stack([p.center + p.aabb_half for p in parts], axis=1)[:, :, None, :]
        overlap = np.all((low <= self._aabb_high) & (high >= self._aabb_low), axis=3)
        overlap &= ~skip[:, None, None]
        gi, pi, oi = np.nonzero(overlap)  # candidate (grasp, part, object) pairs, grasp-major
        if gi.size == 0:
            return hit
        # tighter: the part against the object's oriented bounding box
        if use_obb:
            obb = _boxes_touch_box(
                np.stack([p.center for p in parts], axis=1)[gi, pi],
                rotation[gi],
                np.stack([p.half_extent for p in parts], axis=1)[gi, pi],
                self._obb_pose[oi],
                self._obb_half[oi],
            )
            gi, pi, oi = gi[obb], pi[obb], oi[obb]
            if gi.size == 0:
                return hit

        # occupancy of the probe points that lie inside the pair's object AABB, batched per object
        centers = np.stack([p.center for p in parts], axis=1)  # (n, parts, 3)
        halves = np.stack([p.half_extent for p in parts], axis=1)  # (n, parts, 3)
        query_points, query_grasps, query_objects = [], [], []
        for fraction in probes:
            if any(fraction):
                local = halves[gi, pi] * np.asarray(fraction)
                points = centers[gi, pi] + np.einsum("kij,kj->ki", rotation[gi], local)
            else:
                points = centers[gi, pi]
            inside_aabb = np.all((points >= self._aabb_low[oi]) & (points <= self._aabb_high[oi]), axis=1)
            query_points.append(points[inside_aabb])
            query_grasps.append(gi[inside_aabb])
            query_objects.append(oi[inside_aabb])
        q_points = np.concatenate(query_points)
        q_grasps = np.concatenate(query_grasps)
        q_objects = np.concatenate(query_objects)
        order = np.argsort(q_objects, kind="stable")
        bounds = np.searchsorted(q_objects[order], np.arange(n_objects + 1))
        for obj in range(n_objects):
            rows = order[bounds[obj] : bounds[obj + 1]]
            if rows.size == 0:
                continue
            query = self._o3d_tensor(np.ascontiguousarray(q_points[rows], dtype=np.float32))
            inside = self._occupancy[obj].compute_occupancy(query, nthreads=1, nsamples=3).numpy() > 0.5
            hit[q_grasps[rows[inside]]] = True
        self.last_stats["occupancy_queries"] += int(q_points.shape[0])

        # narrow phase with fcl for the rest, grasp by grasp, stopping at a grasp's first contact
        keep = ~hit[gi]
        gi, pi, oi = gi[keep], pi[keep], oi[keep]
        if gi.size == 0:
            return hit
        # flat lists of floats (nested lists would be many small containers, which wakes the
        # garbage collector again and again); per-call slices are freed at once
        sides = np.stack([2.0 * p.half_extent for p in parts], axis=1)[gi, pi].ravel().tolist()
        quats = quaternions.ravel().tolist()
        pair_centers = list(centers[gi, pi])  # setTranslation wants an ndarray
        box, box_object, objects = self._box, self._box_object, self._objects
        collide, request, result = self._fcl.collide, self._request, self._result
        done = hit.tolist()
        calls = hits = 0
        for k, (g, obj) in enumerate(zip(gi.tolist(), oi.tolist(), strict=True)):
            if done[g]:
                continue
            box.side = sides[3 * k : 3 * k + 3]
            box_object.setQuatRotation(quats[4 * g : 4 * g + 4])
            box_object.setTranslation(pair_centers[k])
            calls += 1
            if collide(box_object, objects[obj], request, result):
                done[g] = True
                hits += 1
                result.contacts.clear()
        self.last_stats["fcl_calls"] += calls
        self.last_stats["fcl_hits"] += hits
        return np.array(done, dtype=bool)
