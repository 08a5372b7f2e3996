"""The one place grasp representations convert.

=================================  ===============================  =====================================
format                             to the project's types           from the project's types
=================================  ===============================  =====================================
GraspNet 17-column 6-DoF rows      :func:`grasps6d_from_rows`       :func:`grasps6d_to_rows`
planar ↔ top-down 6-DoF            :func:`planar_from_grasps6d`     :func:`planar_to_grasps6d`
graspnetAPI 7-column rects         :func:`planar_from_graspnetapi_rects` :func:`planar_to_graspnetapi_rects`
DGCAN 8-column rects (depth, mm)   :func:`planar_from_dgcan_rects`  :func:`planar_to_dgcan_rects`
=================================  ===============================  =====================================

The three planar formats project *different* 3-D points (see ``docs/conventions.md``):

* ours: ``(u, v)`` is the projection of the fingertip centre ``F = t + δ·ẑ`` and ``d = F_z``;
* graspnetAPI rects: the centre is back-projected at the observed surface depth ``D(u, v)`` and
  becomes the grasp point ``t`` (grasp depth fixed at 0.02 m), so ``d = D + 0.02``;
* DGCAN rects: the centre is back-projected at ``depth_mm / 1000 − 0.02`` and becomes ``t``, so
  ``d = depth_mm / 1000``.

Every conversion re-projects through :class:`~graspnet_planar.camera.CameraIntrinsics`, so a
round trip is exact (to float rounding) and an off-axis grasp keeps its 3-D position.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.errors import ConversionError, GraspArrayError, NonFiniteError
from graspnet_planar.grasps import Grasps6D, PlanarGrasps, canonical_angle
from graspnet_planar.gripper import GRASPNETAPI_GRASP_DEPTH, GripperSpec

__all__ = [
    "GRASPNETAPI_GRASP_DEPTH",
    "GRASPNET_ROW_COLUMNS",
    "TOP_DOWN_TOLERANCE",
    "center_depths_from_image",
    "grasps6d_from_dgcan_rects",
    "grasps6d_from_graspnetapi_rects",
    "grasps6d_from_rows",
    "grasps6d_to_rows",
    "planar_from_dgcan_rects",
    "planar_from_graspnetapi_rects",
    "planar_from_grasps6d",
    "planar_to_dgcan_rects",
    "planar_to_graspnetapi_rects",
    "planar_to_grasps6d",
    "rects_to_grasps6d",
]

#: Column names of GraspNet's 6-DoF row (graspnetAPI ``GraspGroup``).
GRASPNET_ROW_COLUMNS = (
    "score", "width", "height", "depth",
    "r00", "r01", "r02", "r10", "r11", "r12", "r20", "r21", "r22",
    "tx", "ty", "tz", "object_id",
)  # fmt: skip


#: Largest angle (radians) between a grasp's approach axis and the camera's +z for it to count as
#: top-down in :func:`planar_from_grasps6d` (~0.06°).
TOP_DOWN_TOLERANCE = 1e-3

_Z = np.array([0.0, 0.0, 1.0])


def _rows(array: npt.ArrayLike, columns: int, what: str) -> npt.NDArray[np.float64]:
    a = np.asarray(array)
    if a.size == 0:
        return np.zeros((0, columns))
    if a.ndim != 2 or a.shape[1] != columns:
        raise GraspArrayError(f"{what} must have shape (n, {columns}), got {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise GraspArrayError(f"{what} must be a real numeric array, got dtype {a.dtype}")
    a = a.astype(np.float64)
    bad = ~np.isfinite(a)
    if bad.any():
        rows, cols = np.nonzero(bad)
        raise NonFiniteError(f"{what}: non-finite value in row {rows[0]}, column {cols[0]} ({bad.any(1).sum()} rows)")
    return a


def _integral_ids(values: npt.NDArray[np.float64], what: str) -> npt.NDArray[np.int64]:
    ids = np.rint(values)
    off = np.flatnonzero(np.abs(ids - values) > 1e-3)
    if off.size:
        raise GraspArrayError(f"{what}: object_id must be integral; row {off[0]} has {values[off[0]]!r}")
    return ids.astype(np.int64)


# --------------------------------------------------------------------------- GraspNet 17 columns
def grasps6d_from_rows(rows: npt.ArrayLike, *, source_index: npt.ArrayLike | None = None) -> Grasps6D:
    """Read GraspNet 17-column rows ``[score, width, height, depth, R(9, row-major), t(3), object_id]``.

    Parameters
    ----------
    rows : (n, 17) float
        graspnetAPI ``GraspGroup.grasp_group_array`` layout.
    source_index : (n,) int, optional
        Stored as :attr:`Grasps6D.source_index`; defaults to the row numbers.

    Returns
    -------
    Grasps6D
        ``friction_coefficient`` is NaN (the rows carry only a score).
    """
    a = _rows(rows, 17, "GraspNet 6-DoF rows")
    n = a.shape[0]
    return Grasps6D(
        score=a[:, 0],
        width=a[:, 1],
        height=a[:, 2],
        depth=a[:, 3],
        rotation=a[:, 4:13].reshape(n, 3, 3),
        translation=a[:, 13:16],
        object_id=_integral_ids(a[:, 16], "GraspNet 6-DoF rows"),
        source_index=np.arange(n) if source_index is None else source_index,
    )


def grasps6d_to_rows(grasps: Grasps6D) -> npt.NDArray[np.float64]:
    """Write GraspNet 17-column rows (float64; cast to float32 for graspnetAPI dumps if wanted).

    Parameters
    ----------
    grasps : Grasps6D

    Returns
    -------
    (n, 17) float64
    """
    n = len(grasps)
    return np.concatenate(
        [
            grasps.score[:, None],
            grasps.width[:, None],
            grasps.height[:, None],
            grasps.depth[:, None],
            grasps.rotation.reshape(n, 9),
            grasps.translation,
            grasps.object_id[:, None].astype(np.float64),
        ],
        axis=1,
    )


# --------------------------------------------------------------------------- planar <-> 6-DoF
def top_down_rotation(theta: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Rotations of top-down grasps: columns ``[ẑ, (cos θ, sin θ, 0), ẑ × (cos θ, sin θ, 0)]``.

    Parameters
    ----------
    theta : (n,) float
        Closing-axis angle from the camera's +x toward +y, radians.

    Returns
    -------
    (n, 3, 3) float64
    """
    t = np.asarray(theta, dtype=np.float64).reshape(-1)
    c, s = np.cos(t), np.sin(t)
    zero, one = np.zeros_like(t), np.ones_like(t)
    # columns: approach (0,0,1); closing (c,s,0); z = approach x closing = (-s, c, 0)
    return np.stack([np.stack([zero, c, -s], 1), np.stack([zero, s, c], 1), np.stack([one, zero, zero], 1)], axis=1)


