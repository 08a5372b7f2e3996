"""Rotations and rigid transforms (numpy only)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["matrix_to_quaternion", "quaternion_to_matrix", "rigid_inverse", "transform_points"]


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
    """Unit quaternions ``(w, x, y, z)`` with ``w ≥ 0`` from rotation matrices.

    Parameters
    ----------
    matrix : (..., 3, 3) float
        Proper rotations.

    Returns
    -------
    (..., 4) float64
    """
    m = np.asarray(matrix, dtype=np.float64)
    flat = m.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, r in enumerate(flat):
        # symmetric 4x4 whose top eigenvector is the quaternion (Bar-Itzhack), robust near 180°
        k = (
            np.array(
                [
                    [r[0, 0] - r[1, 1] - r[2, 2], 0, 0, 0],
                    [r[0, 1] + r[1, 0], r[1, 1] - r[0, 0] - r[2, 2], 0, 0],
                    [r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], r[2, 2] - r[0, 0] - r[1, 1], 0],
                    [r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1], r[0, 0] + r[1, 1] + r[2, 2]],
                ]
            )
            / 3.0
        )
        vals, vecs = np.linalg.eigh(k, UPLO="L")
        x, y, z, w = vecs[:, np.argmax(vals)]
        q = np.array([w, x, y, z])
        out[i] = -q if w < 0 else q
    return out.reshape(*m.shape[:-2], 4)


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
