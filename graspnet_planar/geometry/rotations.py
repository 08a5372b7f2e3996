"""Rotations and rigid transforms (numpy only)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import GeometryError, RotationError

__all__ = [
    "ROTATION_TOLERANCE",
    "check_pose",
    "check_rotations",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "rigid_inverse",
    "transform_points",
]

#: Largest accepted ``max |RᵀR − I|`` of a grasp rotation. float32 storage of a rotation costs
#: ~1e-7; graspnetAPI's own evaluation crashes beyond 1e-5 ("Illegal grasp axis").
ROTATION_TOLERANCE = 1e-5


def quaternion_to_matrix(quaternion: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Rotation matrices from quaternions ``(w, x, y, z)`` (w first, as transforms3d and GraspNet's XML).

    Non-unit quaternions are normalised (as transforms3d's ``quat2mat`` does); a zero quaternion
    gives the identity.

    Parameters
    ----------
    quaternion : (..., 4) float

    Returns
    -------
    (..., 3, 3) float64
    """
    q = np.asarray(quaternion, dtype=np.float64)
    w, x, y, z = np.moveaxis(q, -1, 0)
    n = w * w + x * x + y * y + z * z
    s = np.where(n > np.finfo(np.float64).eps, 2.0 / np.where(n == 0, 1.0, n), 0.0)
    wx, wy, wz = s * w * x, s * w * y, s * w * z
    xx, xy, xz = s * x * x, s * x * y, s * x * z
    yy, yz, zz = s * y * y, s * y * z, s * z * z
    rows = [
        [1.0 - (yy + zz), xy - wz, xz + wy],
        [xy + wz, 1.0 - (xx + zz), yz - wx],
        [xz - wy, yz + wx, 1.0 - (xx + yy)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quaternion(matrix: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Unit quaternions ``(w, x, y, z)`` with ``w ≥ 0`` from rotation matrices (Shepperd's method).

    Vectorised: each matrix takes the branch of its largest of ``trace, r00, r11, r22``, so the
    square root is never taken of a small number (robust near 180° turns).

    Parameters
    ----------
    matrix : (..., 3, 3) float
        Proper rotations.

    Returns
    -------
    (..., 4) float64
    """
    m = np.asarray(matrix, dtype=np.float64)
    r = m.reshape(-1, 3, 3)
    n = r.shape[0]
    trace = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    choice = np.argmax(np.stack([trace, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1), axis=1)
    q = np.empty((n, 4))
    sel = choice == 0
    if sel.any():
        a = r[sel]
        s = np.sqrt(1.0 + trace[sel]) * 2.0
        q[sel] = np.stack(
            [0.25 * s, (a[:, 2, 1] - a[:, 1, 2]) / s, (a[:, 0, 2] - a[:, 2, 0]) / s, (a[:, 1, 0] - a[:, 0, 1]) / s],
            axis=1,
        )
    for axis in range(3):
        sel = choice == axis + 1
        if not sel.any():
            continue
        a = r[sel]
        i, j, k = axis, (axis + 1) % 3, (axis + 2) % 3
        s = np.sqrt(1.0 + a[:, i, i] - a[:, j, j] - a[:, k, k]) * 2.0
        out = np.empty((a.shape[0], 4))
        out[:, 0] = (a[:, k, j] - a[:, j, k]) / s
        out[:, 1 + i] = 0.25 * s
        out[:, 1 + j] = (a[:, j, i] + a[:, i, j]) / s
        out[:, 1 + k] = (a[:, k, i] + a[:, i, k]) / s
        q[sel] = out
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(*m.shape[:-2], 4)


def rigid_inverse(transform: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Inverse of rigid 4×4 transforms (``Rᵀ``, ``−Rᵀt``), exact for proper rotations.

    Parameters
    ----------
    transform : (..., 4, 4) float
    """
    t = np.asarray(transform, dtype=np.float64)
    out = np.zeros_like(t)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(points: npt.ArrayLike, transform: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Apply a 4×4 transform to points.

    Parameters
    ----------
    points : (n, 3) float
    transform : (4, 4) float

    Returns
    -------
    (n, 3) float64
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(transform, dtype=np.float64)
    return p @ t[:3, :3].T + t[:3, 3]


def check_rotations(rotation: npt.NDArray[np.float64], tolerance: float = ROTATION_TOLERANCE) -> None:
    """Raise :class:`RotationError` unless every matrix is orthonormal and right-handed.

    Parameters
    ----------
    rotation : (n, 3, 3) float
        Rotation matrices whose columns are the gripper axes.
    tolerance : float
        Largest accepted ``max |RᵀR − I|``.
    """
    if rotation.shape[0] == 0:
        return
    gram = np.einsum("nji,njk->nik", rotation, rotation)
    deviation = np.abs(gram - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(rotation)
    bad = np.flatnonzero((deviation > tolerance) | (det <= 0))
    if bad.size:
        shown = ", ".join(str(i) for i in bad[:10]) + (" ..." if bad.size > 10 else "")
        worst = int(bad[np.argmax(deviation[bad])])
        raise RotationError(
            f"{bad.size} of {rotation.shape[0]} rotations are not proper orthonormal matrices "
            f"(rows {shown}; row {worst}: max |RᵀR − I| = {deviation[worst]:.3g}, det = {det[worst]:.6g}; "
            f"tolerance {tolerance:g})"
        )


def check_pose(pose: npt.ArrayLike, what: str, *, tolerance: float = 1e-6) -> npt.NDArray[np.float64]:
    """Validate a rigid 4×4 transform and return it as a read-only float64 array.

    Parameters
    ----------
    pose : (4, 4) float
        Homogeneous rigid transform.
    what : str
        Name used in the error message.
    tolerance : float
        Largest accepted ``max |RᵀR − I|`` of the rotation.
    """
    t = np.array(pose, dtype=np.float64, copy=True)
    if t.shape != (4, 4):
        raise GeometryError(f"{what}: pose must be 4x4, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise GeometryError(f"{what}: pose holds NaN or infinity")
    if np.abs(t[3] - (0.0, 0.0, 0.0, 1.0)).max() > 1e-9:
        raise GeometryError(f"{what}: not a rigid transform (last row must be [0, 0, 0, 1], got {t[3].tolist()})")
    try:
        check_rotations(t[None, :3, :3], tolerance)
    except RotationError as exc:
        raise GeometryError(f"{what}: not a rigid transform, the rotation is not proper ({exc})") from exc
    t.setflags(write=False)
    return t