def planar_to_grasps6d(
    planar: PlanarGrasps,
    camera: CameraIntrinsics,
    *,
    grasp_depth: float | None = None,
) -> Grasps6D:
    """Turn 6-D rectangles into top-down 6-DoF grasps (approach = camera +z).

    ``F`` = back-projection of ``(u, v)`` at ``d``; ``t = F − δ·ẑ``; ``width = w·d/fx``;
    ``height = h·d/fx``; ``R = [ẑ, (cos θ, sin θ, 0), ẑ × ·]``.

    Parameters
    ----------
    planar : PlanarGrasps
    camera : CameraIntrinsics
    grasp_depth : float, optional
        δ, metres; defaults to ``GripperSpec().grasp_depth`` (0.02).

    Returns
    -------
    Grasps6D
        In the camera frame; score, μ, object id and source index carried over.
    """
    delta = GripperSpec().grasp_depth if grasp_depth is None else float(grasp_depth)
    fingertip = camera.back_project(planar.center, planar.d)
    n = len(planar)
    return Grasps6D(
        rotation=top_down_rotation(planar.theta),
        translation=fingertip - delta * _Z,
        width=planar.w * planar.d / camera.fx,
        height=planar.h * planar.d / camera.fx,
        depth=np.full(n, delta),
        score=planar.score,
        friction_coefficient=planar.friction_coefficient,
        object_id=planar.object_id,
        source_index=planar.source_index,
    )


