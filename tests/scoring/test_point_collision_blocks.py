"""The point model's blocked KD-tree path against the pair-by-pair path it replaced.

``PointCollisionChecker.check`` sorts grasps into blocks, asks the KD-tree once per block and crops
the candidates to the box around the block's grippers in the frame of one of them. That must keep
every (grasp, point) pair the evaluator counts, and judge each pair with the same floating-point
operations. The reference here is the previous implementation, kept verbatim: one bounding-sphere
ball query per grasp, then ``(p − t) · R[:, axis]`` pair by pair.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial import cKDTree

from graspnet_planar.conversions import top_down_rotation
from graspnet_planar.geometry.points import table_slab_points
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.collision import PointCollisionChecker

GRIPPER = GripperSpec()


def previous_check(points, grasps, gripper=GRIPPER, approach_sweep=False, chunk_size=512):
    """(n,) collision and (n,) closing-region counts, as the per-grasp ball-query path computed them."""
    n = len(grasps)
    tree = cKDTree(points)
    collision, inner = np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64)
    for start in range(0, n, chunk_size):
        part = grasps[start : start + chunk_size]
        collision[start : start + len(part)], inner[start : start + len(part)] = _previous_chunk(
            points, tree, part, gripper, approach_sweep
        )
    return collision, inner


def _previous_chunk(points, tree, grasps, spec, approach_sweep):
    n = len(grasps)
    rotation, translation = grasps.rotation, grasps.translation
    width, depth = grasps.width, grasps.depth
    half_height = spec.finger_height / 2.0
    finger_back = -spec.finger_base
    palm_back = spec.palm_back
    sweep_back = palm_back - spec.approach_sweep
    inner_y = width / 2.0
    outer_y = width / 2.0 + spec.finger_thickness
    back = sweep_back if approach_sweep else palm_back
    front = np.maximum(depth, finger_back)
    center_local = np.zeros((n, 3))
    center_local[:, 0] = (back + front) / 2.0
    radius = np.sqrt(((front - back) / 2.0) ** 2 + outer_y**2 + half_height**2)
    radius = radius * (1.0 + 1e-9) + 1e-12
    center = translation + np.einsum("nij,nj->ni", rotation, center_local)
    neighbours = tree.query_ball_point(center, radius, return_sorted=False)
    lengths = np.fromiter((len(a) for a in neighbours), dtype=np.int64, count=n)
    if lengths.sum() == 0:
        return np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64)
    point_index = np.fromiter(itertools.chain.from_iterable(neighbours), dtype=np.int64, count=int(lengths.sum()))
    grasp_index = np.repeat(np.arange(n), lengths)
    rel = points[point_index] - translation[grasp_index]

    def coordinate(axis):
        col = rotation[:, :, axis][grasp_index]
        return rel[:, 0] * col[:, 0] + rel[:, 1] * col[:, 1] + rel[:, 2] * col[:, 2]

    z = coordinate(2)
    slab = (z > -half_height) & (z < half_height)
    grasp_index, rel = grasp_index[slab], rel[slab]
    x, y = coordinate(0), coordinate(1)
    d = depth[grasp_index]
    iy = inner_y[grasp_index]
    oy = outer_y[grasp_index]
    along_fingers = (x > finger_back) & (x < d)
    left = along_fingers & (y > -oy) & (y < -iy)
    right = along_fingers & (y < oy) & (y > iy)
    across = (y > -oy) & (y < oy)
    palm = (x > palm_back) & (x < finger_back) & across
    hits = left | right | palm
    if approach_sweep:
        hits |= (x > sweep_back) & (x < palm_back) & across
    inside = along_fingers & (y >= -iy) & (y <= iy)
    return np.bincount(grasp_index[hits], minlength=n) > 0, np.bincount(grasp_index[inside], minlength=n)


def assert_same_as_previous(points, grasps, *, approach_sweep=False, chunk_sizes=(1, 7, 32, 500)):
    want_collision, want_inner = previous_check(points, grasps, approach_sweep=approach_sweep)
    # the counts are compared through the empty rule at thresholds around every count that occurs
    thresholds = sorted({0, 1, *want_inner.tolist(), *(want_inner + 1).tolist()})[:12]
    for chunk_size in chunk_sizes:
        for threshold in thresholds:
            got = PointCollisionChecker(
                points, approach_sweep=approach_sweep, empty_threshold=threshold, chunk_size=chunk_size
            ).check(grasps)
            assert np.array_equal(got.collision, want_collision), (chunk_size, threshold)
            assert np.array_equal(got.empty, want_inner < threshold), (chunk_size, threshold)
            if chunk_size != chunk_sizes[-1]:
                break  # one threshold is enough for the other block sizes
    return want_collision, want_inner


def evaluator_like_scene(rng, n_grasps):
    """Voxelised object points on a table slab (camera frame, table 0.6 m ahead), and top-down
    grasps as the planar round trip makes them: many share a grasp point, θ rounded through float32."""
    blob = rng.normal(size=(4000, 3))
    blob *= (0.05 * rng.random(4000) ** 0.3 / np.linalg.norm(blob, axis=1))[:, None]
    model = np.unique(np.round(blob / 0.008) * 0.008, axis=0) + np.array([0.01, -0.02, 0.55])
    table_pose = np.eye(4)
    table_pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    table_pose[2, 3] = 0.6
    slab = table_slab_points(pose=table_pose)
    slab = slab[np.all(np.abs(slab[:, :2] - model[:, :2].mean(axis=0)) < 0.12, axis=1)]
    points = np.concatenate([model, slab])
    sites = model[rng.integers(0, len(model), n_grasps // 6)] + rng.normal(scale=0.005, size=(n_grasps // 6, 3))
    site = rng.integers(0, len(sites), n_grasps)
    theta = rng.uniform(-np.pi / 2, np.pi / 2, n_grasps).astype(np.float32).astype(np.float64)
    width = rng.choice([0.0, 0.02, 0.05, 0.08, 0.1, rng.uniform(0, 0.1)], n_grasps)
    grasps = Grasps6D(
        rotation=top_down_rotation(theta),
        translation=sites[site] - np.array([0.0, 0.0, 0.02]),
        width=width,
        depth=np.full(n_grasps, 0.02),
    )
    return points, grasps


def random_rotations(rng, n):
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 2] *= -1
    return q


def face_points(grasps, gripper=GRIPPER, approach_sweep=False):
    """Scene points on every region boundary of every grasp: each combination of the boundary
    values (and one inner value) along the gripper's three axes, taken to the scene frame."""
    back = gripper.palm_back - gripper.approach_sweep
    out = []
    for i in range(len(grasps)):
        w, d = grasps.width[i], grasps.depth[i]
        hh = gripper.finger_height / 2.0
        xs = [back, gripper.palm_back, -gripper.finger_base, d, 0.5 * (d - gripper.finger_base), -0.025]
        ys = [w / 2.0 + gripper.finger_thickness, w / 2.0, 0.0, w / 2.0 + gripper.finger_thickness / 2.0]
        ys = ys + [-y for y in ys]
        zs = [hh, -hh, 0.0, hh / 2.0]
        local = np.array(list(itertools.product(xs if approach_sweep else xs[1:], ys, zs)))
        out.append(grasps.translation[i] + local @ grasps.rotation[i].T)
    return np.concatenate(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_top_down_round_trip_grasps_on_a_table_scene(seed):
    rng = np.random.default_rng(seed)
    points, grasps = evaluator_like_scene(rng, 900)
    collision, inner = assert_same_as_previous(points, grasps)
    # the scene exercises every outcome: collisions, free grasps, empty and full closing regions
    assert 0.1 < collision.mean() < 0.95 and (inner == 0).any() and (inner >= 10).any()


def test_points_exactly_on_region_faces():
    rng = np.random.default_rng(3)
    _, top_down = evaluator_like_scene(rng, 60)
    general = Grasps6D(
        rotation=random_rotations(rng, 40),
        translation=rng.uniform(-0.05, 0.05, (40, 3)),
        width=rng.choice([0.0, 0.04, 0.1], 40),
        depth=rng.choice([0.01, 0.02, 0.04], 40),
    )
    axis_aligned = Grasps6D(
        rotation=np.broadcast_to(np.eye(3), (10, 3, 3)),
        translation=rng.choice([-0.02, 0.0, 0.02], (10, 3)),
        width=rng.choice([0.02, 0.05], 10),
        depth=np.full(10, 0.03),
    )
    for grasps in (top_down, general, axis_aligned):
        for sweep in (False, True):
            points = face_points(grasps, approach_sweep=sweep)
            collision, inner = assert_same_as_previous(points, grasps, approach_sweep=sweep, chunk_sizes=(1, 32))
            assert collision.any() and (inner > 0).any()


def test_general_rotations_and_float32_rotations():
    rng = np.random.default_rng(4)
    points = np.concatenate(
        [rng.uniform(-0.1, 0.1, (300, 3)), np.round(rng.uniform(-0.1, 0.1, (200, 3)) / 0.008) * 0.008]
    )
    for rotation in (random_rotations(rng, 400), random_rotations(rng, 400).astype(np.float32).astype(np.float64)):
        grasps = Grasps6D(
            rotation=rotation,
            translation=rng.uniform(-0.06, 0.06, (400, 3)),
            width=rng.uniform(0.0, 0.1, 400),
            depth=rng.choice([0.01, 0.02, 0.03, 0.04], 400),
        )
        for sweep in (False, True):
            collision, _ = assert_same_as_previous(points, grasps, approach_sweep=sweep, chunk_sizes=(5, 32))
            assert 0.2 < collision.mean() < 1.0


def test_grasps_far_from_every_point_and_deep_fingers():
    points = np.random.default_rng(5).uniform(-0.05, 0.05, (500, 3))
    grasps = Grasps6D(
        rotation=np.broadcast_to(np.eye(3), (4, 3, 3)),
        translation=[[5.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-0.3, 0.0, 0.0], [0.0, 3.0, 0.0]],
        width=[0.05, 0.05, 0.05, 0.05],
        depth=[0.02, 0.02, 0.5, 1e6],
    )
    collision, inner = assert_same_as_previous(points, grasps, chunk_sizes=(1, 4))
    assert collision.tolist() == [False, True, True, False] and inner[0] == 0 and inner[2] > 0


def test_blocks_too_large_for_one_pass_are_split(monkeypatch):
    import graspnet_planar.scoring.collision.points as points_module

    rng = np.random.default_rng(6)
    points, grasps = evaluator_like_scene(rng, 300)
    want = previous_check(points, grasps)
    monkeypatch.setattr(points_module, "_MAX_PAIRS", 500)
    got = PointCollisionChecker(points, empty_threshold=10, chunk_size=300).check(grasps)
    assert np.array_equal(got.collision, want[0]) and np.array_equal(got.empty, want[1] < 10)
