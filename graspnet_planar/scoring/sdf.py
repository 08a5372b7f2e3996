"""Signed distance fields and graspnetAPI's (dex-net's) jaw-contact finder, vectorised.

GraspNet-1Billion scores a grasp's force closure with the dex-net code bundled in graspnetAPI
(``graspnetAPI/utils/dexnet``, read at version 1.2.11). This module reproduces the part that finds
where the jaws touch the object, on the object's ``textured.sdf`` grid, for whole batches of grasps
at once. :mod:`graspnet_planar.scoring.contacts` holds the force-closure test that follows.

What dex-net does (facts read from its code; our own words)
-----------------------------------------------------------
Grid (``meshpy/sdf.py: Sdf3D``, ``meshpy/sdf_file.py: SdfFile._read_3d``).
    The text file holds ``nx ny nz``, the origin ``ox oy oz`` (metres), the cell size ``res``
    (metres), then ``nx·ny·nz`` values, one per line, x fastest, then y, then z
    (``data[i, j, k]`` is value number ``i + nx·(j + ny·k)``). Values sit on grid *nodes*: node
    ``(i, j, k)`` is the object-frame point ``origin + res·(i, j, k)``; there is no half-cell offset
    and no centring (SDFGen puts the origin ``padding`` cells below the mesh's bounding box).
    Object → grid is ``g = (1/res)·x − (1/res)·origin`` (autolab_core ``SimilarityTransform``);
    grid → object is ``x = res·g + origin``. Both transforms cast their input to **float32**
    first (``transform_pt_obj_to_grid`` / ``transform_pt_grid_to_obj``); we do the same, so the
    numbers match dex-net's to float64 rounding. A scalar (the grasp width) is only scaled.

Value at a point (``Sdf3D._signed_distance``).
    *Inside* the grid (no coordinate < 0, none >= dims): clamp to ``[0, dims−1]``, then trilinear
    interpolation of the 8 nodes around ``floor(g)``, weights ``∏(1 − |node − g|)``; a node index
    equal to ``dims`` (reached only when ``g`` is clamped to ``dims−1``) counts as 0 with weight 0.
    *Outside*: dex-net takes the nearest (grid distance) of 1000 surface nodes drawn at random with
    replacement when the SDF is built (``np.random`` global state, so not reproducible) and returns
    the object-frame distance to it plus its value. We use **all** surface nodes (deterministic; the
    limit of dex-net's rule), nearest by grid distance, ties broken arbitrarily. With dex-net's
    padding of several cells, outside values never reach the surface band and do not change any
    contact; they only matter for SDFs padded by fewer than ~3 cells.

Surface band (``Sdf3D.surface_thresh_``, ``on_surface``).
    A point is "on the surface" iff ``|sdf| < res·√2/2``. Surface nodes are the grid nodes in the
    band.

Surface normal (``Sdf3D.surface_normal``, ``contacts.Contact3D._compute_normal``).
    Not ``np.gradient`` (dex-net computes the gradient grid but does not use it for normals). At a
    point in the band, dex-net evaluates the SDF at the point itself and at the 26 points at
    distance 1.5 grid cells in the directions ``(dx, dy, dz) ∈ {−1, 0, 1}³ \\ {0}``, normalised; it
    keeps those in the band, fits a plane (SVD of the centred points; the normal is the singular
    vector of the smallest singular value), and flips it if ``sdf(g + 0.01·n) < sdf(g)`` (grid
    units), so it points outward. ``Contact3D`` then flips it again if it points along the jaw's
    closing direction (``in_direction · n > 0``) and takes it to the object frame (float32 cast,
    no scaling): the normal faces the jaw (inward for a jaw leaving the object from inside). This
    plane fit is coarse: on a sphere 25 cells in radius it is off the radial direction by ~5°
    (median) and up to ~13°, because only a handful of the 27 stencil points fall in the band.
    We use the eigenvector of the smallest eigenvalue of the 3×3 scatter matrix (the same vector,
    to ~1e-15) and fall back to dex-net's exact SVD when fewer than 3 points are in the band or
    the plane is ill-defined.

Closing the jaws (``grasping/grasp.py: ParallelJawPtGrasp3D.close_fingers``, ``check_approach=False``
as graspnetAPI calls it).
    ``axis`` is normalised; the jaw endpoints are ``center ∓ (width/2)·axis``. Jaw 0 marches from
    ``center − (width/2)·axis`` along ``+axis``, jaw 1 from ``center + (width/2)·axis`` along
    ``−axis``, each over ``width/2`` (the minimum width is 0), i.e. from the endpoint to the
    centre. Samples: ``m = max(int(2·(width/res)/2), 3)`` points at
    ``np.linspace(0, width/2, m)`` along the line (``create_line_of_action``), object frame, then
    taken to grid coordinates.

First contact (``ParallelJawPtGrasp3D.find_contact``, ``Sdf3D.find_zero_crossing_quadratic``).
    Walk the samples in order; at the first sample ``k`` in the band try a contact:
    the zero crossing of the quadratic through three samples, ``(k, k+1, k+2)`` if ``k`` is the
    first sample, ``(k−2, k−1, k)`` if it is the last, else ``(k−1, k, k+1)``. Except at the last
    sample, the try fails if the next sample has a smaller ``|sdf|`` (the surface is still ahead).
    The quadratic: with ``v = (x2 − x1)/|x2 − x1|`` and ``t`` measured along ``v`` from ``x1``
    (using the first nonzero component of ``v``), solve ``w0·t² + w1·t + w2 = y`` at ``t = 0, t2,
    t3``; take the last real root of ``np.roots(w)`` in ``[0, 10]``; fail if ``|w0| < 1e-10`` (so
    an exactly linear SDF gives no contact); without a root use the vertex ``−w1/(2·w0)``; fail
    unless ``−1 <= t <= 1``; the crossing is ``x1 + t·v`` (grid units). A failed try moves on to
    the next sample in the band. The contact point is that crossing in the object frame; the try
    also fails if the point, taken back to the grid, is no longer in the band (no normal). A grasp
    has contacts iff both jaws found one.

We evaluate the quadratic in closed form (identical to LAPACK's solve up to rounding). ``np.roots``
returns the larger-magnitude root first (LAPACK's 2×2 standardisation, checked on 2e5 random
quadratics), so with two roots in ``[0, 10]`` dex-net keeps the smaller one; where rounding inside
LAPACK decides (a near-double root, or ``w2 == 0``, which ``np.roots`` strips) we call
``np.linalg.solve`` / ``np.roots`` exactly as dex-net does. Degenerate grasps where dex-net would
crash (zero width, or samples that coincide after the float32 cast) simply find no contact here.

Several objects at once (:class:`StackedSdfContactFinder`).
    The evaluator closes a few grasps on each of a view's objects; one march per object would be
    mostly numpy call overhead. The stacked finder marches the rays of all objects together: each
    step reads its grid's parameters (cell size, origin, node-table offset and strides, grid and
    band boxes, surface threshold) per ray from a table with one row per SDF (:class:`_Grids`),
    the node pairs of all SDFs sit in one flat table, and the outside-the-grid values go through
    each SDF's own KD-tree. Every operation is elementwise (or, for the normals' scatter, einsum's
    own per-row loops), so a grasp gets the same bits as on its own finder; ``SdfContactFinder``
    is the one-SDF case of the same code.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.arrays import readonly
from graspnet_planar.cache import ArrayCache
from graspnet_planar.errors import GeometryError, GraspArrayError, NonFiniteError, SourceDataError
from graspnet_planar.scoring.contacts import JawContacts

__all__ = [
    "DEFAULT_SDF_CELLS",
    "DEFAULT_SDF_PADDING",
    "SdfContactFinder",
    "SignedDistanceField",
    "StackedSdfContactFinder",
]

#: Cells along the longest side of a mesh's bounding box in :meth:`SignedDistanceField.from_mesh`
#: (dex-net's ``sdf_dim``; we could not find GraspNet's own setting and use dex-net's default).
DEFAULT_SDF_CELLS = 100
#: Cells of padding around the bounding box in :meth:`SignedDistanceField.from_mesh`
#: (dex-net's ``sdf_padding``).
DEFAULT_SDF_PADDING = 5

# dex-net's constants (grid units unless said otherwise).
_SURFACE_FACTOR = math.sqrt(2.0) / 2.0  # surface band half-width, in cells
_SAMPLES_PER_CELL = 2  # Grasp.samples_per_grid
_MIN_SAMPLES = 3  # create_line_of_action: at least 3 samples
_MIN_CURVATURE = 1e-10  # |w0| below this: no zero crossing
_ROOT_RANGE = 10.0  # roots accepted in [0, 10]
_MAX_CROSSING_T = 1.0  # find_zero_crossing_quadratic's eps
_NORMAL_RADIUS = 1.5  # Sdf3D.surface_normal's delta
_OUTWARD_PROBE = 0.01  # step of the outward check, cells
_BATCH = 8192  # points interpolated together (keeps the temporaries in cache)


def _stencil_offsets() -> npt.NDArray[np.float64]:
    """(27, 3) offsets of dex-net's normal stencil, in the order its three nested loops visit them."""
    steps = (-_NORMAL_RADIUS, -_NORMAL_RADIUS + _NORMAL_RADIUS, -_NORMAL_RADIUS + 2 * _NORMAL_RADIUS)
    out = []
    for dx in steps:
        for dy in steps:
            for dz in steps:
                d = np.array([dx, dy, dz])
                if dx != 0 or dy != 0 or dz != 0:
                    d = _NORMAL_RADIUS * d / np.linalg.norm(d)
                out.append(d)
    return np.array(out)