def planar_from_grasps6d(
    grasps: Grasps6D,
    camera: CameraIntrinsics,
    *,
    tolerance: float = TOP_DOWN_TOLERANCE,
) -> PlanarGrasps:
    """Express top-down 6-DoF grasps (approach = camera +z) as 6-D rectangles.

    ``(u, v)`` = projection of the fingertip centre ``t + depth·x``; ``d`` its z; ``w = width·fx/d``;
    ``h = height·fx/d``; ``θ`` = angle of the closing axis in the camera's xy plane.

    Parameters
    ----------
    grasps : Grasps6D
        In the camera frame.
    camera : CameraIntrinsics
    tolerance : float
        Largest accepted angle between the approach axis and +z, radians. Re-orient grasps first
        (the label pipeline's re-orientation stage) when they are not top-down.

    Raises
    ------
    ConversionError
        A grasp is not top-down, or its fingertips are not in front of the camera.
    """
    approach = grasps.approach_axis
    tilt = np.arccos(np.clip(approach[:, 2], -1.0, 1.0))
    bad = np.flatnonzero(tilt > tolerance)
    if bad.size:
        raise ConversionError(
            f"{bad.size} of {len(grasps)} grasps are not top-down (row {bad[0]}: approach "
            f"{np.degrees(tilt[bad[0]]):.3f}° from the camera axis, tolerance {np.degrees(tolerance):.3f}°)"
        )
    fingertip = grasps.fingertip_center
    d = fingertip[:, 2]
    behind = np.flatnonzero(d <= 0)
    if behind.size:
        raise ConversionError(
            f"{behind.size} grasps have fingertips behind the camera (row {behind[0]}, z = {d[behind[0]]:.4g} m)"
        )
    uv = camera.project(fingertip)
    closing = grasps.closing_axis
    return PlanarGrasps(
        u=uv[:, 0],
        v=uv[:, 1],
        d=d,
        w=grasps.width * camera.fx / d,
        h=grasps.height * camera.fx / d,
        theta=canonical_angle(np.arctan2(closing[:, 1], closing[:, 0])),
        score=grasps.score,
        friction_coefficient=grasps.friction_coefficient,
        object_id=grasps.object_id,
        source_index=grasps.source_index,
    )


