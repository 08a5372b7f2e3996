"""graspnetAPI's evaluation collision model: scene points against the gripper boxes."""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import GeometryError
from graspnet_planar.geometry.points import (
    table_slab_points,
    voxel_down_sample,
)
from graspnet_planar.geometry.rotations import transform_points
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.scene import CollisionScene, PosedMesh

if TYPE_CHECKING:
    from scipy.spatial import cKDTree
from graspnet_planar.scoring.collision.result import (
    CollisionResult,
    _BoolArray,
    _FloatArray,
    _no_grasps,
    _validated_grasps,
    _validated_gripper,
)

__all__ = ["GRASPNET_EMPTY_THRESHOLD", "GRASPNET_VOXEL_SIZE", "PointCollisionChecker", "sample_surface_points"]

# graspnetAPI's evaluation point model (``eval_utils``): the one home of its numbers (the table
# slab's are beside table_slab_points in graspnet_planar.geometry.points); the protocols of
# :mod:`benchmark.protocol` take their defaults from here.
#: Model points are voxel-downsampled to this size, metres.
GRASPNET_VOXEL_SIZE = 0.008
#: A grasp with fewer points between its fingers is empty.
GRASPNET_EMPTY_THRESHOLD = 10


# ---------------------------------------------------------------------------------------------
# graspnetAPI's point model