_STENCIL = _stencil_offsets()
_STENCIL_OUTER = (_STENCIL[:, :, None] * _STENCIL[:, None, :]).reshape(27, 9)
# corner (dx, dy, dz) in the order dex-net sums the 8 interpolants
_CORNERS = ((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1), (1, 1, 1))


def _in_box(g: npt.NDArray[np.float64], lo: Any, hi: Any, *, closed_low: bool) -> npt.NDArray[np.bool_]:
    """Rows of (n, 3) ``g`` with ``lo <= g < hi`` (``lo < g`` if not ``closed_low``), per coordinate.

    ``lo`` and ``hi`` are (3,) or hold one row per point, (n, 3) (or one row that broadcasts, (1, 3)).
    """
    x, y, z = g[:, 0], g[:, 1], g[:, 2]
    if closed_low:
        inside = (x >= lo[..., 0]) & (y >= lo[..., 1]) & (z >= lo[..., 2])
    else:
        inside = (x > lo[..., 0]) & (y > lo[..., 1]) & (z > lo[..., 2])
    inside &= (x < hi[..., 0]) & (y < hi[..., 1]) & (z < hi[..., 2])
    return inside


_ZERO3 = np.zeros(3)


def _f32(a: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Round through float32, as autolab_core's point clouds do."""
    return a.astype(np.float32).astype(np.float64)


def _norm3(v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])


