"""graspnet_planar.scoring.evaluator: the vectorised steps against graspnetAPI's per-grasp code."""

from __future__ import annotations

import numpy as np
from helpers import random_rotations

from graspnet_planar.conversions import top_down_rotation
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.collision import PointCollisionChecker
from graspnet_planar.scoring.evaluator import _near_grippers, _near_union_box, dexnet_frame, transform_points


def _dexnet_frame_loop(rotation, translation, depth, pose):
    """``collision_detection``'s lines, one grasp at a time (graspnetAPI 1.2.11, eval_utils.py)."""
    centers, axes = [], []
    for g in range(len(rotation)):
        center = np.array([depth[g], 0, 0]).reshape([3, 1])
        center = np.dot(rotation[g], center).reshape([3])
        center = (center + translation[g]).reshape([1, 3])
        centers.append(transform_points(center, np.linalg.inv(pose)).reshape([3]))
        axes.append(np.dot(pose[:3, :3].T, rotation[g])[:, 1])
    return np.array(centers), np.array(axes)


def test_dexnet_frame_is_bitwise_the_per_grasp_loop(rng):
    for trial in range(40):
        n = 300
        pose = np.eye(4, dtype=np.float32)
        pose[:3, :3] = random_rotations(rng, 1)[0].astype(np.float32)
        pose[:3, 3] = (rng.normal(size=3) * 0.3).astype(np.float32)
        rotation = top_down_rotation(rng.uniform(-np.pi / 2, np.pi / 2, n)) if trial % 2 else random_rotations(rng, n)
        translation = rng.normal(size=(n, 3)) * 0.3
        depth = rng.uniform(0.005, 0.04, n)
        ours = dexnet_frame(rotation, translation, depth, pose)
        theirs = _dexnet_frame_loop(rotation, translation, depth, pose)
        np.testing.assert_array_equal(ours[0], theirs[0])
        np.testing.assert_array_equal(ours[1], theirs[1])


def test_dexnet_frame_of_several_objects_is_bitwise_the_per_grasp_loop(rng):
    """One call for the grasps of k objects (each with its pose) gives graspnetAPI's per-grasp bits."""
    k, n = 7, 400
    poses = np.tile(np.eye(4, dtype=np.float32), (k, 1, 1))
    poses[:, :3, :3] = random_rotations(rng, k).astype(np.float32)
    poses[:, :3, 3] = (rng.normal(size=(k, 3)) * 0.3).astype(np.float32)
    object_index = rng.integers(0, k - 1, n)  # object k-1 has no grasp
    rotation = random_rotations(rng, n)
    rotation[::2] = top_down_rotation(rng.uniform(-np.pi / 2, np.pi / 2, n))[::2]
    translation = rng.normal(size=(n, 3)) * 0.3
    depth = rng.uniform(0.005, 0.04, n)
    centers, axes = dexnet_frame(rotation, translation, depth, poses, object_index)
    for i in range(k - 1):
        rows = object_index == i
        theirs = _dexnet_frame_loop(rotation[rows], translation[rows], depth[rows], poses[i])
        np.testing.assert_array_equal(centers[rows], theirs[0])
        np.testing.assert_array_equal(axes[rows], theirs[1])


def test_thinning_keeps_every_point_of_every_region(rng):
    """Points dropped by either thinning lie in no region: the collision and empty verdicts agree."""
    gripper = GripperSpec()
    n = 200
    grasps = Grasps6D(
        rotation=random_rotations(rng, n), translation=rng.uniform(-0.05, 0.05, (n, 3)),
        width=rng.uniform(0.0, 0.1, n), depth=rng.uniform(0.005, 0.04, n),
    )  # fmt: skip
    points = rng.uniform(-0.15, 0.15, (20000, 3))
    full = PointCollisionChecker(points, gripper, empty_threshold=3).check(grasps)
    union = _near_union_box(points, grasps, gripper)
    assert 0 < union.sum() < len(points)
    thinned = PointCollisionChecker(points[union], gripper, empty_threshold=3).check(grasps)
    np.testing.assert_array_equal(thinned.collision, full.collision)
    np.testing.assert_array_equal(thinned.empty, full.empty)
    few = grasps[:10]
    near = _near_grippers(points, few, gripper)
    assert near.sum() < union.sum()
    expected = PointCollisionChecker(points, gripper, empty_threshold=3).check(few)
    got = PointCollisionChecker(points[near], gripper, empty_threshold=3).check(few)
    np.testing.assert_array_equal(got.collision, expected.collision)
    np.testing.assert_array_equal(got.empty, expected.empty)
    assert expected.collision.any() and (~expected.empty).any()
