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