def sample_surface_points(
    mesh: PosedMesh,
    spacing: float,
    rng: np.random.Generator | int = 0,
) -> _FloatArray:
    """Points on a mesh's surface in its object frame: the vertices plus area-uniform samples.

    Parameters
    ----------
    mesh : PosedMesh
        The mesh (its pose is not applied).
    spacing : float
        Mean distance between samples, metres: ``ceil(area / spacing²)`` samples are drawn.
    rng : numpy.random.Generator or int
        Source of randomness (a seed makes a fresh generator).

    Returns
    -------
    (k, 3) float64
        Surface points, object frame, metres.
    """
    if not (math.isfinite(spacing) and spacing > 0):
        raise GeometryError(f"spacing must be positive, got {spacing!r}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    tri = mesh.vertices[mesh.faces]  # (f, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = float(area.sum())
    count = math.ceil(total / spacing**2) if total > 0 else 0
    if count == 0:
        return mesh.vertices.copy()
    face = gen.choice(area.size, size=count, p=area / total)
    u, v = gen.random(count), gen.random(count)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = tri[face]
    samples = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return np.concatenate([mesh.vertices, samples])


class PointCollisionChecker:
    """graspnetAPI's evaluation collision model: scene points against the gripper boxes.

    Each scene point ``p`` is moved into each grasp's gripper frame, ``(p − t) @ R``, giving
    ``(x, y, z)``; with w = width, D = depth and the gripper's dimensions (graspnetAPI's defaults:
    finger thickness 0.01, finger height 0.02, finger base 0.02, palm thickness 0.01) a point is in

    ======================  ==================================================================
    region                  condition (as in ``graspnetAPI.utils.eval_utils.collision_detection``)
    ======================  ==================================================================
    every region            ``−height/2 < z < height/2``
    left finger             ``−base < x < D``  and ``−(w/2 + thickness) < y < −w/2``
    right finger            ``−base < x < D``  and ``w/2 < y < w/2 + thickness``
    palm                    ``−(base + palm) < x < −base``  and ``−(w/2 + thickness) < y < w/2 + thickness``
    closing region (inner)  ``−base < x < D``  and ``−w/2 ≤ y ≤ w/2``
    approach sweep          ``−(base + palm + sweep) < x < −(base + palm)`` and ``|y| < w/2 + thickness``
    ======================  ==================================================================

    ``collision``: any point in a finger or the palm (or the sweep, which graspnetAPI does not
    have, when ``approach_sweep``); ``empty``: fewer than ``empty_threshold`` points in the
    closing region (graspnetAPI counts table points there too). graspnetAPI ORs ``empty`` into its
    collision mask; here they stay apart (``CollisionResult.ok`` is the conjunction). The finger
    height is ``gripper.finger_height``, never the grasp's height column (graspnetAPI also uses a
    fixed 0.02).

    Parameters
    ----------
    points : (m, 3) float
        Scene points in the scene frame, metres (graspnetAPI: the posed, voxelised model points
        of every object plus the table slab; see :meth:`from_scene`). graspnetAPI also crops them
        to the assigned object's bounding box ± 0.05 m before testing; do that crop before
        building a checker to reproduce it.
    gripper : GripperSpec
        Gripper dimensions.
    approach_sweep : bool
        Count points in the approach sweep as a collision.
    empty_threshold : int
        A grasp is empty if fewer than this many points lie in its closing region (≥ 0;
        graspnetAPI: 10).
    chunk_size : int
        Grasps per batch; memory grows with ``chunk_size`` × the points within a gripper's reach.
    exhaustive : bool
        Test every (grasp, point) pair instead of the KD-tree's candidates (no tree is built):
        the same result, faster for a few grasps against a few thousand points (memory grows with
        ``chunk_size`` × m).
    """

    def __init__(
        self,
        points: npt.ArrayLike,
        gripper: GripperSpec = GripperSpec(),  # noqa: B008 - frozen dataclass, safe default
        *,
        approach_sweep: bool = False,
        empty_threshold: int = GRASPNET_EMPTY_THRESHOLD,
        chunk_size: int = 512,
        exhaustive: bool = False,
    ) -> None:
        pts = np.array(points, dtype=np.float64, copy=True)
        if pts.size == 0:
            pts = pts.reshape(0, 3)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise GeometryError(f"points must have shape (m, 3), got {np.shape(points)}")
        if not np.all(np.isfinite(pts)):
            raise GeometryError("points hold NaN or infinity")
        if isinstance(empty_threshold, bool) or int(empty_threshold) != empty_threshold or empty_threshold < 0:
            raise GeometryError(f"empty_threshold must be a non-negative integer, got {empty_threshold!r}")
        if isinstance(chunk_size, bool) or int(chunk_size) != chunk_size or chunk_size < 1:
            raise GeometryError(f"chunk_size must be a positive integer, got {chunk_size!r}")
        pts.setflags(write=False)
        self._points = pts
        self._gripper = _validated_gripper(gripper)
        self._approach_sweep = bool(approach_sweep)
        self._empty_threshold = int(empty_threshold)
        self._chunk_size = int(chunk_size)
        self._exhaustive = bool(exhaustive)
        self._points_by_axis = np.ascontiguousarray(pts.T)  # (3, m): the exhaustive path's broadcasts
        self._tree: cKDTree | None = None
        if pts.shape[0] and not self._exhaustive:
            from graspnet_planar.kdtree import ckdtree

            self._tree = ckdtree()(pts)

    @property
    def points(self) -> _FloatArray:
        """(m, 3) read-only scene points, scene frame, metres."""
        return self._points

    @classmethod
    def from_scene(
        cls,
        scene: CollisionScene,
        *,
        voxel_size: float = GRASPNET_VOXEL_SIZE,
        table_points: bool = True,
        sample_spacing: float | None = None,
        rng: np.random.Generator | int = 0,
        gripper: GripperSpec = GripperSpec(),  # noqa: B008
        approach_sweep: bool = False,
        empty_threshold: int = GRASPNET_EMPTY_THRESHOLD,
        chunk_size: int = 512,
    ) -> PointCollisionChecker:
        """A checker on graspnetAPI-style points of a mesh scene.

        Each mesh's surface is sampled densely in its object frame
        (:func:`sample_surface_points`), voxel-downsampled there (:func:`voxel_down_sample`,
        like graspnetAPI's ``voxel_sample_points``) and posed into the scene frame. With
        ``table_points`` and a table in the scene, the table slab (:func:`table_slab_points`)
        is added, posed by the table's pose: graspnetAPI's 1 m × 1 m × 5 cm slab for a
        half-space table, the table's own size for a box table.

        Parameters
        ----------
        scene : CollisionScene
            Posed meshes and optional table.
        voxel_size : float
            Voxel side of the object points, metres (graspnetAPI: 0.008); also the slab's grid.
        table_points : bool
            Add the table slab.
        sample_spacing : float, optional
            Mean distance between surface samples before voxelising; default ``voxel_size / 4``.
        rng : numpy.random.Generator or int
            Source of randomness for the surface samples.
        gripper, approach_sweep, empty_threshold, chunk_size
            As for the constructor.
        """
        if not isinstance(scene, CollisionScene):
            raise GeometryError(f"scene must be a CollisionScene, got {type(scene).__name__}")
        if not (math.isfinite(voxel_size) and voxel_size > 0):
            raise GeometryError(f"voxel_size must be positive, got {voxel_size!r}")
        spacing = voxel_size / 4.0 if sample_spacing is None else float(sample_spacing)
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        clouds = []
        for mesh in scene.meshes:
            local = voxel_down_sample(sample_surface_points(mesh, spacing, gen), voxel_size)
            clouds.append(transform_points(local, mesh.pose))
        if table_points and scene.table is not None:
            if scene.table.size is None:
                slab = table_slab_points(grid_size=voxel_size, pose=scene.table.pose)
            else:
                sx, sy, sz = scene.table.size
                slab = table_slab_points(
                    sx, sy, sz, offset=(-sx / 2.0, -sy / 2.0, -sz), grid_size=voxel_size, pose=scene.table.pose
                )
            clouds.append(slab)
        points = np.concatenate(clouds) if clouds else np.zeros((0, 3))
        return cls(
            points, gripper, approach_sweep=approach_sweep, empty_threshold=empty_threshold, chunk_size=chunk_size
        )

    def check(self, grasps: Grasps6D) -> CollisionResult:
        """Collision and emptiness of each grasp under graspnetAPI's point model.

        Parameters
        ----------
        grasps : Grasps6D
            n grasps in the frame of the points (metres); rotation, translation, width and depth
            are read.

        Returns
        -------
        CollisionResult
            (n,) ``collision`` and ``empty``.
        """
        grasps = _validated_grasps(grasps)
        n = len(grasps)
        if n == 0:
            return _no_grasps()
        collision = np.zeros(n, dtype=bool)
        inner = np.zeros(n, dtype=np.int64)
        if self._points.shape[0]:
            for start in range(0, n, self._chunk_size):
                stop = min(start + self._chunk_size, n)
                collision[start:stop], inner[start:stop] = self._check_chunk(grasps[start:stop])
        return CollisionResult(collision, inner < self._empty_threshold)

    def _check_chunk(self, grasps: Grasps6D) -> tuple[_BoolArray, npt.NDArray[np.int64]]:
        spec = self._gripper
        n = len(grasps)
        rotation, translation = grasps.rotation, grasps.translation
        width, depth = grasps.width, grasps.depth
        # bounds of every region in the gripper frame, written as graspnetAPI writes them
        half_height = spec.finger_height / 2.0
        inner_y = width / 2.0
        outer_y = width / 2.0 + spec.finger_thickness
        tree = self._tree
        if tree is None:  # exhaustive: every (grasp, point) pair, broadcast as (n, m)
            # p − t per component, each an (n, m) contiguous array (the same differences as below)
            px, py, pz = self._points_by_axis
            rx = px[None, :] - translation[:, 0, None]
            ry = py[None, :] - translation[:, 1, None]
            rz = pz[None, :] - translation[:, 2, None]

            def coordinate_all(axis: int) -> _FloatArray:
                col = rotation[:, :, axis]
                return (rx * col[:, 0, None] + ry * col[:, 1, None]) + rz * col[:, 2, None]  # as the pairs' sum

            z_all = coordinate_all(2)
            slab_all = (z_all > -half_height) & (z_all < half_height)
            hits_all, inside_all = self._regions(
                coordinate_all(0), coordinate_all(1), depth[:, None], inner_y[:, None], outer_y[:, None]
            )
            collided = np.asarray((hits_all & slab_all).any(axis=1), dtype=bool)
            return collided, (inside_all & slab_all).sum(axis=1).astype(np.int64)

        # candidate points: within the bounding sphere of the gripper's bounding box
        back = spec.palm_back - spec.approach_sweep if self._approach_sweep else spec.palm_back
        front = np.maximum(depth, -spec.finger_base)
        center_local = np.zeros((n, 3))
        center_local[:, 0] = (back + front) / 2.0
        radius = np.sqrt(((front - back) / 2.0) ** 2 + outer_y**2 + half_height**2)
        radius = radius * (1.0 + 1e-9) + 1e-12
        center = translation + np.einsum("nij,nj->ni", rotation, center_local)
        neighbours = tree.query_ball_point(center, radius, return_sorted=False)
        lengths = np.fromiter((len(a) for a in neighbours), dtype=np.int64, count=n)
        if lengths.sum() == 0:
            return np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64)
        total = int(lengths.sum())
        point_index = np.fromiter(itertools.chain.from_iterable(neighbours), dtype=np.int64, count=total)
        grasp_index = np.repeat(np.arange(n), lengths)

        # (p − t) @ R per (grasp, point) pair, one gripper axis at a time: z first, since every
        # region lies in the slab |z| < height/2 and most candidates do not
        rel = self._points[point_index] - translation[grasp_index]

        def coordinate(axis: int) -> _FloatArray:
            col = rotation[:, :, axis][grasp_index]
            return rel[:, 0] * col[:, 0] + rel[:, 1] * col[:, 1] + rel[:, 2] * col[:, 2]

        z = coordinate(2)
        slab = (z > -half_height) & (z < half_height)
        grasp_index, rel = grasp_index[slab], rel[slab]
        hits, inside = self._regions(
            coordinate(0), coordinate(1), depth[grasp_index], inner_y[grasp_index], outer_y[grasp_index]
        )
        collision = np.bincount(grasp_index[hits], minlength=n) > 0
        inner = np.bincount(grasp_index[inside], minlength=n)
        return collision, inner

    def _regions(
        self, x: _FloatArray, y: _FloatArray, d: _FloatArray, iy: _FloatArray, oy: _FloatArray
    ) -> tuple[_BoolArray, _BoolArray]:
        """Gripper-frame ``(x, y)`` of points already in the slab ``|z| < height/2`` (any shape,
        with depth, inner and outer half-widths broadcast to it) → (in a finger, the palm or the
        sweep; in the closing region)."""
        spec = self._gripper
        finger_back = -spec.finger_base
        palm_back = spec.palm_back
        along_fingers = (x > finger_back) & (x < d)
        left = along_fingers & (y > -oy) & (y < -iy)
        right = along_fingers & (y < oy) & (y > iy)
        across = (y > -oy) & (y < oy)
        palm = (x > palm_back) & (x < finger_back) & across
        hits = left | right | palm
        if self._approach_sweep:
            hits |= (x > palm_back - spec.approach_sweep) & (x < palm_back) & across
        inside = along_fingers & (y >= -iy) & (y <= iy)
        return hits, inside
