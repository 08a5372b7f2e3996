"""Point sets of graspnetAPI's evaluation model: the table slab and voxel down-sampling (numpy only)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import GeometryError
from graspnet_planar.geometry.rotations import check_pose, transform_points

_FloatArray = npt.NDArray[np.float64]

__all__ = ["GRASPNET_TABLE_GRID", "GRASPNET_TABLE_SIZE", "table_slab_points", "voxel_down_sample"]

#: The table slab: x, y, thickness, metres (``create_table_points(1.0, 1.0, 0.05, …)``) ...
GRASPNET_TABLE_SIZE: tuple[float, float, float] = (1.0, 1.0, 0.05)
#: ... on this nominal grid, metres.
GRASPNET_TABLE_GRID = 0.008


def table_slab_points(
    length_x: float = GRASPNET_TABLE_SIZE[0],
    length_y: float = GRASPNET_TABLE_SIZE[1],
    thickness: float = GRASPNET_TABLE_SIZE[2],
    *,
    offset: Sequence[float] | None = None,
    grid_size: float = GRASPNET_TABLE_GRID,
    pose: npt.ArrayLike | None = None,
) -> _FloatArray:
    """The table slab of graspnetAPI's evaluation, as a grid of points.

    Reproduces ``graspnetAPI.utils.eval_utils.create_table_points(lx, ly, lz, dx, dy, dz,
    grid_size)``: along each axis ``int(length / grid_size)`` evenly spaced samples from 0 to
    ``length`` inclusive (so the spacing is ``length / (count − 1)``, not ``grid_size``), shifted
    by ``offset``; points ordered y slowest, then x, then z fastest. graspnetAPI's evaluation uses
    the defaults: 125 × 125 × 6 = 93,750 points covering x, y ∈ [−0.5, 0.5], z ∈ [−0.05, 0].

    Parameters
    ----------
    length_x, length_y, thickness : float
        Slab size along the table frame's x, y, z, metres.
    offset : (3,) float, optional
        Position of the slab's minimum corner in the table frame, metres; default
        ``(−length_x/2, −length_y/2, −thickness)``: centred under the table top (graspnetAPI's).
    grid_size : float
        Nominal grid spacing, metres.
    pose : (4, 4) float, optional
        Table frame → scene frame. Without it the points are in the table frame.

    Returns
    -------
    (m, 3) float64
        Slab points, metres.
    """
    lengths = (float(length_x), float(length_y), float(thickness))
    if not all(math.isfinite(v) and v > 0 for v in (*lengths, float(grid_size))):
        raise GeometryError(f"table slab lengths and grid_size must be positive, got {lengths} and {grid_size!r}")
    if offset is None:
        offset = (-lengths[0] / 2.0, -lengths[1] / 2.0, -lengths[2])
    off = np.asarray(offset, dtype=np.float64)
    if off.shape != (3,) or not np.all(np.isfinite(off)):
        raise GeometryError(f"table slab offset must be three finite numbers, got {offset!r}")
    axes = [np.linspace(0.0, length, int(length / grid_size)) for length in lengths]
    nx, ny, nz = (a.size for a in axes)
    # index order (y, x, z) with z fastest, as numpy's meshgrid(x, y, z, indexing='xy') lays it out
    grid = np.empty((ny, nx, nz, 3))
    grid[..., 0] = axes[0][None, :, None] + off[0]
    grid[..., 1] = axes[1][:, None, None] + off[1]
    grid[..., 2] = axes[2][None, None, :] + off[2]
    points = grid.reshape(-1, 3)
    if pose is not None:
        points = transform_points(points, check_pose(pose, "table slab"))
    return points


def voxel_down_sample(points: npt.ArrayLike, voxel_size: float) -> _FloatArray:
    """Average the points of each occupied voxel, as open3d's ``PointCloud.voxel_down_sample``.

    The voxel grid starts half a voxel below the points' minimum corner; a point's voxel is
    ``floor((p − (min − voxel_size / 2)) / voxel_size)`` per axis, and each occupied voxel gives
    the mean of its points (summed in input order). open3d returns the voxels in hash order; here
    they are sorted by voxel index (x slowest), so the output is deterministic.

    Parameters
    ----------
    points : (m, 3) float
        Points, metres.
    voxel_size : float
        Voxel side, metres, > 0.

    Returns
    -------
    (k, 3) float64
        One point per occupied voxel.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise GeometryError(f"points must have shape (m, 3), got {pts.shape}")
    if not (math.isfinite(voxel_size) and voxel_size > 0):
        raise GeometryError(f"voxel_size must be positive, got {voxel_size!r}")
    if pts.shape[0] == 0:
        return np.zeros((0, 3))
    if not np.all(np.isfinite(pts)):
        raise GeometryError("points hold NaN or infinity")
    origin = pts.min(axis=0) - voxel_size * 0.5
    index = np.floor((pts - origin) / voxel_size).astype(np.int64)
    extent = index.max(axis=0) + 1
    if float(np.prod(extent.astype(np.float64))) < 2.0**62:
        # one int64 key per voxel, ordered like the index rows (x slowest): np.unique then sorts a
        # vector instead of rows, ~10× faster on a depth image's 10⁶ points, same voxels and means
        key = (index[:, 0] * extent[1] + index[:, 1]) * extent[2] + index[:, 2]
        _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    else:  # keys would overflow (a cloud spanning > 2⁶² voxels): sort the index rows
        _, inverse, counts = np.unique(index, axis=0, return_inverse=True, return_counts=True)
    return _voxel_means(pts, inverse.reshape(-1), counts)


def _voxel_means(pts: _FloatArray, inverse: npt.NDArray[np.intp], counts: npt.NDArray[np.intp]) -> _FloatArray:
    """Mean of the points of each voxel (points summed in input order)."""
    sums = np.stack([np.bincount(inverse, weights=pts[:, k], minlength=counts.size) for k in range(3)], axis=1)
    return sums / counts[:, None]
