"""DGCAN-CD's model-free collision filter: a slow transcription of graspnet-baseline's detector, and
hand-made scenes (a table and a box seen from above)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.errors import GraspArrayError, GraspnetPlanarError
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.collision import voxel_down_sample
from model_zoo.collision_filter import collision_free, collision_ious, depth_point_cloud

CAMERA = CameraIntrinsics(200.0, 200.0, 79.5, 59.5, 160, 120, 1000.0, "test")


def slow_mfcd_iou(
    grasp: np.ndarray,
    points: np.ndarray,
    *,
    finger_length: float,
    finger_width: float,
    approach_dist: float,
    voxel_size: float,
    grasp_depth: float = 0.02,
) -> float:
    """graspnet-baseline's ModelFreeCollisionDetector for one top-down grasp, point by point, written
    from its definition: fingers ``(depth − finger_length, depth)``, a bottom ``finger_width`` thick
    behind them, a shifting volume ``approach_dist`` behind that."""
    u, v, d, w, h, theta = grasp[:6]
    width, height = w * d / CAMERA.fx, h * d / CAMERA.fx
    tip = np.array([(u - CAMERA.cx) * d / CAMERA.fx, (v - CAMERA.cy) * d / CAMERA.fy, d])
    origin = tip - grasp_depth * np.array([0.0, 0.0, 1.0])
    approach = np.array([0.0, 0.0, 1.0])
    closing = np.array([math.cos(theta), math.sin(theta), 0.0])
    third = np.cross(approach, closing)
    approach_dist = max(approach_dist, finger_width)
    count = 0
    for p in points:
        x, y, z = (p - origin) @ approach, (p - origin) @ closing, (p - origin) @ third
        if not (-height / 2 < z < height / 2):
            continue
        in_fingers = grasp_depth - finger_length < x < grasp_depth
        left = in_fingers and -(width / 2 + finger_width) < y < -width / 2
        right = in_fingers and width / 2 < y < width / 2 + finger_width
        across = -(width / 2 + finger_width) < y < width / 2 + finger_width
        bottom = across and grasp_depth - finger_length - finger_width < x <= grasp_depth - finger_length
        shifting = across and (
            grasp_depth - finger_length - finger_width - approach_dist < x <= grasp_depth - finger_length - finger_width
        )
        count += left or right or bottom or shifting
    volume = (
        2 * height * finger_length * finger_width
        + height * (width + 2 * finger_width) * finger_width
        + height * (width + 2 * finger_width) * approach_dist
    )
    return count / (volume / voxel_size**3 + 1e-6)


def _random_case(rng, n_grasps: int = 25, n_points: int = 3000):
    grasps = np.stack(
        [
            rng.uniform(30, 130, n_grasps),
            rng.uniform(20, 100, n_grasps),
            rng.uniform(0.45, 0.6, n_grasps),
            rng.uniform(5, 40, n_grasps),
            rng.uniform(3, 12, n_grasps),
            rng.uniform(-math.pi / 2, math.pi / 2, n_grasps),
            rng.random(n_grasps),
        ],
        axis=1,
    )
    centre = CAMERA.back_project([[80.0, 60.0]], [0.5])[0]
    points = centre + rng.uniform([-0.15, -0.12, -0.12], [0.15, 0.12, 0.12], (n_points, 3))
    return grasps, points


@pytest.mark.parametrize(
    ("gripper", "finger_length"),
    [(GripperSpec(), 0.04), (GripperSpec.graspnet_baseline_detector(), 0.06)],  # ours; graspnet-baseline's geometry
)
def test_ious_equal_the_slow_transcription(rng, gripper, finger_length):
    grasps, points = _random_case(rng)
    fast = collision_ious(grasps, points, CAMERA, gripper=gripper, voxel_size=0.01, approach_dist=0.05)
    slow = [
        slow_mfcd_iou(g, points, finger_length=finger_length, finger_width=0.01, approach_dist=0.05, voxel_size=0.01)
        for g in grasps
    ]
    np.testing.assert_allclose(fast, slow, rtol=1e-9, atol=1e-12)
    assert (np.asarray(slow) > 0).sum() >= 5  # the case exercises the counting, not only zeros


def _table_and_box() -> np.ndarray:
    """Depth image: a table at 0.6 m, a 6 cm wide box whose top is at 0.5 m, centred in the image."""
    depth = np.full((120, 160), 0.6)
    v, u = np.mgrid[0:120, 0:160]
    x = (u - CAMERA.cx) * 0.5 / CAMERA.fx
    y = (v - CAMERA.cy) * 0.5 / CAMERA.fy
    depth[(np.abs(x) < 0.03) & (np.abs(y) < 0.03)] = 0.5
    depth[::9, ::11] = 0.0  # sensor dropouts
    return depth


def _grasp(width_m: float, fingertip_depth: float, theta: float = 0.0, u: float = 79.5, v: float = 59.5) -> list[float]:
    w_px = width_m * CAMERA.fx / fingertip_depth
    h_px = GripperSpec().finger_height * CAMERA.fx / fingertip_depth
    return [u, v, fingertip_depth, w_px, h_px, theta, 1.0]


def test_hand_made_scene():
    depth = _table_and_box()
    grasps = np.array(
        [
            _grasp(0.09, 0.52),  # fingers beside the 6 cm box, tips 2 cm below its top: free
            _grasp(0.09, 0.52, theta=0.7),  # the same, turned: the box corners stay between the fingers
            _grasp(0.04, 0.52),  # a 4 cm opening: the fingers land on the box top
            _grasp(0.09, 0.56, u=20.0, v=20.0),  # over the bare table, tips 4 cm above it: free
            _grasp(0.09, 0.62, u=20.0, v=20.0),  # tips 2 cm into the table: collision
            _grasp(0.09, 0.45),  # tips 5 cm above the box top, palm and sweep in the air: free
        ]
    )
    free = collision_free(grasps, depth, CAMERA)
    assert free.tolist() == [True, True, False, True, False, True]


def test_the_approach_sweep_behind_the_palm():
    depth = _table_and_box()
    # beside the box (axis 6 cm from its centre), tips 1 cm above the table: fingers and palm are clear,
    # but the 5 cm the palm sweeps through on its way down pass through the box top's edge
    u = CAMERA.cx + CAMERA.fx * 0.06 / 0.59
    g = np.array([_grasp(0.09, 0.59, u=u)])
    assert collision_free(g, depth, CAMERA).tolist() == [False]
    assert collision_free(g, depth, CAMERA, approach_dist=0.0).tolist() == [True]  # → one finger thickness


def test_palm_touching_a_box_collides():
    depth = _table_and_box()
    # a wide grasp centred on the box with the tips 4.5 cm below its top: the palm (2–3 cm behind the
    # grasp point, i.e. 0.5–1.5 cm below the fingertip start) sits in the box top
    assert collision_free(np.array([_grasp(0.09, 0.545)]), depth, CAMERA).tolist() == [False]


def test_threshold_and_voxel_size_are_graspnet_baselines():
    depth = _table_and_box()
    g = np.array([_grasp(0.09, 0.605, u=20.0, v=20.0)])  # tips 5 mm into the table: a few points only
    cloud = voxel_down_sample(depth_point_cloud(depth, CAMERA), 0.01)
    iou = collision_ious(g, cloud, CAMERA)[0]
    assert 0.0 < iou
    assert collision_free(g, depth, CAMERA, collision_thresh=iou + 1e-9).tolist() == [True]
    assert collision_free(g, depth, CAMERA, collision_thresh=iou - 1e-9).tolist() == [False]


def test_point_cloud_and_edge_cases():
    depth = _table_and_box()
    cloud = depth_point_cloud(depth, CAMERA)
    assert cloud.shape == (int((depth > 0).sum()), 3)
    np.testing.assert_allclose(CAMERA.project(cloud), np.argwhere(depth > 0)[:, ::-1], atol=1e-9)
    assert collision_free(np.zeros((0, 7)), depth, CAMERA).shape == (0,)
    assert collision_free(np.array([_grasp(0.09, 0.62)]), np.zeros_like(depth), CAMERA).tolist() == [True]
    with pytest.raises(GraspArrayError, match="160x120"):
        collision_free(np.array([_grasp(0.09, 0.5)]), depth[:, :100], CAMERA)
    with pytest.raises(GraspArrayError, match=r"\(N, 7\)"):
        collision_free(np.zeros((3, 6)), depth, CAMERA)
    bad = np.array([_grasp(0.09, 0.5), _grasp(0.09, 0.5)])
    bad[1, 3] = np.nan
    with pytest.raises(GraspArrayError, match="row 1"):
        collision_free(bad, depth, CAMERA)
    behind = np.array([_grasp(0.09, 0.5)])
    behind[0, 2] = -0.1
    with pytest.raises(GraspnetPlanarError):
        collision_free(behind, depth, CAMERA)
