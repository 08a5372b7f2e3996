"""graspnetAPI's evaluation collision model: scene points against the gripper boxes."""

from __future__ import annotations

import math
from collections.abc import Sequence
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
        Grasps per block (see :meth:`check`); memory grows with ``chunk_size`` × the points
        near the block's grippers.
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
        chunk_size: int = 256,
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
        chunk_size: int = 256,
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

        Notes
        -----
        The grasps are sorted into blocks of ``chunk_size`` whose grippers lie close together
        (same 1 cm cell of the box centre, then similar closing directions). Each block asks the
        KD-tree once, for the ball around all its grippers, and keeps the points inside the box
        around all of them in the frame of the block's first gripper; every (grasp, point) pair of
        the block is then tested densely (a block with too many pairs is halved). The gripper-frame
        coordinates are computed with the same operations in the same order as pair by pair
        (``(p − t) · R[:, axis]``, one axis at a time), so a point exactly on a face gets the same
        verdict; the ball and the box are widened by 1e-9 relative to the coordinates' size (far
        beyond their rounding) plus 8× the rotations' orthonormality defect times the gripper's
        radius, so no point that lies in a region is lost.
        """
        grasps = _validated_grasps(grasps)
        n = len(grasps)
        if n == 0:
            return _no_grasps()
        collision = np.zeros(n, dtype=bool)
        inner = np.zeros(n, dtype=np.int64)
        if self._points.shape[0] == 0:
            pass
        elif self._tree is None:  # exhaustive
            for start in range(0, n, self._chunk_size):
                stop = min(start + self._chunk_size, n)
                collision[start:stop], inner[start:stop] = self._check_exhaustive(grasps[start:stop])
        else:
            frame = _GripperBoxes(grasps, self._gripper, self._approach_sweep)
            for block in frame.blocks(self._chunk_size):
                collision[block], inner[block] = self._check_block(grasps, frame, block)
        return CollisionResult(collision, inner < self._empty_threshold)

    def _check_block(
        self, grasps: Grasps6D, frame: _GripperBoxes, block: npt.NDArray[np.intp]
    ) -> tuple[_BoolArray, npt.NDArray[np.int64]]:
        """(b,) collision and closing-region counts of the grasps ``block`` (indices into grasps)."""
        spec = self._gripper
        b = block.size
        no_hits = np.zeros(b, dtype=bool), np.zeros(b, dtype=np.int64)
        tree = self._tree
        if tree is None:
            return no_hits
        # bounds of every region in the gripper frame, written as graspnetAPI writes them
        half_height = spec.finger_height / 2.0
        # candidate points: in the ball around every gripper of the block, then in the box
        # around all of them in the frame of the block's first gripper (both widened far beyond
        # rounding); blocks hold grippers of similar direction, so that box is tight
        center, radius = frame.center[block], frame.radius[block]
        rotation = grasps.rotation[block]
        middle = (center.min(axis=0) + center.max(axis=0)) / 2.0
        with np.errstate(over="ignore", invalid="ignore"):
            reach = float(np.sqrt(((center - middle) ** 2).sum(axis=1)).max() + radius.max())
            # rotations are orthonormal only to their tolerance (float32 rows: ~1e-7): a point in
            # a region lies within (1 + 4·defect) of the box a truly orthonormal frame would give
            defect = float(np.abs(np.matmul(rotation.transpose(0, 2, 1), rotation) - np.eye(3)).max())
            tolerance = 1e-9 * (1.0 + float(np.abs(middle).max()) + reach) + 8.0 * defect * float(radius.max())
        if not math.isfinite(reach + tolerance):
            candidates = self._points
        else:
            candidates = self._points[np.asarray(tree.query_ball_point(middle, reach + tolerance), dtype=np.intp)]
        axes = rotation[0]
        with np.errstate(over="ignore", invalid="ignore"):  # an overflowing box (inf − inf) crops nothing
            offset = (center - middle) @ axes
            half = np.einsum("nik,nk->ni", np.abs(np.matmul(axes.T[None], rotation)), frame.half_local[block])
            low = (offset - half).min(axis=0) - tolerance
            high = (offset + half).max(axis=0) + tolerance
        low, high = np.where(np.isnan(low), -np.inf, low), np.where(np.isnan(high), np.inf, high)
        local = (candidates - middle) @ axes
        candidates = candidates[np.all((local > low) & (local < high), axis=1)]
        if candidates.shape[0] == 0:
            return no_hits
        if b > 1 and b * candidates.shape[0] > _MAX_PAIRS:  # bound the dense arrays: halve the block
            first = self._check_block(grasps, frame, block[: b // 2])
            second = self._check_block(grasps, frame, block[b // 2 :])
            return np.concatenate([first[0], second[0]]), np.concatenate([first[1], second[1]])

        # (p − t) @ R for every pair of the block, one gripper axis at a time as pair by pair:
        # z first, since every region lies in the slab |z| < height/2 and most pairs do not
        translation = grasps.translation[block]
        rel0 = candidates[None, :, 0] - translation[:, 0, None]
        rel1 = candidates[None, :, 1] - translation[:, 1, None]
        rel2 = candidates[None, :, 2] - translation[:, 2, None]
        z = rel0 * rotation[:, 0, 2, None] + rel1 * rotation[:, 1, 2, None] + rel2 * rotation[:, 2, 2, None]
        grasp_index, point_index = np.nonzero((z > -half_height) & (z < half_height))
        if grasp_index.size == 0:
            return no_hits
        r0, r1, r2 = rel0[grasp_index, point_index], rel1[grasp_index, point_index], rel2[grasp_index, point_index]

        def coordinate(axis: int) -> _FloatArray:
            col = rotation[:, :, axis][grasp_index]
            return r0 * col[:, 0] + r1 * col[:, 1] + r2 * col[:, 2]

        x, y = coordinate(0), coordinate(1)
        d = grasps.depth[block][grasp_index]
        iy = (grasps.width[block] / 2.0)[grasp_index]
        oy = (grasps.width[block] / 2.0 + spec.finger_thickness)[grasp_index]
        hits, inside = self._regions(x, y, d, iy, oy)
        collision = np.bincount(grasp_index[hits], minlength=b) > 0
        inner = np.bincount(grasp_index[inside], minlength=b)
        return collision, inner

    def _check_exhaustive(self, grasps: Grasps6D) -> tuple[_BoolArray, npt.NDArray[np.int64]]:
        """(n,) collision and closing-region counts, every (grasp, point) pair broadcast as (n, m)."""
        spec = self._gripper
        rotation, translation = grasps.rotation, grasps.translation
        half_height = spec.finger_height / 2.0
        inner_y = grasps.width / 2.0
        outer_y = grasps.width / 2.0 + spec.finger_thickness
        # p − t per component, each an (n, m) contiguous array (the same differences as pair by pair)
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
            coordinate_all(0), coordinate_all(1), grasps.depth[:, None], inner_y[:, None], outer_y[:, None]
        )
        collided = np.asarray((hits_all & slab_all).any(axis=1), dtype=bool)
        return collided, (inside_all & slab_all).sum(axis=1).astype(np.int64)

    def count_groups(
        self, grasps: Grasps6D, groups: Sequence[tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]]
    ) -> tuple[_BoolArray, npt.NDArray[np.int64]]:
        """The exhaustive test for groups of grasps, each group against its own points: every
        (grasp, point) pair of ``grasp_index × point_index`` of each group, counted once.

        For the evaluator's objects (each grasp only with its own object's crop) in few passes:
        per group, one (g, c) broadcast of the gripper-frame z (the pairs outside the slab
        ``|z| < height/2`` lie in no region); then, for the slab pairs of all groups together (in
        lists of at most :data:`_MAX_GROUPED_PAIRS`), x, y, the region test and the counts. Every
        coordinate is the exhaustive path's expression, ``((p − t)₀ R₀ₐ + (p − t)₁ R₁ₐ) + (p − t)₂ R₂ₐ``
        elementwise per pair, so every pair gets the verdict :meth:`check` gives it (the same
        bits). Memory: the largest group's g × c pairs (≈ 40 bytes each), plus ≈ 40 bytes per
        listed slab pair.

        Parameters
        ----------
        grasps : Grasps6D
            n grasps, scene frame.
        groups : sequence of ((g,) int, (c,) int)
            Positions in ``grasps`` and in :attr:`points`; a grasp in several groups counts the
            pairs of each.

        Returns
        -------
        collision : (n,) bool
            Some point paired with the grasp lies in a finger or the palm (or the sweep).
        inner : (n,) int64
            Points paired with the grasp in the closing region (``empty``: ``inner < empty_threshold``).
        """
        grasps = _validated_grasps(grasps)
        n = len(grasps)
        collision = np.zeros(n, dtype=bool)
        inner = np.zeros(n, dtype=np.int64)
        half_height = self._gripper.finger_height / 2.0
        rotation, translation = grasps.rotation, grasps.translation
        px, py, pz = self._points_by_axis
        listed: list[tuple[npt.NDArray[np.intp], _FloatArray, _FloatArray, _FloatArray]] = []
        size = 0
        for number, (grasp_index, point_index) in enumerate(groups):
            if grasp_index.size and point_index.size:
                # p − t and z for every pair of the group, as _check_exhaustive computes them
                t = translation[grasp_index]
                rx = px[point_index][None, :] - t[:, 0, None]
                ry = py[point_index][None, :] - t[:, 1, None]
                rz = pz[point_index][None, :] - t[:, 2, None]
                col = rotation[grasp_index, :, 2]
                z = (rx * col[:, 0, None] + ry * col[:, 1, None]) + rz * col[:, 2, None]
                flat = np.flatnonzero((z > -half_height) & (z < half_height))
                pair_grasp = grasp_index[flat // point_index.size]
                listed.append((pair_grasp, rx.ravel()[flat], ry.ravel()[flat], rz.ravel()[flat]))
                size += flat.size
            if listed and (size > _MAX_GROUPED_PAIRS or number == len(groups) - 1):
                hit, count = self._count_slab_pairs(grasps, *(np.concatenate(a) for a in zip(*listed, strict=True)))
                collision |= hit
                inner += count
                listed, size = [], 0
        return collision, inner

    def _count_slab_pairs(
        self, grasps: Grasps6D, grasp_index: npt.NDArray[np.intp], rx: _FloatArray, ry: _FloatArray, rz: _FloatArray
    ) -> tuple[_BoolArray, npt.NDArray[np.int64]]:
        """(n,) collision and closing-region counts of pairs already in the slab, given ``p − t``."""

        def coordinate(axis: int) -> _FloatArray:
            c0, c1, c2 = (grasps.rotation[:, row, axis][grasp_index] for row in range(3))
            return (rx * c0 + ry * c1) + rz * c2  # as _check_exhaustive's sum

        width = grasps.width[grasp_index]
        inner_y = width / 2.0
        outer_y = width / 2.0 + self._gripper.finger_thickness
        hits, inside = self._regions(coordinate(0), coordinate(1), grasps.depth[grasp_index], inner_y, outer_y)
        n = len(grasps)
        return np.bincount(grasp_index[hits], minlength=n) > 0, np.bincount(grasp_index[inside], minlength=n)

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


class _GripperBoxes:
    """Each grasp's gripper box (every region: fingers, palm, closing region, and the sweep
    where tested): centre in the scene frame, half-extents in the gripper frame, bounding-sphere
    radius."""

    def __init__(self, grasps: Grasps6D, spec: GripperSpec, approach_sweep: bool) -> None:
        n = len(grasps)
        back = spec.palm_back - spec.approach_sweep if approach_sweep else spec.palm_back
        front = np.maximum(grasps.depth, -spec.finger_base)
        half_local = np.stack(
            [(front - back) / 2.0, grasps.width / 2.0 + spec.finger_thickness, np.full(n, spec.finger_height / 2.0)],
            axis=1,
        )
        center_local = np.zeros((n, 3))
        center_local[:, 0] = (back + front) / 2.0
        with np.errstate(over="ignore", invalid="ignore"):
            self.center = grasps.translation + np.einsum("nij,nj->ni", grasps.rotation, center_local)
            self.radius = np.sqrt((half_local**2).sum(axis=1))
        self.half_local = half_local
        self._closing = grasps.rotation[:, :2, 1]

    def blocks(self, size: int) -> list[npt.NDArray[np.intp]]:
        """Index blocks of ``size`` grasps whose grippers lie close together: sorted by the 1 cm
        cell of the box centre, then by the closing axis's direction in the scene's xy plane
        (eight sectors of the half turn)."""
        with np.errstate(over="ignore", invalid="ignore"):
            cell = np.nan_to_num(np.floor(self.center / _BLOCK_CELL), nan=0.0, posinf=0.0, neginf=0.0)
            angle = np.arctan2(self._closing[:, 1], self._closing[:, 0]) % np.pi
        sector = np.floor(angle / (np.pi / 8.0))
        order = np.lexsort((sector, cell[:, 2], cell[:, 1], cell[:, 0]))
        return [order[start : start + size] for start in range(0, order.size, size)]


#: Cell side (metres) by which grasps are sorted into blocks (changes no result, only speed).
_BLOCK_CELL = 0.01
#: Largest (grasp, point) pair count a block tests densely (8 bytes each per working array).
_MAX_PAIRS = 1 << 21
#: Most slab pairs :meth:`PointCollisionChecker.count_groups` lists before it tests them (≈40
#: bytes each; changes no result).
_MAX_GROUPED_PAIRS = 1 << 18