# --------------------------------------------------------------------------- rectangle formats
def _ccw(unit: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Rotate image-plane vectors by +90° (graspnetAPI's "counter-clockwise" [[0, -1], [1, 0]])."""
    return np.stack([-unit[:, 1], unit[:, 0]], axis=1)


def rects_to_grasps6d(
    center: npt.ArrayLike,
    open_point: npt.ArrayLike,
    height_px: npt.ArrayLike,
    point_depth: npt.ArrayLike,
    camera: CameraIntrinsics,
    *,
    score: npt.ArrayLike | None = None,
    object_id: npt.ArrayLike | None = None,
    grasp_depth: float = GRASPNETAPI_GRASP_DEPTH,
) -> Grasps6D:
    """Key-point rectangles → top-down 6-DoF grasps, as graspnetAPI's ``to_grasp_group`` does.

    The centre, the open point and the "upper" point (centre + the open direction turned +90°
    times ``height/2``) are back-projected at ``point_depth``; the centre becomes the grasp point
    ``t``; ``width = 2·|open − centre|``, ``height = 2·|upper − centre|`` (metres), approach = +z,
    closing axis = unit(open − centre). Rows with no depth (``point_depth ≤ 0``) or a zero
    opening (open point = centre) cannot be placed and are dropped; :attr:`Grasps6D.source_index`
    holds the input row of each output.

    Parameters
    ----------
    center, open_point : (n, 2) float
        Pixels.
    height_px : (n,) float
        Rectangle height (finger size), pixels.
    point_depth : (n,) float
        Camera-frame z of the grasp point, metres.
    camera : CameraIntrinsics
    score : (n,) float, optional
    object_id : (n,) int, optional
    grasp_depth : float
        Depth of the resulting 6-DoF grasps (the formats fix it at 0.02 m).
    """
    c = np.asarray(center, dtype=np.float64).reshape(-1, 2)
    o = np.asarray(open_point, dtype=np.float64).reshape(-1, 2)
    hp = np.asarray(height_px, dtype=np.float64).reshape(-1)
    z = np.asarray(point_depth, dtype=np.float64).reshape(-1)
    n = c.shape[0]
    sc = np.zeros(n) if score is None else np.asarray(score, dtype=np.float64).reshape(-1)
    oid = np.full(n, -1) if object_id is None else np.asarray(object_id).reshape(-1)
    vec = o - c
    length = np.linalg.norm(vec, axis=1)
    keep = np.flatnonzero((z > 0) & (length > 0))
    c, o, hp, z, vec, length, sc, oid = (a[keep] for a in (c, o, hp, z, vec, length, sc, oid))
    unit = vec / length[:, None] if keep.size else vec
    upper = c + _ccw(unit) * (hp[:, None] / 2.0)
    pc = camera.back_project(c, z)
    po = camera.back_project(o, z)
    pu = camera.back_project(upper, z)
    closing = po - pc
    width = 2.0 * np.linalg.norm(closing, axis=1)
    closing = closing / (width[:, None] / 2.0) if keep.size else closing
    theta = np.arctan2(closing[:, 1], closing[:, 0])
    return Grasps6D(
        rotation=top_down_rotation(theta),
        translation=pc,
        width=width,
        height=2.0 * np.linalg.norm(pu - pc, axis=1),
        depth=np.full(keep.size, grasp_depth),
        score=sc,
        object_id=oid,
        source_index=keep,
    )


def _grasps6d_to_rects(grasps: Grasps6D, camera: CameraIntrinsics) -> tuple[npt.NDArray[np.float64], ...]:
    """Inverse of :func:`rects_to_grasps6d` for top-down grasps: (centre, open, height_px, point depth).

    The open point lies along ``+closing_axis``, so the reader gives back the same closing axis.
    (graspnetAPI's own ``GraspGroup.to_rect_grasp_group`` puts it along ``−y``: its 6-DoF → rect →
    6-DoF path turns every grasp by 180° about the approach axis.)
    """
    t = grasps.translation
    z = t[:, 2]
    center = camera.project(t)
    open_point = camera.project(t + (grasps.width / 2.0)[:, None] * grasps.closing_axis)
    unit = open_point - center
    unit = unit / np.linalg.norm(unit, axis=1, keepdims=True) if len(grasps) else unit
    r = _ccw(unit)
    # back-projecting a pixel offset q at depth z has length z*|(q_u/fx, q_v/fy)|
    scale = z * np.hypot(r[:, 0] / camera.fx, r[:, 1] / camera.fy)
    return center, open_point, grasps.height / scale, z


def _check_planar_for_rects(planar: PlanarGrasps, what: str) -> None:
    zero = np.flatnonzero(planar.w <= 0)
    if zero.size:
        raise ConversionError(f"{what} cannot encode a zero opening (row {zero[0]} has w = {planar.w[zero[0]]})")


def center_depths_from_image(
    depth_image: npt.ArrayLike,
    center: npt.ArrayLike,
    camera: CameraIntrinsics,
) -> npt.NDArray[np.float64]:
    """Depth at the rounded centre pixel, metres, as graspnetAPI's ``batch_center_depth`` reads it.

    graspnetAPI indexes ``depth[round(v), round(u)]`` (numpy rounds half to even) without a bounds
    check, so a negative index silently wraps around; here a centre outside the image reads 0
    (no depth), and such rows are dropped by the rect conversions.

    Parameters
    ----------
    depth_image : (H, W) array
        Raw depth in the camera's units (``camera.depth_scale`` per metre).
    center : (n, 2) float
        Pixel centres ``(u, v)``.
    camera : CameraIntrinsics
    """
    img = np.asarray(depth_image)
    if img.ndim != 2:
        raise GraspArrayError(f"depth image must be 2-D, got shape {img.shape}")
    c = np.asarray(center, dtype=np.float64).reshape(-1, 2)
    col = np.round(c[:, 0]).astype(np.int64)
    row = np.round(c[:, 1]).astype(np.int64)
    inside = (row >= 0) & (row < img.shape[0]) & (col >= 0) & (col < img.shape[1])
    out = np.zeros(c.shape[0])
    out[inside] = img[row[inside], col[inside]].astype(np.float64) / camera.depth_scale
    return out


def grasps6d_from_graspnetapi_rects(
    rects: npt.ArrayLike,
    camera: CameraIntrinsics,
    *,
    depth_image: npt.ArrayLike | None = None,
    center_depth: npt.ArrayLike | None = None,
) -> Grasps6D:
    """graspnetAPI 7-column rects as the 6-DoF grasps graspnetAPI's ``to_grasp_group`` makes of them.

    The closing axis points from the centre to the open point, as graspnetAPI's does (a planar
    grasp is symmetric under θ + π, a 6-DoF grasp under graspnetAPI's NMS and ranking is not: score
    rect submissions through this, never through a canonical :class:`PlanarGrasps`). Depth as in
    :func:`planar_from_graspnetapi_rects`.
    """
    a = _rows(rects, 7, "graspnetAPI rects")
    if (depth_image is None) == (center_depth is None):
        raise ConversionError("give exactly one of depth_image (raw units) or center_depth (metres)")
    z = (
        center_depths_from_image(depth_image, a[:, 0:2], camera)
        if depth_image is not None
        else np.asarray(center_depth, dtype=np.float64).reshape(-1)
    )
    if z.shape[0] != a.shape[0]:
        raise GraspArrayError(f"center_depth has {z.shape[0]} values for {a.shape[0]} rects")
    return rects_to_grasps6d(
        a[:, 0:2], a[:, 2:4], a[:, 4], z, camera,
        score=a[:, 5], object_id=_integral_ids(a[:, 6], "graspnetAPI rects"),
    )  # fmt: skip


def planar_from_graspnetapi_rects(
    rects: npt.ArrayLike,
    camera: CameraIntrinsics,
    *,
    depth_image: npt.ArrayLike | None = None,
    center_depth: npt.ArrayLike | None = None,
) -> PlanarGrasps:
    """graspnetAPI 7-column rects ``[center_x, center_y, open_x, open_y, height, score, object_id]``.

    The format has no depth: as graspnetAPI's ``RectGraspGroup.to_grasp_group`` does, the centre is
    back-projected at the observed depth under it (give ``depth_image``, raw units) or at given
    ``center_depth`` (metres), becomes the grasp point, and the grasp depth is 0.02 m — so
    ``d = D + 0.02``. Rows without depth are dropped; ``source_index`` is the input row.
    """
    g = grasps6d_from_graspnetapi_rects(rects, camera, depth_image=depth_image, center_depth=center_depth)
    return planar_from_grasps6d(g, camera)


def planar_to_graspnetapi_rects(
    planar: PlanarGrasps, camera: CameraIntrinsics
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The graspnetAPI rects that graspnetAPI turns back into these grasps.

    Returns
    -------
    rects : (n, 7) float64
        ``[center_x, center_y, open_x, open_y, height, score, object_id]``.
    center_depth : (n,) float64
        The surface depth (metres) graspnetAPI must read under each centre, ``d − 0.02``, for its
        ``to_grasp_group`` to give back the same grasp.
    """
    _check_planar_for_rects(planar, "a graspnetAPI rect")
    g = planar_to_grasps6d(planar, camera, grasp_depth=GRASPNETAPI_GRASP_DEPTH)
    center, open_point, height_px, z = _grasps6d_to_rects(g, camera)
    rects = np.concatenate(
        [center, open_point, height_px[:, None], planar.score[:, None], planar.object_id[:, None].astype(np.float64)],
        axis=1,
    )
    return rects, z


def grasps6d_from_dgcan_rects(rects: npt.ArrayLike, camera: CameraIntrinsics) -> Grasps6D:
    """DGCAN 8-column rects as 6-DoF grasps, the closing axis from the centre to the open point.

    What :func:`grasps6d_from_graspnetapi_rects` is to graspnetAPI's rects (score rect submissions
    through this, never through a canonical :class:`PlanarGrasps`); depth as in
    :func:`planar_from_dgcan_rects`.
    """
    a = _rows(rects, 8, "DGCAN rects")
    return rects_to_grasps6d(
        a[:, 0:2], a[:, 2:4], a[:, 4], a[:, 7] / 1000.0 - GRASPNETAPI_GRASP_DEPTH, camera,
        score=a[:, 5], object_id=_integral_ids(a[:, 6], "DGCAN rects"),
    )  # fmt: skip


def planar_from_dgcan_rects(rects: npt.ArrayLike, camera: CameraIntrinsics) -> PlanarGrasps:
    """DGCAN 8-column rects ``[center_x, center_y, open_x, open_y, height, score, object_id, depth_mm]``.

    As DGCAN's decoder does, the centre is back-projected at ``depth_mm/1000 − 0.02`` and becomes
    the grasp point (grasp depth 0.02 m), so ``d = depth_mm / 1000`` is the fingertip depth.
    Rows with ``depth_mm ≤ 20`` or a zero opening are dropped; ``source_index`` is the input row.
    """
    return planar_from_grasps6d(grasps6d_from_dgcan_rects(rects, camera), camera)


def planar_to_dgcan_rects(planar: PlanarGrasps, camera: CameraIntrinsics) -> npt.NDArray[np.float64]:
    """DGCAN 8-column rects (depth column in millimetres) that decode back to these grasps.

    Returns
    -------
    (n, 8) float64
    """
    _check_planar_for_rects(planar, "a DGCAN rect")
    g = planar_to_grasps6d(planar, camera, grasp_depth=GRASPNETAPI_GRASP_DEPTH)
    center, open_point, height_px, _ = _grasps6d_to_rects(g, camera)
    return np.concatenate(
        [
            center,
            open_point,
            height_px[:, None],
            planar.score[:, None],
            planar.object_id[:, None].astype(np.float64),
            (planar.d * 1000.0)[:, None],
        ],
        axis=1,
    )
