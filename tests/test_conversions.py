"""Round trips for every format of the conventions table, plus hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import random_grasps

from graspnet_planar import (
    CameraIntrinsics,
    ConversionError,
    GraspArrayError,
    Grasps6D,
    NonFiniteError,
    PlanarGrasps,
)
from graspnet_planar.conversions import (
    center_depths_from_image,
    grasps6d_from_rows,
    grasps6d_to_rows,
    planar_from_dgcan_rects,
    planar_from_graspnetapi_rects,
    planar_from_grasps6d,
    planar_to_dgcan_rects,
    planar_to_graspnetapi_rects,
    planar_to_grasps6d,
    rects_to_grasps6d,
    top_down_rotation,
)

CAMERAS = [CameraIntrinsics.realsense(), CameraIntrinsics.kinect()]


def random_planar(rng: np.random.Generator, n: int) -> PlanarGrasps:
    return PlanarGrasps(
        u=rng.uniform(0, 1280, n), v=rng.uniform(0, 720, n), d=rng.uniform(0.3, 1.0, n),
        w=rng.uniform(5, 150, n), h=rng.uniform(5, 40, n), theta=rng.uniform(-np.pi, np.pi, n),
        score=rng.uniform(0, 1, n), friction_coefficient=rng.choice([0.2, 0.6, np.nan], n),
        object_id=rng.integers(0, 88, n), source_index=rng.permutation(n),
    )  # fmt: skip


def assert_planar_close(a: PlanarGrasps, b: PlanarGrasps, atol: float = 1e-9) -> None:
    assert len(a) == len(b)
    for name in ("u", "v", "d", "w", "h", "score"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=atol, err_msg=name)
    # θ is compared modulo π (a jaw is symmetric), away from the wrap point
    dtheta = np.angle(np.exp(2j * (a.theta - b.theta))) / 2
    np.testing.assert_allclose(dtheta, 0, atol=atol)
    np.testing.assert_array_equal(a.object_id, b.object_id)


# ------------------------------------------------------------------ 17 columns
def test_graspnet_rows_round_trip(rng):
    g = random_grasps(rng, 50)
    rows = grasps6d_to_rows(g)
    assert rows.shape == (50, 17)
    back = grasps6d_from_rows(rows)
    for name in ("rotation", "translation", "width", "depth", "height", "score", "object_id"):
        np.testing.assert_array_equal(getattr(back, name), getattr(g, name), err_msg=name)
    np.testing.assert_array_equal(grasps6d_to_rows(back), rows)


def test_graspnet_rows_layout():
    # the documented column order, written out by hand
    r = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    row = np.array([[0.9, 0.05, 0.02, 0.03, *r.reshape(-1), 0.1, 0.2, 0.5, 14]])
    g = grasps6d_from_rows(row)
    assert g.score[0] == 0.9 and g.width[0] == 0.05 and g.height[0] == 0.02 and g.depth[0] == 0.03
    np.testing.assert_array_equal(g.rotation[0], r)
    np.testing.assert_array_equal(g.translation[0], [0.1, 0.2, 0.5])
    assert g.object_id[0] == 14 and g.source_index[0] == 0
    assert np.isnan(g.friction_coefficient[0])


def test_graspnet_rows_errors():
    assert len(grasps6d_from_rows(np.zeros((0, 17)))) == 0
    assert grasps6d_to_rows(Grasps6D.empty()).shape == (0, 17)
    with pytest.raises(GraspArrayError, match=r"shape \(n, 17\)"):
        grasps6d_from_rows(np.zeros((3, 16)))
    bad = np.zeros((2, 17))
    bad[:, 4:13] = np.eye(3).reshape(-1)
    bad[1, 14] = np.nan
    with pytest.raises(NonFiniteError, match="row 1, column 14"):
        grasps6d_from_rows(bad)
    bad[1, 14] = 0
    bad[0, 16] = 2.5
    with pytest.raises(GraspArrayError, match="object_id must be integral; row 0"):
        grasps6d_from_rows(bad)


# ------------------------------------------------------------------ planar <-> 6-DoF
def test_top_down_rotation_hand_computed():
    r = top_down_rotation([0.0, np.pi / 2])
    np.testing.assert_allclose(r[0], [[0, 1, 0], [0, 0, 1], [1, 0, 0]], atol=1e-15)
    # θ = 90°: closing along +y (image down), z = x × y = ẑ × ŷ = -x̂
    np.testing.assert_allclose(r[1][:, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(r[1][:, 1], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(r[1][:, 2], [-1, 0, 0], atol=1e-15)


def test_planar_to_6dof_hand_computed():
    cam = CameraIntrinsics(fx=600.0, fy=600.0, cx=320.0, cy=240.0, width=640, height=480)
    p = PlanarGrasps(u=[380.0], v=[240.0], d=[0.6], w=[60.0], h=[20.0], theta=[0.0], score=[0.7])
    g = planar_to_grasps6d(p, cam)
    # fingertip centre at x = (380-320)*0.6/600 = 0.06; grasp point 0.02 above it
    np.testing.assert_allclose(g.translation, [[0.06, 0.0, 0.58]])
    np.testing.assert_allclose(g.fingertip_center, [[0.06, 0.0, 0.6]])
    np.testing.assert_allclose(g.width, [0.06])  # 60 px at 0.6 m with f = 600
    np.testing.assert_allclose(g.height, [0.02])
    np.testing.assert_allclose(g.depth, [0.02])
    np.testing.assert_allclose(g.closing_axis, [[1, 0, 0]], atol=1e-15)
    assert g.score[0] == 0.7


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: c.name)
def test_planar_6dof_round_trip(rng, cam):
    p = random_planar(rng, 200)
    g = planar_to_grasps6d(p, cam)
    back = planar_from_grasps6d(g, cam)
    assert_planar_close(back, p)
    np.testing.assert_array_equal(back.source_index, p.source_index)
    np.testing.assert_array_equal(back.friction_coefficient, p.friction_coefficient)
    # and the other way: top-down 6-DoF -> planar -> 6-DoF, any grasp depth
    g2 = g.replace(depth=rng.uniform(0.01, 0.04, len(g)))
    again = planar_to_grasps6d(planar_from_grasps6d(g2, cam), cam, grasp_depth=0.0)
    np.testing.assert_allclose(again.translation, g2.fingertip_center, atol=1e-12)


def test_planar_from_6dof_rejects_tilted_and_behind(rng):
    cam = CAMERAS[0]
    g = planar_to_grasps6d(random_planar(rng, 5), cam)
    a = np.radians(1.0)
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    rot = g.rotation.copy()
    rot[2] = rx @ rot[2]
    with pytest.raises(ConversionError, match=r"1 of 5 grasps are not top-down \(row 2: approach 1.000°"):
        planar_from_grasps6d(g.replace(rotation=rot), cam)
    t = g.translation.copy()
    t[4, 2] = -1.0
    with pytest.raises(ConversionError, match="behind the camera"):
        planar_from_grasps6d(g.replace(translation=t), cam)
    assert len(planar_from_grasps6d(Grasps6D.empty(), cam)) == 0


def test_off_axis_grasp_keeps_3d_position():
    """The three planar formats project different points: each conversion re-projects."""
    cam = CameraIntrinsics.realsense()
    p = PlanarGrasps(u=[1200.0], v=[650.0], d=[0.5], w=[80.0], h=[30.0], theta=[0.3])
    rects, z = planar_to_graspnetapi_rects(p, cam)
    # graspnetAPI's centre is the grasp point t (2 cm above the fingertips), off-axis by several px
    assert z[0] == pytest.approx(0.48)
    assert abs(rects[0, 0] - 1200.0) > 10
    g = planar_to_grasps6d(p, cam)
    np.testing.assert_allclose(cam.project(g.translation)[0], rects[0, :2], atol=1e-9)


# ------------------------------------------------------------------ graspnetAPI rects
def test_graspnetapi_rect_hand_computed():
    """protocol §2.4: t = (0.05, 0.02, 0.5), w = 0.06 on kinect, read back on a flat 0.5 m image."""
    cam = CameraIntrinsics.kinect()
    rect = np.array([[704.216, 392.8, 664.745, 392.8, 26.3, 0.9, 3]])
    g = rects_to_grasps6d(rect[:, :2], rect[:, 2:4], rect[:, 4], [0.5], cam, score=[0.9], object_id=[3])
    np.testing.assert_allclose(g.translation[0], [0.0521, 0.0208, 0.5], atol=1e-4)
    assert g.width[0] == pytest.approx(0.0625, abs=1e-4)
    assert g.height[0] == pytest.approx(0.0208, abs=1e-4)
    assert g.depth[0] == 0.02
    np.testing.assert_allclose(g.approach_axis[0], [0, 0, 1])
    depth_image = np.full((720, 1280), 500, dtype=np.uint16)
    p = planar_from_graspnetapi_rects(rect, cam, depth_image=depth_image)
    assert p.d[0] == pytest.approx(0.52)
    assert p.score[0] == pytest.approx(0.9) and p.object_id[0] == 3


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: c.name)
def test_graspnetapi_rect_round_trip(rng, cam):
    p = random_planar(rng, 200)
    rects, z = planar_to_graspnetapi_rects(p, cam)
    assert rects.shape == (200, 7)
    np.testing.assert_allclose(z, p.d - 0.02)
    back = planar_from_graspnetapi_rects(rects, cam, center_depth=z)
    assert_planar_close(back, p)
    np.testing.assert_array_equal(back.source_index, np.arange(200))
    # rect -> planar -> rect
    rects2, z2 = planar_to_graspnetapi_rects(back, cam)
    np.testing.assert_allclose(rects2, rects, atol=1e-8)
    np.testing.assert_allclose(z2, z, atol=1e-12)


def test_graspnetapi_rect_depth_from_image_and_drops():
    cam = CameraIntrinsics.realsense()
    depth = np.zeros((720, 1280), dtype=np.uint16)
    depth[100, 200] = 600
    depth[101, 200] = 700
    rects = np.array([
        [200.4, 100.4, 230.0, 100.4, 20.0, 0.5, 1],   # reads depth[100, 200] = 0.6 m
        [200.0, 100.5, 230.0, 100.5, 20.0, 0.5, 1],   # round half to even: row 100
        [200.0, 101.5, 230.0, 101.5, 20.0, 0.5, 1],   # row 102: no depth -> dropped
        [-3.0, 100.0, 30.0, 100.0, 20.0, 0.5, 1],     # outside the image -> no depth -> dropped
        [200.0, 101.0, 200.0, 101.0, 20.0, 0.5, 1],   # zero opening -> dropped
    ])  # fmt: skip
    np.testing.assert_allclose(center_depths_from_image(depth, rects[:, :2], cam), [0.6, 0.6, 0, 0, 0.7])
    p = planar_from_graspnetapi_rects(rects, cam, depth_image=depth)
    assert p.source_index.tolist() == [0, 1]
    np.testing.assert_allclose(p.d, [0.62, 0.62])
    with pytest.raises(ConversionError, match="exactly one"):
        planar_from_graspnetapi_rects(rects, cam)
    with pytest.raises(GraspArrayError, match=r"shape \(n, 7\)"):
        planar_from_graspnetapi_rects(np.zeros((2, 8)), cam, center_depth=[1, 1])
    assert len(planar_from_graspnetapi_rects(np.zeros((0, 7)), cam, center_depth=[])) == 0


# ------------------------------------------------------------------ DGCAN rects
@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: c.name)
def test_dgcan_rect_round_trip(rng, cam):
    p = random_planar(rng, 200)
    rects = planar_to_dgcan_rects(p, cam)
    assert rects.shape == (200, 8)
    np.testing.assert_allclose(rects[:, 7], p.d * 1000.0)
    back = planar_from_dgcan_rects(rects, cam)
    assert_planar_close(back, p)
    np.testing.assert_allclose(planar_to_dgcan_rects(back, cam), rects, atol=1e-8)


def test_dgcan_rect_hand_computed():
    """A rect on the optical axis: centre back-projected at depth − 20 mm."""
    cam = CameraIntrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)
    rects = np.array([[320.0, 240.0, 345.0, 240.0, 10.0, 0.8, 5, 520.0]])
    p = planar_from_dgcan_rects(rects, cam)
    # width = 2 * 25 px * 0.5 m / 500 = 0.05 m; at fingertip depth 0.52 that is 50 px
    assert p.d[0] == pytest.approx(0.52)
    assert p.w[0] == pytest.approx(0.05 * 500 / 0.52)
    assert p.h[0] == pytest.approx(0.01 * 500 / 0.52)
    assert (p.u[0], p.v[0]) == (pytest.approx(320.0), pytest.approx(240.0))
    assert p.theta[0] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ConversionError, match="zero opening"):
        planar_to_dgcan_rects(p.replace(w=[0.0]), cam)
