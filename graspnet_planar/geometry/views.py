"""The GraspNet-1Billion label grid: 300 approach views × 12 in-plane angles × 4 depths.

A label slot ``(point p, view v, angle a, depth d)`` is the grasp with grasp point ``p`` (object
frame), approach ``−view_v`` (the views point from the object outward, the gripper comes in
against them), in-plane rotation ``a·π/12`` about the approach axis and depth ``(d + 1)·0.01`` m.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = [
    "GRASP_DEPTHS",
    "GRASP_GRID_SHAPE",
    "camera_tilt_deg",
    "fibonacci_views",
    "in_plane_angles",
    "viewpoint_rotations",
]

#: (views, angles, depths) of GraspNet's dense label grid.
GRASP_GRID_SHAPE = (300, 12, 4)

#: The four grasp depths of the label grid, metres.
GRASP_DEPTHS = tuple((d + 1) * 0.01 for d in range(GRASP_GRID_SHAPE[2]))


def in_plane_angles(count: int = GRASP_GRID_SHAPE[1]) -> npt.NDArray[np.float64]:
    """The in-plane angles ``a·π/count`` of the label grid, radians."""
    return np.arange(count) * np.pi / count


def fibonacci_views(count: int = GRASP_GRID_SHAPE[0]) -> npt.NDArray[np.float64]:
    """Unit view directions on a Fibonacci sphere, bit-for-bit as graspnetAPI's ``generate_views``.

    ``z_i = (2i + 1)/N − 1``, ``x_i = √(1 − z²)·cos(2π i φ)``, ``y_i = √(1 − z²)·sin(2π i φ)``,
    ``φ = (√5 − 1)/2``. graspnetAPI evaluates this with ``i`` as float32: ``z`` and ``2πi`` are
    rounded to float32 (numpy ≥ 2 then promotes to float64 when multiplying by φ), which moves the
    last views by up to ~7e-5 rad from the exact lattice. The label grid *is* what graspnetAPI
    decodes, so this function reproduces that arithmetic.

    Returns
    -------
    (count, 3) float64
    """
    i = np.arange(count, dtype=np.float32)
    phi = (np.sqrt(np.float64(5.0)) - 1.0) / 2.0
    z = (2 * i + 1) / count - 1
    ring = np.sqrt(1 - z**2)
    turn = 2 * i * np.float32(np.pi)
    x = ring * np.cos(turn * phi)
    y = ring * np.sin(turn * phi)
    return np.stack([x, y, z], axis=1).astype(np.float64)


def viewpoint_rotations(approach: npt.ArrayLike, angle: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Gripper rotations from approach directions and in-plane angles (graspnetAPI's
    ``batch_viewpoint_params_to_matrix``).

    ``x = approach/|approach|``; ``y = normalise(−x_y, x_x, 0)`` (``(0, 1, 0)`` when x is vertical);
    ``z = x × y``; the result is ``[x y z] · Rx(angle)``.

    Parameters
    ----------
    approach : (n, 3) float
        Approach directions (``−view`` for the label grid).
    angle : (n,) float
        In-plane rotation about the approach axis, radians.

    Returns
    -------
    (n, 3, 3) float64
    """
    x = np.asarray(approach, dtype=np.float64).reshape(-1, 3)
    a = np.asarray(angle, dtype=np.float64).reshape(-1)
    y = np.stack([-x[:, 1], x[:, 0], np.zeros(len(x))], axis=1)
    vertical = np.linalg.norm(y, axis=1) == 0
    y[vertical] = (0.0, 1.0, 0.0)
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    y = y / np.linalg.norm(y, axis=1, keepdims=True)
    z = np.cross(x, y)
    base = np.stack([x, y, z], axis=2)
    c, s = np.cos(a), np.sin(a)
    rx = np.zeros((len(a), 3, 3))
    rx[:, 0, 0] = 1.0
    rx[:, 1, 1], rx[:, 1, 2], rx[:, 2, 1], rx[:, 2, 2] = c, -s, s, c
    return base @ rx


def camera_tilt_deg(camera_to_table: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Angle between each camera's viewing axis (its +z) and the downward table normal, degrees.

    0° is a camera looking straight down at the table (the planar track keeps views under 15°).

    Parameters
    ----------
    camera_to_table : (n, 4, 4) or (4, 4) float
        Camera → table poses (table z up).

    Returns
    -------
    (n,) float64
    """
    poses = np.asarray(camera_to_table, dtype=np.float64).reshape(-1, 4, 4)
    return np.degrees(np.arccos(np.clip(-poses[:, 2, 2], -1.0, 1.0)))
