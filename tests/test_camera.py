from __future__ import annotations

import numpy as np
import pytest

from graspnet_planar import CameraError, CameraIntrinsics


def test_presets_match_graspnet():
    rs = CameraIntrinsics.realsense()
    assert (rs.fx, rs.fy, rs.cx, rs.cy, rs.width, rs.height, rs.depth_scale) == (
        927.17, 927.37, 651.32, 349.62, 1280, 720, 1000.0,
    )  # fmt: skip
    kn = CameraIntrinsics.kinect()
    assert (kn.fx, kn.fy, kn.cx, kn.cy) == (631.55, 631.21, 638.43, 366.50)
    with pytest.raises(CameraError, match="unknown camera 'zed'"):
        CameraIntrinsics.preset("zed")


def test_project_back_project_round_trip():
    cam = CameraIntrinsics.kinect()
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-0.3, 0.3, 50), rng.uniform(-0.2, 0.2, 50), rng.uniform(0.3, 1.0, 50)])
    uv = cam.project(pts)
    np.testing.assert_allclose(cam.back_project(uv, pts[:, 2]), pts, atol=1e-12)
    # the principal point sees the optical axis
    np.testing.assert_allclose(cam.project([[0, 0, 0.7]]), [[cam.cx, cam.cy]])
    # hand-computed: 0.1 m right at 0.5 m depth is fx*0.2 pixels right of cx
    np.testing.assert_allclose(cam.project([[0.1, 0.0, 0.5]]), [[cam.cx + cam.fx * 0.2, cam.cy]])


def test_from_camk(tmp_path):
    k = np.array([[631.5486, 0, 638.4352], [0, 631.2075, 366.4990], [0, 0, 1]])
    path = tmp_path / "camK.npy"
    np.save(path, k)
    cam = CameraIntrinsics.from_camk(path)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (631.5486, 631.2075, 638.4352, 366.4990)
    np.testing.assert_array_equal(cam.matrix, k)
    np.save(path, np.eye(4))
    with pytest.raises(CameraError, match=r"camK.npy: intrinsic matrix must be 3x3"):
        CameraIntrinsics.from_camk(path)
    with pytest.raises(CameraError, match="missing.npy"):
        CameraIntrinsics.from_camk(tmp_path / "missing.npy")
    with pytest.raises(CameraError, match="skew|must be"):
        CameraIntrinsics.from_matrix([[600, 1, 320], [0, 600, 240], [0, 0, 1]])
    with pytest.raises(CameraError, match="fx must be positive"):
        CameraIntrinsics(fx=0, fy=1, cx=0, cy=0)
