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


# ---------------------------------------------------------------------------------------------
# collide_objects: the whole view's collision test in one pass against collide_object per object


def _several_objects_scene(rng, n_objects=6, grasps_per_object=7):
    """Voxelised blobs on a table slab (camera frame), grasps assigned to each blob, and scene
    points placed exactly on region faces of some grasps; one object keeps no grasp."""
    from test_point_collision_blocks import face_points

    from graspnet_planar.geometry.points import table_slab_points

    centres = np.array([0.0, 0.0, 0.55]) + rng.uniform(-0.12, 0.12, (n_objects, 3)) * np.array([1.0, 1.0, 0.1])
    posed = []
    for centre in centres:
        blob = rng.normal(size=(600, 3))
        blob *= (0.03 * rng.random(600) ** 0.3 / np.linalg.norm(blob, axis=1))[:, None]
        posed.append(np.unique(np.round(blob / 0.008) * 0.008, axis=0) + np.round(centre / 0.008) * 0.008)
    table_pose = np.eye(4)
    table_pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    table_pose[2, 3] = 0.6
    table = table_slab_points(pose=table_pose)
    table = table[np.all(np.abs(table[:, :2]) < 0.25, axis=1)]
    parts, owners = [], []
    for i in range(n_objects - 1):  # the last object has no grasp
        m = grasps_per_object + i % 3 - 1
        site = posed[i][rng.integers(0, len(posed[i]), m)] + rng.normal(scale=0.004, size=(m, 3))
        site[m // 2 :] += rng.normal(scale=0.02, size=(m - m // 2, 3)) * np.array([1.0, 1.0, 0.0])  # some off the blob
        theta = rng.uniform(-np.pi / 2, np.pi / 2, m).astype(np.float32).astype(np.float64)
        rotation = top_down_rotation(theta)
        rotation[: m // 3] = random_rotations(rng, m // 3)  # a few general rotations
        parts.append(Grasps6D(
            rotation=rotation,
            translation=site - np.array([0.0, 0.0, 0.02]),
            width=rng.choice([0.0, 0.02, 0.05, 0.1, rng.uniform(0, 0.1)], m),
            depth=rng.choice([0.01, 0.02, 0.03], m),
        ))  # fmt: skip
        owners.append(np.full(m, i))
    grasps = Grasps6D.concatenate(parts)
    object_index = np.concatenate(owners)
    on_faces = face_points(grasps[:: 3])  # boundary values of every region of every third grasp
    scene = np.concatenate([*posed, on_faces])
    return grasps, object_index, posed, scene, table


def _per_object(grasps, object_index, reachable, low, high, scene, table, protocol):
    from graspnet_planar.scoring.evaluator import collide_object

    collision = np.zeros(len(grasps), dtype=bool)
    empty = np.full(len(grasps), protocol.empty_threshold > 0)
    for i in np.unique(object_index).tolist():
        members = np.flatnonzero(object_index == i)
        collision[members], empty[members] = collide_object(
            grasps[members], reachable[members], (low[i], high[i]), scene, table, protocol
        )
    return collision, empty


def _assert_collide_objects_is_per_object(grasps, object_index, reachable, low, high, scene, table):
    import dataclasses

    from graspnet_planar.protocol import GRASPNET_1BILLION_V1
    from graspnet_planar.scoring.evaluator import collide_objects

    outcomes = []
    for threshold in (0, 1, 10, 40):
        protocol = dataclasses.replace(GRASPNET_1BILLION_V1, empty_threshold=threshold)
        want = _per_object(grasps, object_index, reachable, low, high, scene, table, protocol)
        got = collide_objects(grasps, object_index, reachable, low, high, scene, table, protocol)
        np.testing.assert_array_equal(got[0], want[0], err_msg=f"collision, threshold {threshold}")
        np.testing.assert_array_equal(got[1], want[1], err_msg=f"empty, threshold {threshold}")
        outcomes.append(want)
    return outcomes


def test_collide_objects_is_collide_object_per_object(rng):
    from graspnet_planar.protocol import GRASPNET_1BILLION_V1
    from graspnet_planar.scoring.evaluator import _can_reach, gripper_reach

    margin = GRASPNET_1BILLION_V1.crop_margin
    seen = []
    for trial in range(4):
        grasps, object_index, posed, scene, table = _several_objects_scene(rng)
        low = np.array([p.min(axis=0) - margin for p in posed])
        high = np.array([p.max(axis=0) + margin for p in posed])
        if trial == 1:  # one object's box holds no point at all (an empty crop)
            low[1], high[1] = low[1] + 5.0, low[1] + 5.01
        reachable = _can_reach(grasps, gripper_reach(grasps, GRASPNET_1BILLION_V1.gripper),
                               low[object_index], high[object_index])  # fmt: skip
        if trial == 2:  # grasps that do not reach (and one object none of whose grasps does)
            reachable &= rng.random(len(grasps)) < 0.7
            reachable[object_index == 2] = False
        if trial == 3:  # non-finite points lie in no crop (collide_object never sees them)
            scene = np.concatenate([scene, [[np.nan, 0.0, 0.55], [np.inf, 0.0, 0.55], [0.0, -np.inf, 0.55]]])
        outcomes = _assert_collide_objects_is_per_object(grasps, object_index, reachable, low, high, scene, table)
        seen.append(np.stack([outcomes[2][0], ~outcomes[2][0] & outcomes[2][1], ~outcomes[2][0] & ~outcomes[2][1]]))
    # threshold 10: every outcome occurs (collision; free and empty; free and not empty)
    assert np.concatenate(seen, axis=1).any(axis=1).all()


def test_collide_objects_mixes_exhaustive_and_per_object_and_chunks(rng, monkeypatch):
    from graspnet_planar.protocol import GRASPNET_1BILLION_V1
    from graspnet_planar.scoring import evaluator
    from graspnet_planar.scoring.collision import points as points_module

    margin = GRASPNET_1BILLION_V1.crop_margin
    grasps, object_index, posed, scene, table = _several_objects_scene(rng)
    low = np.array([p.min(axis=0) - margin for p in posed])
    high = np.array([p.max(axis=0) + margin for p in posed])
    reachable = np.ones(len(grasps), dtype=bool)
    box = evaluator.in_open_box
    crop_size = [box(scene, low[i], high[i]).sum() + box(table, low[i], high[i]).sum() for i in range(4)]
    sizes = [int(crop_size[i] * (object_index == i).sum()) for i in range(4)]
    # objects over the exhaustive budget take collide_object's thinned paths; the slab pairs are
    # tested in several lists
    monkeypatch.setattr(evaluator, "_EXHAUSTIVE_PAIRS", int(np.median(sizes)))
    monkeypatch.setattr(points_module, "_MAX_GROUPED_PAIRS", 50)
    _assert_collide_objects_is_per_object(grasps, object_index, reachable, low, high, scene, table)
    # objects with more grasps than _THIN_MAX_GRASPS go to collide_object uncropped
    monkeypatch.setattr(evaluator, "_THIN_MAX_GRASPS", int(np.median(np.bincount(object_index))))
    _assert_collide_objects_is_per_object(grasps, object_index, reachable, low, high, scene, table)


def test_count_groups_is_check_of_each_group(rng):
    from test_point_collision_blocks import face_points

    top_down = _several_objects_scene(rng)[0]
    # general rotations, some rounded through float32 (on-face verdicts then hang on the rounding
    # of each coordinate's sum: a sum in another order gives another verdict for some points)
    rotation = random_rotations(rng, 80)
    rotation[::2] = rotation[::2].astype(np.float32).astype(np.float64)
    general = Grasps6D(rotation=rotation, translation=rng.uniform(-0.05, 0.05, (80, 3)),
                       width=rng.choice([0.0, 0.04, 0.1], 80), depth=rng.choice([0.01, 0.02, 0.04], 80))  # fmt: skip
    grasps = Grasps6D.concatenate([top_down, general])
    for sweep in (False, True):
        points = np.concatenate([face_points(grasps, approach_sweep=sweep), rng.uniform(-0.06, 0.06, (500, 3))])
        order = rng.permutation(len(grasps))
        groups = [(order[:5], np.arange(0, len(points), 2)), (order[5:6], np.arange(0)),
                  (order[6:20], rng.permutation(len(points))[: len(points) // 3]),
                  (order[20:], np.arange(len(points)))]  # fmt: skip
        checker = PointCollisionChecker(points, approach_sweep=sweep, empty_threshold=1, exhaustive=True)
        collision, inner = checker.count_groups(grasps, groups)
        for grasp_index, point_index in groups:
            for threshold in (1, 5):
                want = PointCollisionChecker(points[point_index], approach_sweep=sweep, empty_threshold=threshold,
                                             exhaustive=True).check(grasps[grasp_index])  # fmt: skip
                np.testing.assert_array_equal(collision[grasp_index], want.collision)
                np.testing.assert_array_equal(inner[grasp_index] < threshold, want.empty)
        assert collision.any() and (inner > 4).any() and (inner == 0).any()
