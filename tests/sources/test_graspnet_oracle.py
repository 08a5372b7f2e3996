"""Parity with graspnetAPI 1.2.11 (the oracle venv): it reads a tree that ``synth`` wrote and
agrees with our reader on images, masks, poses and ``loadGrasp(format='6d')``."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers import oracle_python

from graspnet_planar.conversions import grasps6d_to_rows
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.sources.graspnet import GraspNetDataset

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "tests" / "oracle" / "graspnetapi_read.py"


@pytest.fixture(scope="module")
def oracle_dump(tiny_tree, tmp_path_factory):
    out = {}
    for camera in ("realsense", "kinect"):
        path = tmp_path_factory.mktemp("oracle") / f"{camera}.npz"
        proc = subprocess.run(
            [oracle_python(), str(SCRIPT), str(tiny_tree), str(path), "0", camera, "0", "1"],
            capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-3000:]
        with np.load(path) as npz:
            out[camera] = dict(npz)
    return out


@pytest.mark.parametrize("camera", ["realsense", "kinect"])
@pytest.mark.parametrize("view", [0, 1])
def test_images_and_masks_match(tiny_tree, oracle_dump, camera, view):
    ds = GraspNetDataset(tiny_tree)
    ref = oracle_dump[camera]
    # graspnetAPI's loadRGB converts cv2's BGR to RGB
    np.testing.assert_array_equal(ref[f"rgb_{view}"], ds.rgb(0, camera, view))
    np.testing.assert_array_equal(ref[f"depth_{view}"], ds.depth(0, camera, view))
    np.testing.assert_array_equal(ref[f"mask_{view}"], ds.label(0, camera, view))


@pytest.mark.parametrize("camera", ["realsense", "kinect"])
@pytest.mark.parametrize("view", [0, 1])
def test_poses_match(tiny_tree, oracle_dump, camera, view):
    ann = GraspNetDataset(tiny_tree).annotation(0, camera, view)
    ref = oracle_dump[camera]
    np.testing.assert_array_equal(ref[f"ids_{view}"], ann.object_ids)
    np.testing.assert_allclose(ref[f"poses_{view}"], ann.poses, atol=1e-9)


@pytest.mark.parametrize("camera", ["realsense", "kinect"])
@pytest.mark.parametrize("view", [0, 1])
def test_load_grasp_6d_matches(tiny_tree, oracle_dump, camera, view):
    ours = Grasps6D.concatenate(list(GraspNetDataset(tiny_tree).view_grasps(0, camera, view)))
    theirs = oracle_dump[camera][f"grasps_{view}"]
    assert len(ours) > 50, "the fixture should have positive labels to compare"
    assert theirs.shape == (len(ours), 17)
    np.testing.assert_allclose(grasps6d_to_rows(ours), theirs, atol=2e-6)