@dataclass(frozen=True, eq=False)
class SignedDistanceField:
    """A signed distance grid of one object (dex-net's ``Sdf3D``), read-only.

    Attributes
    ----------
    values : (nx, ny, nz) float64
        Signed distance at the grid nodes, metres; negative inside the object.
        ``values[i, j, k]`` belongs to the object-frame point ``origin + resolution·(i, j, k)``.
    origin : (3,) float64
        Object-frame position of node ``(0, 0, 0)``, metres.
    resolution : float
        Node spacing (cell size), metres.

    Notes
    -----
    Conversions between object and grid coordinates round through float32 exactly as dex-net's do
    (see the module docstring). At least one node must lie in the surface band
    ``|value| < resolution·√2/2``.
    """

    values: npt.NDArray[np.float64]
    origin: npt.NDArray[np.float64]
    resolution: float
    _cache: dict[str, Any] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        values = np.array(self.values, dtype=np.float64, copy=True, order="C")
        origin = np.array(self.origin, dtype=np.float64, copy=True).reshape(-1)
        resolution = float(self.resolution)
        if values.ndim != 3 or min(values.shape) < 2:
            raise GeometryError(f"SDF values must have shape (nx, ny, nz) with every n >= 2, got {values.shape}")
        if origin.shape != (3,):
            raise GeometryError(f"SDF origin must have shape (3,), got {origin.shape}")
        if not (math.isfinite(resolution) and resolution > 0):
            raise GeometryError(f"SDF resolution must be a positive finite number, got {resolution!r}")
        if not np.all(np.isfinite(origin)):
            raise NonFiniteError(f"SDF origin holds NaN or infinity: {origin.tolist()}")
        if not (math.isfinite(values.min()) and math.isfinite(values.max())):  # NaN propagates through both
            bad = np.argwhere(~np.isfinite(values))
            raise NonFiniteError(
                f"SDF values hold {bad.shape[0]} NaN or infinite entries (first at node {bad[0].tolist()})"
            )
        threshold = resolution * _SURFACE_FACTOR
        if not (np.abs(values) < threshold).any():
            raise GeometryError(
                f"SDF has no node in the surface band |value| < {threshold:.6g} m "
                f"(values range {values.min():.6g} .. {values.max():.6g} m)"
            )
        object.__setattr__(self, "values", readonly(values))
        object.__setattr__(self, "origin", readonly(origin))
        object.__setattr__(self, "resolution", resolution)
        object.__setattr__(self, "_cache", {})

    def __getstate__(self) -> dict[str, Any]:
        # pickles (e.g. for a process pool) carry the grid only; derived tables are rebuilt lazily
        state = dict(self.__dict__)
        state["_cache"] = {}
        return state

    # ------------------------------------------------------------------ basic properties
    @property
    def dims(self) -> tuple[int, int, int]:
        """Grid size ``(nx, ny, nz)``."""
        nx, ny, nz = self.values.shape
        return int(nx), int(ny), int(nz)

    @property
    def nbytes(self) -> int:
        """Bytes held: the grid and the lookup tables built so far (they roughly triple it)."""
        derived = sum(v.nbytes for v in self._cache.values() if isinstance(v, np.ndarray))
        return int(self.values.nbytes + derived)

    @property
    def surface_threshold(self) -> float:
        """Half-width of the surface band, metres: ``resolution·√2/2`` (dex-net's ``surface_thresh_``)."""
        return self.resolution * _SURFACE_FACTOR

    def _get(self, key: str) -> Any:
        cache = self._cache
        if key not in cache:
            cache.update(self._derived())
        return cache[key]

    def _derived(self) -> dict[str, Any]:
        nx, ny, nz = self.dims
        padded = np.zeros((nx + 1, ny + 1, nz + 1))
        padded[:nx, :ny, :nz] = self.values
        threshold = self.surface_threshold
        surface = np.argwhere(np.abs(self.values) < threshold)  # C order, as np.where
        # cells whose 8 corners (with dex-net's zero beyond the last node) can interpolate into the band
        # min / max over each cell's 2×2×2 corners, one axis at a time (the same values as 8-way)
        lo = np.minimum(padded[:-1], padded[1:])
        lo = np.minimum(lo[:, :-1], lo[:, 1:])
        lo = np.minimum(lo[:, :, :-1], lo[:, :, 1:])
        hi = np.maximum(padded[:-1], padded[1:])
        hi = np.maximum(hi[:, :-1], hi[:, 1:])
        hi = np.maximum(hi[:, :, :-1], hi[:, :, 1:])
        active_mask = (lo < threshold) & (hi > -threshold)
        axes_any = [np.flatnonzero(active_mask.any(axis=tuple(a for a in range(3) if a != i))) for i in range(3)]
        box_lo = np.array([a[0] for a in axes_any], dtype=np.float64)
        box_hi = np.array([a[-1] for a in axes_any], dtype=np.float64) + 1.0
        # outside the grid: value >= res·(grid distance to the surface-node box) + min surface value
        surface_min = float(self.values[tuple(surface.T)].min())
        reach = max(0.0, (threshold - surface_min) / self.resolution) + 1e-3
        s_lo = surface.min(axis=0) - reach
        s_hi = surface.max(axis=0) + reach
        inv_res = 1.0 / self.resolution
        # node values in z-pairs (value at k, value at k+1) as one complex number: 4 gathers per point
        pairs = np.empty((nx + 1, ny + 1, nz, 2))
        pairs[..., 0] = padded[:, :, :-1]
        pairs[..., 1] = padded[:, :, 1:]
        return {
            "pairs": pairs.view(np.complex128).reshape(-1),
            "strides": ((ny + 1) * nz, nz),
            "dims_f": np.array([nx, ny, nz], dtype=np.float64),
            "last_f": np.array([nx - 1, ny - 1, nz - 1], dtype=np.float64),
            "surface": surface,
            "surface_min": surface_min,
            "surface_lo": s_lo,
            "surface_hi": s_hi,
            # grid box outside of which no point can be in the surface band (with a small margin)
            "band_lo": np.minimum(box_lo, s_lo) - 1e-3,
            "band_hi": np.maximum(box_hi, s_hi) + 1e-3,
            "inv_res": inv_res,
            "grid_shift": -inv_res * self.origin,
            "tree": None,
        }

    # ------------------------------------------------------------------ construction and files
    @classmethod
    def read(cls, path: str | os.PathLike[str], *, cache: ArrayCache | None = None) -> SignedDistanceField:
        """Read a dex-net / SDFGen ``.sdf`` text file (GraspNet's ``textured.sdf``).

        Parameters
        ----------
        path : str or path-like
            The file: ``nx ny nz``, ``ox oy oz``, ``resolution``, then ``nx·ny·nz`` values, x fastest.
        cache : ArrayCache, optional
            Keep the parsed grid there and read it back on the next call while the file is
            unchanged (:mod:`graspnet_planar.cache`); the same numbers as parsing the text.

        Raises
        ------
        SourceDataError
            Naming the file and what is wrong: a bad header, a wrong value count, a value that is
            not a number or not finite, or a grid without a surface node.
        """
        return _sdf_read(path, cache)

    def write(self, path: str | os.PathLike[str]) -> None:
        """Write the ``.sdf`` text format; :meth:`read` gives back exactly the same numbers.

        Values are written one per line in the shortest form that reads back to the same float64.
        """
        _sdf_write(self, path)

    @classmethod
    def from_mesh(
        cls,
        vertices: npt.ArrayLike,
        faces: npt.ArrayLike,
        *,
        resolution: float | None = None,
        padding: int = DEFAULT_SDF_PADDING,
        require_watertight: bool = True,
    ) -> SignedDistanceField:
        """Signed distance grid of a closed triangle mesh (open3d ray casting).

        Parameters
        ----------
        vertices : (v, 3) float
            Object frame, metres.
        faces : (f, 3) int
            Triangles.
        resolution : float, optional
            Cell size, metres. Default: the longest side of the bounding box / 100 (dex-net's
            ``sdf_dim = 100``).
        padding : int
            Whole cells of grid beyond the bounding box on every side (default 5, dex-net's
            ``sdf_padding``; at least 3 so outside-the-grid values never touch a contact).
        require_watertight : bool
            Refuse meshes with edges not shared by exactly two faces (the sign is then undefined).

        Returns
        -------
        SignedDistanceField
            Nodes at ``origin + resolution·(i, j, k)`` with ``origin = bbox_min − padding·resolution``
            and at least ``padding`` cells beyond ``bbox_max`` too (SDFGen floors the node count and
            can leave fewer on the upper side; we round up). Values are open3d's float32 signed
            distances (negative inside; sign by a 3-ray parity vote), stored as float64.

        Raises
        ------
        GeometryError
            On a malformed or open mesh, or a grid that would be too large.
        """
        return _sdf_from_mesh(vertices, faces, resolution, padding, require_watertight)

    # ------------------------------------------------------------------ frames
    def grid_from_object(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Object-frame points → grid coordinates, as dex-net's ``transform_pt_obj_to_grid``.

        Parameters
        ----------
        points : (n, 3) float
            Object frame, metres.

        Returns
        -------
        (n, 3) float64
            Grid coordinates (cells; node ``(i, j, k)`` at integer coordinates), computed from the
            float32-rounded points.
        """
        p = _as_points(points, "points")
        return self._to_grid(p)

    def object_from_grid(self, grid_points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Grid coordinates → object-frame points, as dex-net's ``transform_pt_grid_to_obj``.

        Parameters
        ----------
        grid_points : (n, 3) float
            Grid coordinates, cells.

        Returns
        -------
        (n, 3) float64
            Object frame, metres, computed from the float32-rounded grid coordinates.
        """
        g = _as_points(grid_points, "grid_points")
        return self._to_object(g)

    def _to_grid(self, p: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        return _object_to_grid(self._solo(), p, None)

    def _to_object(self, g: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        return _grid_to_object(self._solo(), g, None)

    def _solo(self) -> _Grids:
        """This SDF's lookup tables as a one-SDF :class:`_Grids` (the one-object case of every step)."""
        grids = self._cache.get("grids")
        if grids is None:
            grids = _Grids.of((self,))
            self._cache["grids"] = grids
        return grids

    # ------------------------------------------------------------------ values
    def signed_distance(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Signed distance at object-frame points, as dex-net's ``Sdf3D.__getitem__``.

        Parameters
        ----------
        points : (n, 3) float
            Object frame, metres.

        Returns
        -------
        (n,) float64
            Metres, negative inside. Trilinear inside the grid; outside it, the distance to the
            nearest surface node plus that node's value (see the module docstring).
        """
        p = _as_points(points, "points")
        return self._values_at_grid(self._to_grid(p), exact_outside=True)

    def _values_at_grid(self, g: npt.NDArray[np.float64], *, exact_outside: bool) -> npt.NDArray[np.float64]:
        """SDF at grid points (n, 3) → (n,); see :func:`_grid_values`."""
        return _grid_values(self._solo(), g, None, exact_outside=exact_outside)

    def _outside_values(self, g: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """dex-net's outside-the-grid value with all surface nodes; (n, 3) → (n,)."""
        surface = self._get("surface")
        cache = self._cache
        if cache.get("tree") is None:
            from graspnet_planar.kdtree import ckdtree

            cache["tree"] = ckdtree()(surface.astype(np.float64))
        _, nearest = cache["tree"].query(g, k=1)
        node = surface[nearest]
        gap = self._to_object(node.astype(np.float64)) - self._to_object(g)
        return _norm3(gap) + self.values[node[:, 0], node[:, 1], node[:, 2]]

    # ------------------------------------------------------------------ normals
    def surface_normals(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Outward surface normals at object-frame points, as dex-net's ``Sdf3D.surface_normal``.

        Parameters
        ----------
        points : (n, 3) float
            Object frame, metres.

        Returns
        -------
        (n, 3) float64
            Outward normals (``sdf`` grows along them), object frame, unit to float32 precision;
            NaN rows where the point is not in the surface band.
        """
        p = _as_points(points, "points")
        g = self._to_grid(p)
        center = self._values_at_grid(g, exact_outside=True)
        normals = np.full((p.shape[0], 3), np.nan)
        on = np.abs(center) < self.surface_threshold
        if on.any():
            normals[on] = _f32(_grid_normals(self._solo(), g[on], center[on], None))
        return normals


# ---------------------------------------------------------------------- several SDFs side by side
@dataclass(frozen=True, eq=False)
class _Grids:
    """The lookup tables of k SDFs side by side: row s of each field belongs to ``sdfs[s]``.

    Every step below (frames, interpolation, outside values, normals) reads its parameters per point
    from these rows, so points of several objects go through one set of numpy calls. The operations
    are elementwise, and an elementwise operation gives the same bits whether a parameter is a
    scalar or a per-row array holding that scalar: a point gets the same numbers as on its own SDF.
    The node pairs of all SDFs are one flat table (SDF s from ``offset[s]``).
    """

    sdfs: tuple[SignedDistanceField, ...]
    inv_res: npt.NDArray[np.float64]  # (k,)
    grid_shift: npt.NDArray[np.float64]  # (k, 3)
    resolution: npt.NDArray[np.float64]  # (k,)
    origin: npt.NDArray[np.float64]  # (k, 3)
    dims_f: npt.NDArray[np.float64]  # (k, 3)
    last_f: npt.NDArray[np.float64]  # (k, 3)
    stride_x: npt.NDArray[np.intp]  # (k,)
    stride_y: npt.NDArray[np.intp]  # (k,)
    offset: npt.NDArray[np.intp]  # (k,)
    pairs: npt.NDArray[np.complex128]  # (sum of the SDFs' pair counts,)
    band_lo: npt.NDArray[np.float64]  # (k, 3)
    band_hi: npt.NDArray[np.float64]  # (k, 3)
    surface_lo: npt.NDArray[np.float64]  # (k, 3)
    surface_hi: npt.NDArray[np.float64]  # (k, 3)
    threshold: npt.NDArray[np.float64]  # (k,)

    @classmethod
    def of(cls, sdfs: tuple[SignedDistanceField, ...]) -> _Grids:
        """The table of distinct SDFs. With several, their node pairs are copied into one table and
        each SDF's own pairs become a view of its part (one copy in memory, not two)."""
        tables = [sdf._get("pairs") for sdf in sdfs]
        sizes = [t.size for t in tables]
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp)
        if len(sdfs) == 1:
            pairs = tables[0]
        else:
            pairs = np.concatenate(tables)
            for sdf, start, size in zip(sdfs, offsets.tolist(), sizes, strict=True):
                sdf._cache["pairs"] = pairs[start : start + size]
                sdf._cache.pop("grids", None)  # its one-SDF table held the old pairs

        def rows(key: str) -> npt.NDArray[Any]:
            return np.array([sdf._get(key) for sdf in sdfs], dtype=np.float64)

        strides = np.array([sdf._get("strides") for sdf in sdfs], dtype=np.intp).reshape(len(sdfs), 2)
        return cls(
            sdfs=sdfs,
            inv_res=rows("inv_res"),
            grid_shift=rows("grid_shift"),
            resolution=np.array([sdf.resolution for sdf in sdfs], dtype=np.float64),
            origin=np.array([sdf.origin for sdf in sdfs], dtype=np.float64),
            dims_f=rows("dims_f"),
            last_f=rows("last_f"),
            stride_x=np.ascontiguousarray(strides[:, 0]),
            stride_y=np.ascontiguousarray(strides[:, 1]),
            offset=offsets,
            pairs=pairs,
            band_lo=rows("band_lo"),
            band_hi=rows("band_hi"),
            surface_lo=rows("surface_lo"),
            surface_hi=rows("surface_hi"),
            threshold=np.array([sdf.surface_threshold for sdf in sdfs], dtype=np.float64),
        )


def _per(table: npt.NDArray[Any], slot: npt.NDArray[np.intp] | None) -> npt.NDArray[Any]:
    """Each point's row of a per-SDF table (``table[slot]``); the one row itself for one SDF."""
    return table if slot is None else table[slot]


def _sub(slot: npt.NDArray[np.intp] | None, index: Any) -> npt.NDArray[np.intp] | None:
    """The slots of a subset of the points."""
    return None if slot is None else slot[index]


def _repeat(slot: npt.NDArray[np.intp] | None, times: int) -> npt.NDArray[np.intp] | None:
    """The slots of ``times`` consecutive points made from each point."""
    return None if slot is None else np.repeat(slot, times)


def _object_to_grid(
    grids: _Grids, p: npt.NDArray[np.float64], slot: npt.NDArray[np.intp] | None
) -> npt.NDArray[np.float64]:
    """dex-net's ``transform_pt_obj_to_grid``: ``(1/res)·f32(p) − (1/res)·origin``; (n, 3) → (n, 3)."""
    return _per(grids.inv_res, slot)[:, None] * _f32(p) + _per(grids.grid_shift, slot)


def _grid_to_object(
    grids: _Grids, g: npt.NDArray[np.float64], slot: npt.NDArray[np.intp] | None
) -> npt.NDArray[np.float64]:
    """dex-net's ``transform_pt_grid_to_obj``: ``res·f32(g) + origin``; (n, 3) → (n, 3)."""
    return _per(grids.resolution, slot)[:, None] * _f32(g) + _per(grids.origin, slot)


def _grid_values(
    grids: _Grids, g: npt.NDArray[np.float64], slot: npt.NDArray[np.intp] | None, *, exact_outside: bool
) -> npt.NDArray[np.float64]:
    """SDF at grid points (n, 3) → (n,). With ``exact_outside=False``, outside points that
    provably lie off the surface band get ``+inf`` instead of their (costly) exact value."""
    n = g.shape[0]
    inside = _in_box(g, _ZERO3, _per(grids.dims_f, slot), closed_low=True)
    if inside.all():
        return _trilinear(grids, g, slot)
    out = np.empty(n)
    idx_in = np.flatnonzero(inside)
    if idx_in.size:
        out[idx_in] = _trilinear(grids, g[idx_in], _sub(slot, idx_in))
    idx_out = np.flatnonzero(~inside)
    if not exact_outside:
        slot_out = _sub(slot, idx_out)
        near = _in_box(g[idx_out], _per(grids.surface_lo, slot_out), _per(grids.surface_hi, slot_out),
                       closed_low=False)  # fmt: skip
        out[idx_out[~near]] = np.inf
        idx_out = idx_out[near]
    if idx_out.size:
        out[idx_out] = _outside_values(grids, g[idx_out], _sub(slot, idx_out))
    return out


def _trilinear(
    grids: _Grids, g: npt.NDArray[np.float64], slot: npt.NDArray[np.intp] | None
) -> npt.NDArray[np.float64]:
    """dex-net's interpolation at grid points known to be inside their grid; (n, 3) → (n,)."""
    n = g.shape[0]
    if n <= _BATCH:
        return _trilinear_batch(grids, g, slot)
    out = np.empty(n)
    for lo in range(0, n, _BATCH):
        out[lo : lo + _BATCH] = _trilinear_batch(grids, g[lo : lo + _BATCH], _sub(slot, slice(lo, lo + _BATCH)))
    return out


def _trilinear_batch(
    grids: _Grids, g: npt.NDArray[np.float64], slot: npt.NDArray[np.intp] | None
) -> npt.NDArray[np.float64]:
    # inside the grid g >= 0 already; only the upper clamp of Sdf3D._signed_distance acts
    c = np.minimum(g, _per(grids.last_f, slot))
    base_f = np.floor(c)
    w_lo = 1.0 - (c - base_f)  # 1 − |node − g| for the lower node, as dex-net forms it
    w_hi = 1.0 - ((base_f + 1.0) - c)  # ... and for the upper node
    base = base_f.astype(np.intp)
    sx, sy = _per(grids.stride_x, slot), _per(grids.stride_y, slot)
    pairs = grids.pairs
    index = base[:, 0] * sx + base[:, 1] * sy + base[:, 2] + _per(grids.offset, slot)
    q00 = pairs.take(index)
    q10 = pairs.take(index + sx)
    q01 = pairs.take(index + sy)
    q11 = pairs.take(index + (sx + sy))
    wx0, wy0, wz0 = w_lo[:, 0], w_lo[:, 1], w_lo[:, 2]
    wx1, wy1, wz1 = w_hi[:, 0], w_hi[:, 1], w_hi[:, 2]
    w00 = wx0 * wy0
    w10 = wx1 * wy0
    w01 = wx0 * wy1
    w11 = wx1 * wy1
    # the 8 terms summed in dex-net's corner order (see _CORNERS)
    total = (w00 * wz0) * q00.real
    total += (w10 * wz0) * q10.real
    total += (w01 * wz0) * q01.real
    total += (w00 * wz1) * q00.imag
    total += (w11 * wz0) * q11.real
    total += (w01 * wz1) * q01.imag
    total += (w10 * wz1) * q10.imag
    total += (w11 * wz1) * q11.imag
    return total


def _outside_values(
    grids: _Grids, g: npt.NDArray[np.float64], slot: npt.NDArray[np.intp] | None
) -> npt.NDArray[np.float64]:
    """Outside-the-grid values (rare), each SDF's points through that SDF's own KD-tree."""
    if slot is None:
        return grids.sdfs[0]._outside_values(g)
    out = np.empty(g.shape[0])
    for s in np.unique(slot).tolist():
        rows = np.flatnonzero(slot == s)
        out[rows] = grids.sdfs[s]._outside_values(g[rows])
    return out


def _grid_normals(
    grids: _Grids, g: npt.NDArray[np.float64], center: npt.NDArray[np.float64], slot: npt.NDArray[np.intp] | None
) -> npt.NDArray[np.float64]:
    """Plane-fit normals at grid points in the band, made outward; (n, 3) → (n, 3) grid frame."""
    n = g.shape[0]
    if n == 0:
        return np.zeros((0, 3))
    pts = g[:, None, :] + _STENCIL[None, :, :]  # (n, 27, 3)
    vals = _grid_values(grids, pts.reshape(-1, 3), _repeat(slot, 27), exact_outside=True).reshape(n, 27)
    keep = np.abs(vals) < _per(grids.threshold, slot)[:, None]
    count = keep.sum(axis=1)
    # scatter of the kept points about their mean, from the stencil offsets (translation-free)
    weight = keep.astype(np.float64)
    # (einsum's own loops, not BLAS: a row's result does not depend on how many rows come together,
    # so points of several objects, or of several calls, get the same bits)
    first = np.einsum("nk,kd->nd", weight, _STENCIL)
    second = np.einsum("nk,kd->nd", weight, _STENCIL_OUTER).reshape(n, 3, 3)
    scatter = second - first[:, :, None] * first[:, None, :] / count[:, None, None]
    eigval, eigvec = np.linalg.eigh(scatter)
    normal = eigvec[:, :, 0].copy()
    # dex-net's exact SVD where the plane is not well defined
    top = np.maximum(eigval[:, 2], 1e-300)
    exact = (count < 3) | ((eigval[:, 1] - eigval[:, 0]) <= 1e-6 * top)
    for i in np.flatnonzero(exact):
        normal[i] = _exact_plane_normal(pts[i][keep[i]], vals[i][keep[i]])
    probe = _grid_values(grids, g + normal * _OUTWARD_PROBE, slot, exact_outside=True)
    flip = probe < center
    normal[flip] = -normal[flip]
    return normal


def _exact_plane_normal(points: npt.NDArray[np.float64], values: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """dex-net's plane fit for one point: sort by value, centre, SVD, last left singular vector."""
    order = sorted(range(len(values)), key=lambda i: values[i])
    x = points[order]
    centred = x - np.mean(x, axis=0)
    u, _, _ = np.linalg.svd(centred.T)
    return np.asarray(u[:, 2], dtype=np.float64)


def _exact_zero_crossing(
    x1: npt.NDArray[np.float64],
    y1: float,
    x2: npt.NDArray[np.float64],
    y2: float,
    x3: npt.NDArray[np.float64],
    y3: float,
) -> tuple[bool, float, npt.NDArray[np.float64]]:
    """dex-net's quadratic zero crossing for one triple, with the same numpy calls.

    Returns ``(ok, t, v)``: whether a crossing exists, its parameter and the unit line direction.
    """
    d = x2 - x1
    length = np.linalg.norm(d)
    if not length > 0:
        return False, 0.0, d
    v = d / length
    nz = np.flatnonzero(v != 0)
    t2 = float(((x2 - x1)[nz] / v[nz])[0])
    t3 = float(((x3 - x1)[nz] / v[nz])[0])
    design = np.array([[0.0, 0.0, 1.0], [t2**2, t2, 1.0], [t3**2, t3, 1.0]])
    try:
        w = np.linalg.solve(design, np.array([y1, y2, y3]))
    except np.linalg.LinAlgError:
        return False, 0.0, v
    if not np.all(np.isfinite(w)):
        return False, 0.0, v
    roots = np.roots(w)
    t_zc = None
    for r in roots:
        if not np.iscomplex(r) and 0 <= np.real(r) <= _ROOT_RANGE:
            t_zc = float(np.real(r))
    if abs(w[0]) < _MIN_CURVATURE:
        return False, 0.0, v
    if t_zc is None:
        t_zc = float(-w[1] / (2 * w[0]))
    if t_zc < -_MAX_CROSSING_T or t_zc > _MAX_CROSSING_T:
        return False, 0.0, v
    return True, t_zc, v


def _zero_crossings(
    x1: npt.NDArray[np.float64],
    y1: npt.NDArray[np.float64],
    x2: npt.NDArray[np.float64],
    y2: npt.NDArray[np.float64],
    x3: npt.NDArray[np.float64],
    y3: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64]]:
    """Vectorised dex-net quadratic zero crossing for triples (c, 3)/(c,) → (ok (c,), point (c, 3))."""
    c = x1.shape[0]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        d = x2 - x1
        length = _norm3(d)
        v = d / length[:, None]
        nonzero = v != 0
        first = np.argmax(nonzero, axis=1)
        rows = np.arange(c)
        v_first = v[rows, first]
        t2 = d[rows, first] / v_first
        t3 = (x3 - x1)[rows, first] / v_first
        # w0 t² + w1 t + w2 through (0, y1), (t2, y2), (t3, y3)
        w2 = y1
        r2 = (y2 - y1) / t2
        r3 = (y3 - y1) / t3
        w0 = (r3 - r2) / (t3 - t2)
        w1 = r2 - w0 * t2
        disc = w1 * w1 - 4.0 * w0 * w2
        real = disc >= 0
        sq = np.sqrt(np.where(real, disc, 0.0))
        q = -0.5 * (w1 + np.where(w1 >= 0, sq, -sq))
        # np.roots lists the larger-magnitude root first (LAPACK's 2×2 Schur step) and dex-net
        # keeps the last one in range, so with both in range it is the smaller-magnitude one
        root_big = q / w0
        root_small = w2 / q
        in_big = real & (root_big >= 0) & (root_big <= _ROOT_RANGE)
        in_small = real & (root_small >= 0) & (root_small <= _ROOT_RANGE)
        t = np.where(in_small, root_small, np.where(in_big, root_big, -w1 / (2.0 * w0)))
        ok = (
            (length > 0)
            & np.isfinite(t2)
            & np.isfinite(t3)
            & (t2 != t3)
            & (t2 != 0)
            & (t3 != 0)
            & ~(np.abs(w0) < _MIN_CURVATURE)
            & np.isfinite(w0)
            & ~(t < -_MAX_CROSSING_T)
            & ~(t > _MAX_CROSSING_T)
            & np.isfinite(t)
        )
        # dex-net's own calls where LAPACK's rounding decides: a zero constant term (np.roots strips
        # it) or a near-double root (real or complex pair: root or vertex)
        exact = ((w2 == 0) | (np.abs(disc) <= 1e-6 * (w1 * w1))) & np.isfinite(w0) & (w0 != 0)
        point = x1 + t[:, None] * v
    for i in np.flatnonzero(exact):
        ok_i, t_i, v_i = _exact_zero_crossing(x1[i], float(y1[i]), x2[i], float(y2[i]), x3[i], float(y3[i]))
        ok[i] = ok_i
        if ok_i:
            point[i] = x1[i] + t_i * v_i
    return ok, point


def _as_points(points: npt.ArrayLike, what: str) -> npt.NDArray[np.float64]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise GraspArrayError(f"{what} must have shape (n, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise NonFiniteError(f"{what} hold NaN or infinity")
    return p


# ---------------------------------------------------------------------- file I/O and meshes
#: The cache entry family of parsed ``.sdf`` files (bump the suffix when :func:`_sdf_parse` changes).
SDF_CACHE_KIND = "sdf-v1"


def _sdf_read(path: str | os.PathLike[str], cache: ArrayCache | None = None) -> SignedDistanceField:
    path = Path(path)
    try:
        if cache is None:
            values, origin, resolution = _sdf_parse(path.read_bytes(), path)
        else:
            arrays = cache.load(path, SDF_CACHE_KIND, lambda data: _sdf_arrays(data, path))
            values, origin, resolution = arrays["values"], arrays["origin"], float(arrays["resolution"])
    except FileNotFoundError as exc:
        raise SourceDataError(f"{path}: SDF file not found") from exc
    except OSError as exc:
        raise SourceDataError(f"{path}: cannot read SDF file ({exc})") from exc
    try:
        return SignedDistanceField(values, origin, resolution)
    except (GeometryError, NonFiniteError) as exc:
        raise SourceDataError(f"{path}: {exc}") from exc


def _sdf_arrays(data: bytes, path: Path) -> dict[str, Any]:
    values, origin, resolution = _sdf_parse(data, path)
    return {"values": values, "origin": origin, "resolution": np.float64(resolution)}


def _sdf_parse(data: bytes, path: Path) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]:
    """``(values (nx, ny, nz), origin (3,), resolution)`` of an ``.sdf`` file's bytes; errors name ``path``."""
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError as exc:
        raise SourceDataError(f"{path}: cannot read SDF file ({exc})") from exc
    lines = [*text.split("\n", 3), "", "", ""][:4]
    dims_tokens, origin_tokens, res_tokens = lines[0].split(), lines[1].split(), lines[2].split()
    try:
        if len(dims_tokens) != 3:
            raise ValueError
        dims = [int(tok) for tok in dims_tokens]
    except ValueError:
        raise SourceDataError(
            f"{path}: bad SDF header: line 1 must be three integers 'nx ny nz', got {lines[0]!r}"
        ) from None
    if min(dims) < 2:
        raise SourceDataError(f"{path}: bad SDF header: grid dimensions must be >= 2, got {dims}")
    try:
        if len(origin_tokens) != 3:
            raise ValueError
        origin = [float(tok) for tok in origin_tokens]
    except ValueError:
        raise SourceDataError(
            f"{path}: bad SDF header: line 2 must be three numbers 'ox oy oz', got {lines[1]!r}"
        ) from None
    try:
        if len(res_tokens) != 1:
            raise ValueError
        resolution = float(res_tokens[0])
    except ValueError:
        raise SourceDataError(
            f"{path}: bad SDF header: line 3 must be one number (the cell size), got {lines[2]!r}"
        ) from None
    if not all(math.isfinite(o) for o in origin):
        raise SourceDataError(f"{path}: bad SDF header: origin is not finite: {origin}")
    if not (math.isfinite(resolution) and resolution > 0):
        raise SourceDataError(f"{path}: bad SDF header: resolution must be positive and finite, got {resolution!r}")
    tokens = lines[3].split()
    expected = dims[0] * dims[1] * dims[2]
    if len(tokens) != expected:
        raise SourceDataError(
            f"{path}: wrong value count: header says {dims[0]}x{dims[1]}x{dims[2]} = {expected} values, "
            f"the file holds {len(tokens)}"
        )
    try:
        flat = np.fromiter(map(float, tokens), dtype=np.float64, count=expected)
    except ValueError:
        bad = next(i for i, tok in enumerate(tokens) if not _is_float(tok))
        raise SourceDataError(f"{path}: value {bad} (line {bad + 4}) is not a number: {tokens[bad]!r}") from None
    finite = np.isfinite(flat)
    if not finite.all():
        bad_i = int(np.flatnonzero(~finite)[0])
        raise SourceDataError(
            f"{path}: {int((~finite).sum())} non-finite values "
            f"(first: value {bad_i}, line {bad_i + 4}: {tokens[bad_i]!r})"
        )
    values = np.ascontiguousarray(flat.reshape(dims[2], dims[1], dims[0]).transpose(2, 1, 0))
    return values, np.array(origin, dtype=np.float64), resolution


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _sdf_write(sdf: SignedDistanceField, path: str | os.PathLike[str]) -> None:
    nx, ny, nz = sdf.dims
    header = f"{nx} {ny} {nz}\n" + " ".join(repr(float(o)) for o in sdf.origin) + f"\n{sdf.resolution!r}\n"
    flat = sdf.values.transpose(2, 1, 0).reshape(-1).tolist()
    body = "\n".join(map(repr, flat))
    Path(path).write_text(header + body + "\n", encoding="ascii")


def _check_mesh(vertices: npt.ArrayLike, faces: npt.ArrayLike, require_watertight: bool) -> tuple[Any, Any]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4:
        raise GeometryError(f"mesh vertices must have shape (v, 3) with v >= 4, got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 4 or not np.issubdtype(f.dtype, np.integer):
        raise GeometryError(f"mesh faces must be an integer array of shape (f, 3) with f >= 4, got {f.dtype} {f.shape}")
    if not np.all(np.isfinite(v)):
        raise NonFiniteError("mesh vertices hold NaN or infinity")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise GeometryError(f"mesh face indices out of range [0, {v.shape[0]})")
    if require_watertight:
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        open_edges = int((counts != 2).sum())
        if open_edges:
            raise GeometryError(
                f"mesh is not watertight: {open_edges} edges are not shared by exactly two faces "
                "(pass require_watertight=False to compute a signed distance anyway)"
            )
    return v, f.astype(np.int64)


def _sdf_from_mesh(
    vertices: npt.ArrayLike,
    faces: npt.ArrayLike,
    resolution: float | None,
    padding: int,
    require_watertight: bool,
) -> SignedDistanceField:
    v, f = _check_mesh(vertices, faces, require_watertight)
    lo, hi = v.min(axis=0), v.max(axis=0)
    extent = float((hi - lo).max())
    if not extent > 0:
        raise GeometryError("mesh has zero extent")
    res = extent / DEFAULT_SDF_CELLS if resolution is None else float(resolution)
    if not (math.isfinite(res) and res > 0):
        raise GeometryError(f"SDF resolution must be positive and finite, got {resolution!r}")
    if int(padding) != padding or padding < 3:
        raise GeometryError(f"SDF padding must be an integer >= 3 cells, got {padding!r}")
    origin = lo - padding * res
    dims = np.ceil((hi - lo) / res - 1e-9).astype(np.int64) + 2 * int(padding) + 1
    if int(np.prod(dims)) > 512**3:
        raise GeometryError(f"SDF grid of {dims.tolist()} nodes is too large; use a coarser resolution")
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(v.astype(np.float32))  # type: ignore[call-overload]
    mesh.triangle.indices = o3d.core.Tensor(f.astype(np.int32))  # type: ignore[call-overload]
    scene.add_triangles(mesh)
    axes = [origin[i] + res * np.arange(dims[i]) for i in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).astype(np.float32)
    query = o3d.core.Tensor(nodes)  # type: ignore[call-overload]
    distance = scene.compute_signed_distance(query, nsamples=3).numpy()
    return SignedDistanceField(distance.astype(np.float64), origin, res)


# ---------------------------------------------------------------------- the contact finder
def _check_grasps(
    fingertip_center: npt.ArrayLike, closing_axis: npt.ArrayLike, width: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The grasp arrays of :meth:`SdfContactFinder.find_contacts` as float64, checked."""
    center = np.asarray(fingertip_center, dtype=np.float64)
    axis = np.asarray(closing_axis, dtype=np.float64)
    widths = np.asarray(width, dtype=np.float64)
    if center.ndim != 2 or center.shape[1] != 3:
        raise GraspArrayError(f"fingertip_center must have shape (n, 3), got {center.shape}")
    n = center.shape[0]
    if axis.shape != (n, 3):
        raise GraspArrayError(f"closing_axis must have shape ({n}, 3), got {axis.shape}")
    if widths.shape != (n,):
        raise GraspArrayError(f"width must have shape ({n},), got {widths.shape}")
    for name, arr in (("fingertip_center", center), ("closing_axis", axis), ("width", widths)):
        if not np.all(np.isfinite(arr)):
            rows = np.flatnonzero(~np.isfinite(arr.reshape(n, -1)).all(axis=1))
            raise NonFiniteError(f"{name} holds NaN or infinity (rows {rows[:10].tolist()})")
    norms = _norm3(axis)
    bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-5)
    if bad.size:
        raise GraspArrayError(
            f"closing_axis must be unit vectors (|norm − 1| <= 1e-5): {bad.size} rows are not "
            f"(rows {bad[:10].tolist()}, norm of row {int(bad[0])} = {norms[bad[0]]:.9g})"
        )
    return center, axis, widths


class SdfContactFinder:
    """Close parallel jaws on one object's SDF, as graspnetAPI's dex-net ``close_fingers`` does.

    Parameters
    ----------
    sdf : SignedDistanceField
        The object's signed distance grid.
    chunk_size : int
        Grasps processed together; bounds the working memory (a few tens of MB at the default).
    block_samples : int
        Samples per jaw examined per pass; a jaw stops at its first contact.

    Notes
    -----
    Only samples inside the grid box that can reach the surface band are evaluated, block by
    block from the jaw endpoint, so the cost is set by the distance from the box to the first
    contact, not by the grasp width. The one-object case of :class:`StackedSdfContactFinder`.
    """

    def __init__(self, sdf: SignedDistanceField, *, chunk_size: int = 4096, block_samples: int = 8) -> None:
        if not isinstance(sdf, SignedDistanceField):
            raise TypeError(f"sdf must be a SignedDistanceField, got {type(sdf).__name__}")
        self.sdf = sdf
        self._stack = StackedSdfContactFinder((sdf,), chunk_size=chunk_size, block_samples=block_samples)
        self.chunk_size = self._stack.chunk_size
        self.block_samples = self._stack.block_samples

    def find_contacts(
        self,
        fingertip_center: npt.ArrayLike,
        closing_axis: npt.ArrayLike,
        width: npt.ArrayLike,
    ) -> JawContacts:
        """Contacts of both jaws for n grasps.

        Parameters
        ----------
        fingertip_center : (n, 3) float
            Centre between the fingertips (dex-net's grasp ``center``), object frame, metres.
        closing_axis : (n, 3) float
            Jaw direction, object frame; unit vectors (norm within 1e-5 of 1, the tolerance
            dex-net accepts), normalised again here as dex-net does.
        width : (n,) float
            Jaw opening, metres. A width <= 0 finds no contact.

        Returns
        -------
        JawContacts
            Per grasp: ``found``, contact points and outward normals (object frame).

        Raises
        ------
        GraspArrayError
            On wrong shapes or an axis that is not unit length.
        NonFiniteError
            On NaN or infinite inputs.
        """
        rows = np.shape(fingertip_center)[:1]
        return self._stack.find_contacts(np.zeros(rows, dtype=np.intp), fingertip_center, closing_axis, width)


class StackedSdfContactFinder:
    """Close parallel jaws on several objects' SDFs in one march: grasp i on ``sdfs[sdf_index[i]]``.

    The results are bit for bit those of each SDF's own :class:`SdfContactFinder`: every step reads
    its grid parameters per ray (cell size, origin, node table offset and strides, the grid and
    band boxes, the surface threshold) instead of per SDF, and the operations are elementwise (see
    :class:`_Grids`); the outside-the-grid values (rare) go through each SDF's own KD-tree. At the
    evaluator's sizes (a few grasps per object, eight objects per view) it saves the per-object
    numpy call overhead, which is most of the cost of a march.

    Parameters
    ----------
    sdfs : sequence of SignedDistanceField
        The objects' grids (the same grid may appear more than once; none is allowed, and then
        only empty batches can be searched).
    chunk_size : int
        Grasps processed together (all objects counted); bounds the working memory.
    block_samples : int
        Samples per jaw examined per pass; a jaw stops at its first contact.
    alone_above : int
        An object with more grasps than this in a call is marched on its own (its grid's
        parameters then need no per-ray gathers, which cost more than the calls they save at
        label-pipeline sizes); the rest go together. The results do not depend on it.

    Notes
    -----
    The first call with several distinct grids copies their node tables into one table and makes
    each SDF's own table a view of its part, so the stack adds no second copy.
    """

    def __init__(
        self,
        sdfs: Sequence[SignedDistanceField],
        *,
        chunk_size: int = 4096,
        block_samples: int = 8,
        alone_above: int = 256,
    ) -> None:
        sdfs = tuple(sdfs)
        for i, sdf in enumerate(sdfs):
            if not isinstance(sdf, SignedDistanceField):
                raise TypeError(f"sdfs[{i}] must be a SignedDistanceField, got {type(sdf).__name__}")
        if chunk_size < 1 or block_samples < 1 or alone_above < 0:
            raise ValueError("chunk_size and block_samples must be >= 1, alone_above >= 0")
        distinct: list[SignedDistanceField] = []
        slot_of = []
        for sdf in sdfs:
            position = next((j for j, seen in enumerate(distinct) if seen is sdf), None)
            if position is None:
                position = len(distinct)
                distinct.append(sdf)
            slot_of.append(position)
        self.sdfs = sdfs
        self.chunk_size = int(chunk_size)
        self.block_samples = int(block_samples)
        self.alone_above = int(alone_above)
        self._distinct = tuple(distinct)
        self._slot_of = np.asarray(slot_of, dtype=np.intp)
        self._table: _Grids | None = None

    def __getstate__(self) -> dict[str, Any]:
        # pickles carry the grids only; the side-by-side table is rebuilt on the first call
        state = dict(self.__dict__)
        state["_table"] = None
        return state

    def _grids(self) -> _Grids:
        if len(self._distinct) == 1:
            return self._distinct[0]._solo()
        if self._table is None:
            self._table = _Grids.of(self._distinct)
        return self._table

    def warm(self) -> None:
        """Build the lookup tables now (set-up), not during the first call."""
        if self._distinct:
            self._grids()

    def find_contacts(
        self,
        sdf_index: npt.ArrayLike,
        fingertip_center: npt.ArrayLike,
        closing_axis: npt.ArrayLike,
        width: npt.ArrayLike,
    ) -> JawContacts:
        """Contacts of both jaws for n grasps, each on its own object's SDF.

        Parameters
        ----------
        sdf_index : (n,) int
            Position in ``sdfs`` of each grasp's object (any order, any mix).
        fingertip_center, closing_axis, width
            As :meth:`SdfContactFinder.find_contacts`, each grasp in its object's frame.

        Returns
        -------
        JawContacts
            Per grasp, in input order: what ``SdfContactFinder(sdfs[sdf_index[i]])`` finds for it.

        Raises
        ------
        GraspArrayError
            On wrong shapes, an axis that is not unit length or an index outside ``sdfs``.
        NonFiniteError
            On NaN or infinite inputs.
        """
        center, axis, widths = _check_grasps(fingertip_center, closing_axis, width)
        n = center.shape[0]
        index = np.asarray(sdf_index)
        if index.shape != (n,) or not (n == 0 or np.issubdtype(index.dtype, np.integer)):
            raise GraspArrayError(f"sdf_index must be integers of shape ({n},), got {index.dtype} {index.shape}")
        if n == 0:
            return JawContacts.empty()
        outside = np.flatnonzero((index < 0) | (index >= len(self.sdfs)))
        if outside.size:
            raise GraspArrayError(
                f"sdf_index must lie in [0, {len(self.sdfs)}): {outside.size} rows do not "
                f"(rows {outside[:10].tolist()}, row {int(outside[0])} = {int(index[outside[0]])})"
            )
        found = np.zeros(n, dtype=bool)
        points = np.full((n, 2, 3), np.nan)
        normals = np.full((n, 2, 3), np.nan)
        if len(self._distinct) == 1:
            self._search(self._grids(), None, np.arange(n), center, axis, widths, (found, points, normals))
            return JawContacts(found, points, normals)
        slot = self._slot_of[index]
        # an object with many grasps is marched on its own grid (one-SDF parameters need no
        # per-ray gathers, and its calls are few per grasp anyway); the others all together
        counts = np.bincount(slot, minlength=len(self._distinct))
        together = np.ones(n, dtype=bool)
        for s in np.flatnonzero(counts > self.alone_above).tolist():
            rows = np.flatnonzero(slot == s)
            together[rows] = False
            self._search(self._distinct[s]._solo(), None, rows, center, axis, widths, (found, points, normals))
        rows = np.flatnonzero(together)
        if rows.size:
            self._search(self._grids(), slot[rows], rows, center, axis, widths, (found, points, normals))
        return JawContacts(found, points, normals)

    def _search(
        self,
        grids: _Grids,
        slot: npt.NDArray[np.intp] | None,
        rows: npt.NDArray[np.intp],
        center: npt.NDArray[np.float64],
        axis: npt.NDArray[np.float64],
        widths: npt.NDArray[np.float64],
        out: tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64], npt.NDArray[np.float64]],
    ) -> None:
        """Contacts of the grasps ``rows`` (``slot``: their rows of ``grids``), chunk by chunk, into ``out``."""
        for start in range(0, rows.size, self.chunk_size):
            part = rows[start : start + self.chunk_size]
            found, points, normals = self._chunk(
                grids, _sub(slot, slice(start, start + self.chunk_size)), center[part], axis[part], widths[part]
            )
            out[0][part], out[1][part], out[2][part] = found, points, normals

    # ------------------------------------------------------------------ internals
    def _chunk(
        self,
        grids: _Grids,
        slot: npt.NDArray[np.intp] | None,
        center: npt.NDArray[np.float64],
        axis: npt.NDArray[np.float64],
        width: npt.NDArray[np.float64],
    ) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        n = center.shape[0]
        axis = axis / _norm3(axis)[:, None]
        half = width / 2.0
        # rays: jaw 0 then jaw 1 of each grasp, interleaved as (n, 2) → (2n,)
        start = np.stack([center - half[:, None] * axis, center + half[:, None] * axis], axis=1).reshape(-1, 3)
        direction = np.stack([axis, -axis], axis=1).reshape(-1, 3)
        ray_half = np.repeat(half, 2)
        ray_slot = _repeat(slot, 2)
        width_grid = _per(grids.inv_res, ray_slot) * np.repeat(width, 2)
        with np.errstate(invalid="ignore", over="ignore"):
            count = np.floor(_SAMPLES_PER_CELL * width_grid / 2).astype(np.int64)
        count = np.maximum(count, _MIN_SAMPLES)
        step = ray_half / (count - 1)
        rays = 2 * n
        usable = width.repeat(2) > 0

        points = np.full((rays, 3), np.nan)
        normals = np.full((rays, 3), np.nan)

        # grid coordinates of the first and last sample: the jaw's in-direction and the ray-box test
        first_grid = _object_to_grid(grids, start, ray_slot)
        last_grid = _object_to_grid(grids, start + ray_half[:, None] * direction, ray_slot)
        k_lo, k_hi = _band_range(grids, first_grid, last_grid, count, ray_slot)
        todo = np.flatnonzero(usable & (k_lo <= k_hi))
        crossing = np.full((rays, 3), np.nan)
        got = np.zeros(rays, dtype=bool)
        block = self.block_samples
        cursor = k_lo.copy()
        active = todo
        while active.size:
            ok, pts = _scan_block(
                grids, active, cursor[active], k_hi[active], start, direction, ray_half, step, count, block,
                _sub(ray_slot, active),
            )  # fmt: skip
            crossing[active[ok]] = pts[ok]
            got[active[ok]] = True
            cursor[active] += block
            active = active[~ok & (cursor[active] <= k_hi[active])]

        # contact points, back on the grid, normals
        hit = np.flatnonzero(got)
        if hit.size:
            hit_slot = _sub(ray_slot, hit)
            contact = _grid_to_object(grids, crossing[hit], hit_slot)
            regrid = _object_to_grid(grids, contact, hit_slot)
            center_value = _grid_values(grids, regrid, hit_slot, exact_outside=True)
            on = np.abs(center_value) < _per(grids.threshold, hit_slot)
            hit, contact, regrid, center_value = hit[on], contact[on], regrid[on], center_value[on]
            normal = _grid_normals(grids, regrid, center_value, _sub(hit_slot, on))
            inward = last_grid[hit] - first_grid[hit]
            with np.errstate(invalid="ignore", divide="ignore"):
                in_direction = _f32(inward / _norm3(inward)[:, None])
            along = (
                in_direction[:, 0] * normal[:, 0]
                + in_direction[:, 1] * normal[:, 1]
                + in_direction[:, 2] * normal[:, 2]
            )
            normal[along > 0] = -normal[along > 0]
            points[hit] = contact
            normals[hit] = _f32(normal)
        jaw_found = ~np.isnan(points[:, 0])
        found = np.asarray(jaw_found.reshape(n, 2).all(axis=1), dtype=bool)
        return found, points.reshape(n, 2, 3), normals.reshape(n, 2, 3)


def _band_range(
    grids: _Grids,
    first_grid: npt.NDArray[np.float64],
    last_grid: npt.NDArray[np.float64],
    count: npt.NDArray[np.int64],
    slot: npt.NDArray[np.intp] | None,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Sample index range of each ray that can lie in the surface band (slab test on its grid's box)."""
    lo = _per(grids.band_lo, slot)
    hi = _per(grids.band_hi, slot)
    span = last_grid - first_grid
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = 1.0 / span
        t_a = (lo - first_grid) * inv
        t_b = (hi - first_grid) * inv
        t_near = np.minimum(t_a, t_b)
        t_far = np.maximum(t_a, t_b)
    # a zero span component: inside the slab for every t, or never
    flat = span == 0
    inside_slab = (first_grid >= lo) & (first_grid <= hi)
    t_near = np.where(flat, np.where(inside_slab, -np.inf, np.inf), t_near)
    t_far = np.where(flat, np.where(inside_slab, np.inf, -np.inf), t_far)
    t_in = np.maximum(t_near.max(axis=1), 0.0)
    t_out = np.minimum(t_far.min(axis=1), 1.0)
    last = (count - 1).astype(np.float64)
    with np.errstate(invalid="ignore"):
        k_lo = np.floor(t_in * last) - 1
        k_hi = np.ceil(t_out * last) + 1
    miss = ~(t_in <= t_out)
    k_lo = np.clip(np.nan_to_num(k_lo, nan=0.0), 0, last).astype(np.int64)
    k_hi = np.clip(np.nan_to_num(k_hi, nan=-1.0), -1, last).astype(np.int64)
    k_hi[miss] = -1
    return k_lo, k_hi


def _scan_block(
    grids: _Grids,
    rays: npt.NDArray[np.intp],
    first: npt.NDArray[np.int64],
    k_hi: npt.NDArray[np.int64],
    start: npt.NDArray[np.float64],
    direction: npt.NDArray[np.float64],
    ray_half: npt.NDArray[np.float64],
    step: npt.NDArray[np.float64],
    count: npt.NDArray[np.int64],
    block: int,
    slot: npt.NDArray[np.intp] | None,
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64]]:
    """Try the candidate samples ``first .. first+block−1`` of each ray, in order (``slot``: the
    rays' SDFs).

    Returns whether a contact was found and the zero crossing (grid coordinates)."""
    a = rays.size
    m = count[rays]
    offsets = np.arange(-2, block + 2)
    k = first[:, None] + offsets[None, :]  # (a, block+4)
    exists = (k >= 0) & (k < m[:, None])
    kc = np.clip(k, 0, (m - 1)[:, None])
    t = kc * step[rays][:, None]
    t = np.where(kc == (m - 1)[:, None], ray_half[rays][:, None], t)
    pos = start[rays][:, None, :] + t[:, :, None] * direction[rays][:, None, :]
    sample_slot = _repeat(slot, offsets.size)
    grid = _object_to_grid(grids, pos.reshape(-1, 3), sample_slot)
    values = _grid_values(grids, grid, sample_slot, exact_outside=False).reshape(a, -1)
    grid = grid.reshape(a, -1, 3)
    absval = np.abs(values)
    cand_cols = np.arange(2, block + 2)
    kk = k[:, cand_cols]
    on = absval[:, cand_cols] < _per(grids.threshold, slot)[:, None]
    is_last = kk == (m - 1)[:, None]
    nxt = np.where(exists[:, cand_cols + 1], absval[:, cand_cols + 1], np.inf)
    rising = is_last | ~(nxt < absval[:, cand_cols])
    cand = exists[:, cand_cols] & (kk <= k_hi[:, None]) & on & rising
    found = np.zeros(a, dtype=bool)
    crossing = np.full((a, 3), np.nan)
    if not cand.any():
        return found, crossing
    r_idx, c_idx = np.nonzero(cand)  # row-major: candidates of a ray in sample order
    col = cand_cols[c_idx]
    kval = kk[r_idx, c_idx]
    is_first = kval == 0
    is_end = is_last[r_idx, c_idx]
    mid = np.where(is_first, col + 1, np.where(is_end, col - 1, col))
    c1, c2, c3 = mid - 1, mid, mid + 1
    y1, y2, y3 = values[r_idx, c1], values[r_idx, c2], values[r_idx, c3]
    x1, x2, x3 = grid[r_idx, c1], grid[r_idx, c2], grid[r_idx, c3]
    # the quadratic needs true values: replace the "provably off the band" placeholders
    cand_slot = _sub(slot, r_idx)
    for y, x in ((y1, x1), (y2, x2), (y3, x3)):
        lazy = np.flatnonzero(np.isinf(y))
        if lazy.size:
            y[lazy] = _grid_values(grids, x[lazy], _sub(cand_slot, lazy), exact_outside=True)
    ok, pts = _zero_crossings(x1, y1, x2, y2, x3, y3)
    if ok.any():
        good_r, good_i = r_idx[ok], np.flatnonzero(ok)
        # first good candidate per ray (candidates are sorted by ray, then sample)
        uniq, first_pos = np.unique(good_r, return_index=True)
        found[uniq] = True
        crossing[uniq] = pts[good_i[first_pos]]
    return found, crossing
