"""Parity of the graspnetAPI rect reader with graspnetAPI 1.2.11 itself (the oracle venv)."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from helpers import REPO, oracle_python

from graspnet_planar import CameraIntrinsics
from graspnet_planar.conversions import center_depths_from_image, rects_to_grasps6d


@pytest.mark.parametrize("camera", ["realsense", "kinect"])
def test_rects_to_6dof_matches_graspnetapi(tmp_path, camera):
    rng = np.random.default_rng(5)
    n = 300
    center = np.column_stack([rng.uniform(50, 1230, n), rng.uniform(50, 670, n)])
    angle = rng.uniform(-np.pi, np.pi, n)
    half = rng.uniform(5, 80, n)
    open_point = center + half[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    rects = np.column_stack([center, open_point, rng.uniform(5, 40, n), rng.uniform(0, 1, n), rng.integers(0, 88, n)])
    rects = rects.astype(np.float32)  # graspnetAPI's RectGraspGroup arrays are float32
    depth = rng.integers(300, 900, (720, 1280)).astype(np.uint16)
    np.savez(tmp_path / "in.npz", rects=rects, depth=depth)
    proc = subprocess.run(
        [oracle_python(), str(REPO / "tests" / "oracle" / "graspnetapi_rects.py"), str(tmp_path / "in.npz"),
         str(tmp_path / "out.npy"), camera],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    theirs = np.load(tmp_path / "out.npy")
    cam = CameraIntrinsics.preset(camera)  # graspnetAPI's hard-coded intrinsics
    r = rects.astype(np.float64)
    ours = rects_to_grasps6d(r[:, :2], r[:, 2:4], r[:, 4], center_depths_from_image(depth, r[:, :2], cam), cam,
                             score=r[:, 5], object_id=np.rint(r[:, 6]).astype(int))  # fmt: skip
    assert theirs.shape == (len(ours), 17)
    np.testing.assert_allclose(ours.score, theirs[:, 0], atol=1e-6)
    np.testing.assert_allclose(ours.width, theirs[:, 1], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(ours.height, theirs[:, 2], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(ours.depth, theirs[:, 3])
    rot = theirs[:, 4:13].reshape(-1, 3, 3)
    np.testing.assert_allclose(ours.rotation[:, :, 0], rot[:, :, 0], atol=1e-6)  # approach = camera +z
    np.testing.assert_allclose(ours.rotation[:, :, 1], rot[:, :, 1], atol=1e-5)  # closing axis
    # graspnetAPI's third axis comes from the back-projected "upper" point: the same axis up to
    # the sign and the fx ≠ fy skew (~1e-4 rad), see docs/conventions.md
    cos = np.abs(np.einsum("ni,ni->n", ours.rotation[:, :, 2], rot[:, :, 2]))
    assert np.all(cos > 1 - 1e-6)
    np.testing.assert_allclose(ours.translation, theirs[:, 13:16], rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(ours.object_id, theirs[:, 16].astype(int))


def _top_down_rows(rng: np.random.Generator, n: int, camera: CameraIntrinsics) -> np.ndarray:
    """(n, 17) top-down 6-DoF grasps in view, every closing-axis direction (θ over the full circle)."""
    from graspnet_planar.conversions import grasps6d_to_rows, top_down_rotation
    from graspnet_planar.grasps import Grasps6D

    z = rng.uniform(0.4, 0.8, n)
    uv = np.column_stack([rng.uniform(100, camera.width - 100, n), rng.uniform(100, camera.height - 100, n)])
    grasps = Grasps6D(
        rotation=top_down_rotation(rng.uniform(-np.pi, np.pi, n)),
        translation=camera.back_project(uv, z),
        width=rng.uniform(0.02, 0.1, n),
        depth=np.full(n, 0.02),
        score=rng.uniform(0, 1, n),
        object_id=rng.integers(0, 88, n),
    )
    return grasps6d_to_rows(grasps)


@pytest.mark.parametrize("fmt", ["graspnetapi-rect", "dgcan-rect"])
def test_rect_submissions_read_as_graspnetapi_reads_its_own_rects(tmp_path, fmt):
    """Rects made by graspnetAPI's ``to_rect_grasp_group`` from real 6-DoF grasps: the scored grasps
    must be graspnetAPI's ``to_grasp_group`` grasps, closing axis included (not turned by 180°)."""
    from benchmark.submission import to_grasps6d

    cam = CameraIntrinsics.preset("realsense")
    rng = np.random.default_rng(11)
    rows = _top_down_rows(rng, 400, cam)
    depth = rng.integers(300, 900, (720, 1280)).astype(np.uint16)
    np.savez(tmp_path / "in.npz", rows=rows, depth=depth)
    proc = subprocess.run(
        [oracle_python(), str(REPO / "tests" / "oracle" / "graspnetapi_rect_round_trip.py"), str(tmp_path / "in.npz"),
         str(tmp_path / "out.npz"), "realsense"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = np.load(tmp_path / "out.npz")
    rects, theirs = out["rects"].astype(np.float64), out["rows"]
    if fmt == "graspnetapi-rect":
        ours = to_grasps6d(rects, fmt, camera_intrinsics=cam, depth_image=depth)
    else:  # DGCAN's rect: the same key points plus the fingertip depth graspnetAPI would use
        surface = center_depths_from_image(depth, rects[:, :2], cam)
        ours = to_grasps6d(np.column_stack([rects, (surface + 0.02) * 1000.0]), fmt, camera_intrinsics=cam)
    assert len(ours) == theirs.shape[0] == len(rows)
    rot = theirs[:, 4:13].reshape(-1, 3, 3)
    np.testing.assert_allclose(ours.rotation[:, :, 0], rot[:, :, 0], atol=1e-6)
    flipped = np.einsum("ni,ni->n", ours.rotation[:, :, 1], rot[:, :, 1]) < 0
    assert flipped.sum() == 0, f"{flipped.sum()} of {len(ours)} closing axes turned by 180°"
    np.testing.assert_allclose(ours.rotation[:, :, 1], rot[:, :, 1], atol=1e-5)
    np.testing.assert_allclose(ours.translation, theirs[:, 13:16], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ours.width, theirs[:, 1], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(ours.score, theirs[:, 0], atol=1e-6)
