"""graspnet_planar.geometry.rotations: the one quaternion routine and the rigid transforms."""

from __future__ import annotations

import numpy as np
import pytest

from graspnet_planar.geometry.rotations import (
    matrix_to_quaternion,
    quaternion_to_matrix,
    rigid_inverse,
    transform_points,
)


def _reference_quaternion(r: np.ndarray) -> np.ndarray:
    """Slow, obviously-correct: the quaternion is the top eigenvector of Bar-Itzhack's 4×4 matrix."""
    k = np.array(
        [
            [r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0], r[0, 2] + r[2, 0], r[2, 1] - r[1, 2]],
            [r[0, 1] + r[1, 0], r[1, 1] - r[0, 0] - r[2, 2], r[1, 2] + r[2, 1], r[0, 2] - r[2, 0]],
            [r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], r[2, 2] - r[0, 0] - r[1, 1], r[1, 0] - r[0, 1]],
            [r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1], r[0, 0] + r[1, 1] + r[2, 2]],
        ]
    )
    vals, vecs = np.linalg.eigh(k)
    x, y, z, w = vecs[:, np.argmax(vals)]
    q = np.array([w, x, y, z])
    return -q if w < 0 else q


def _random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return quaternion_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))


def test_matrix_to_quaternion_matches_the_eigenvector_reference():
    rng = np.random.default_rng(0)
    rotations = _random_rotations(rng, 500)
    # every branch of Shepperd's method, and turns close to 180° where w ≈ 0
    rotations[:4] = [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]
    quats = matrix_to_quaternion(rotations)
    for r, q in zip(rotations, quats, strict=True):
        ref = _reference_quaternion(r)
        if abs(ref[0]) < 1e-12:  # a half turn: q and −q are the same rotation
            ref = ref if np.dot(ref, q) >= 0 else -ref
        np.testing.assert_allclose(q, ref, atol=1e-12)
    assert np.all(quats[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-15)


def test_matrix_to_quaternion_hand_computed_and_shapes():
    # 90° about z: w = cos 45°, z = sin 45°
    rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(matrix_to_quaternion(rz), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)
    stack = np.stack([np.eye(3), rz]).reshape(1, 2, 3, 3)
    assert matrix_to_quaternion(stack).shape == (1, 2, 4)
    np.testing.assert_allclose(quaternion_to_matrix(matrix_to_quaternion(stack)), stack, atol=1e-15)


@pytest.mark.parametrize("seed", [1, 2])
def test_quaternion_round_trip(seed):
    rotations = _random_rotations(np.random.default_rng(seed), 200)
    np.testing.assert_allclose(quaternion_to_matrix(matrix_to_quaternion(rotations)), rotations, atol=1e-14)


def test_transform_points_and_rigid_inverse():
    rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rz, [1.0, 2.0, 3.0]
    np.testing.assert_allclose(transform_points([[1.0, 0, 0]], pose), [[1.0, 3.0, 3.0]])
    back = transform_points(transform_points([[0.3, -0.2, 0.5]], pose), rigid_inverse(pose))
    np.testing.assert_allclose(back, [[0.3, -0.2, 0.5]], atol=1e-15)
