"""The prediction recipe: checkpoint → planar-v1 submission that validates and that ``bench score`` scores."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmark.protocol import GRASPNET_PLANAR_V1
from benchmark.score import score_submission
from benchmark.submission import Submission, validate
from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.errors import ConfigError, SourceDataError
from graspnet_planar.executors import make_executor
from graspnet_planar.shards import ShardReader, shard_name
from graspnet_planar.sources.graspnet import GraspNetDataset
from model_zoo.checkpoint import Checkpoint, save_checkpoint
from model_zoo.config import load_zoo_config, recipe_hash
from model_zoo.predict import predict_shards, sanitize_rows, shard_scenes
from model_zoo.registry import MODELS, build_model

from .tiny_model import fixed, tiny

SMALL = ["data.scale=0.125", "data.num_workers=0", "train.device=cpu"]


@pytest.fixture
def registered(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(MODELS, "tiny", tiny)
    monkeypatch.setitem(MODELS, "fixed", fixed)


def weights_file(path: Path, overrides: list[str]) -> Path:
    """An (untrained) checkpoint of a recipe: what predict reads."""
    cfg = load_zoo_config(None, [*SMALL, *overrides])
    model = build_model(cfg)
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    return save_checkpoint(path, Checkpoint(model=state, config=cfg.to_dict(), config_hash=recipe_hash(cfg)))


def test_predict_validates_and_scores(tiny_shards: Path, tiny_tree: Path, tmp_path: Path, registered: None) -> None:
    recipe = ["model.name=tiny", "model.threshold=0.0", "model.top_k=30"]
    weights = weights_file(tmp_path / "model.pt", recipe)
    result = predict_shards(weights, tiny_shards, tmp_path / "pred", camera="realsense", scenes=[0], progress=False)
    assert result.views > 0 and result.grasps > 0 and result.scenes == [0]
    with Submission.open(result.path) as submission:
        assert submission.format == "planar-v1" and submission.meta["camera"] == "realsense"
        assert submission.meta["zoo"]["recipe_hash"] == recipe_hash(load_zoo_config(None, [*SMALL, *recipe]))
        dataset = GraspNetDataset(tiny_tree)
        assert not validate(submission, dataset=dataset, scenes=[0], camera="realsense", protocol=GRASPNET_PLANAR_V1)
        with ShardReader(tiny_shards / shard_name(0, "realsense")) as reader:
            rows = [submission.load_view(0, "realsense", v) for v in reader.view_ids()]
    assert all(r.shape[1] == 7 and len(r) <= 30 for r in rows)
    assert all(np.all(np.diff(r[:, 6]) <= 0) for r in rows)  # best first
    with make_executor("local", jobs=1) as pool:
        report = score_submission(tiny_tree, result.path, camera="realsense", scenes=[0], split="custom",
                                  protocol=GRASPNET_PLANAR_V1, executor=pool)  # fmt: skip
    assert report["protocol"]["name"] == "graspnet-planar-v1"
    assert 0.0 <= report["results"]["AP"] <= 1.0 and report["results"]["views"] == result.views


def test_outputs_are_mapped_to_original_pixels(tiny_shards: Path, tmp_path: Path, registered: None) -> None:
    """Batch pixels at scale 1/8 → u, v, w, h × 8 in the file; d and θ unchanged; the ranking kept."""
    rows = "[[10.0, 5.0, 0.01, 4.0, 2.0, 0.3, 0.9], [20.0, 30.0, 0.0, 6.0, 3.0, -1.0, 0.4]]"
    weights = weights_file(tmp_path / "model.pt", ["model.name=fixed", f"model.rows={rows}"])
    result = predict_shards(weights, tiny_shards, tmp_path / "pred", camera="kinect", progress=False)
    assert result.grasps == 2 * result.views and result.scenes == shard_scenes(tiny_shards)["kinect"]
    with Submission.open(result.path) as submission:
        scene = result.scenes[0]
        with ShardReader(tiny_shards / shard_name(scene, "kinect")) as reader:
            view_id = reader.view_ids()[0]
        got = submission.load_view(scene, "kinect", view_id)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got[:, [0, 1, 3, 4]], [[80, 40, 32, 16], [160, 240, 48, 24]])
    np.testing.assert_allclose(got[:, 5], [0.3, -1.0], atol=1e-6)
    np.testing.assert_allclose(got[:, 6], [0.9, 0.4], atol=1e-6)
    assert np.all((got[:, 2] > 0.1) & (got[:, 2] < 3.0))


def test_rows_the_benchmark_would_reject_are_dropped() -> None:
    k = CameraIntrinsics(900.0, 900.0, 640.0, 360.0, 1280, 720)
    rows = np.array(
        [
            [100, 100, 0.5, 30, 10, 0.0, 0.9],  # fine
            [np.nan, 100, 0.5, 30, 10, 0.0, 0.8],  # non-finite
            [1300, 100, 0.5, 30, 10, 0.0, 0.7],  # outside the image
            [100, 100, 0.05, 30, 10, 0.0, 0.6],  # fingertip depth under 0.1 m
            [100, 100, 0.5, 900, 10, 0.0, 0.5],  # 0.5 m jaw opening
        ]
    )
    kept, dropped = sanitize_rows(rows, k)
    np.testing.assert_array_equal(kept, rows[:1])
    assert dropped == {"non-finite": 1, "centre outside the image": 1, "fingertip depth out of range": 1,
                       "absurd width or height": 1}  # fmt: skip


def test_collision_filter_removes_what_collision_free_rejects(
    tiny_shards: Path, tmp_path: Path, registered: None
) -> None:
    from model_zoo.collision_filter import collision_free

    # the same rectangle at the surface and 6 cm into it
    rows = "[[60.0, 40.0, 0.0, 3.0, 1.0, 0.0, 0.9], [60.0, 40.0, 0.06, 3.0, 1.0, 0.0, 0.8]]"
    weights = weights_file(tmp_path / "model.pt", ["model.name=fixed", f"model.rows={rows}"])
    plain = predict_shards(weights, tiny_shards, tmp_path / "plain", camera="realsense", progress=False)
    filtered = predict_shards(weights, tiny_shards, tmp_path / "cd", camera="realsense", collision_filter=True,
                              progress=False)  # fmt: skip
    assert plain.collisions == 0 and filtered.collisions > 0
    assert filtered.grasps == plain.grasps - filtered.collisions
    with Submission.open(plain.path) as a, Submission.open(filtered.path) as b:
        assert json.loads(json.dumps(b.meta))["zoo"]["collision_filter"] is True
        for scene in plain.scenes:
            with ShardReader(tiny_shards / shard_name(scene, "realsense")) as reader:
                for view in reader:
                    before = a.load_view(scene, "realsense", view.view).astype(np.float64)
                    depth = view.depth().astype(np.float64) / view.intrinsics.depth_scale
                    expected = before[collision_free(before, depth, view.intrinsics)]
                    np.testing.assert_allclose(b.load_view(scene, "realsense", view.view), expected, rtol=1e-6)


def test_dgcan_cd_uses_dgcans_code_parameters_on_the_filtered_depth(
    tiny_shards: Path, tmp_path: Path, registered: None
) -> None:
    """dgcan_r50_cd: voxel 0.008 m, threshold 0.001, the filtered depth (DGCAN's code), with the
    detector gripper (fingers 0.06 m long, 0.01 m thick); predict passes exactly these."""
    import torch

    from graspnet_planar.gripper import GripperSpec
    from model_zoo.collision_filter import collision_free
    from model_zoo.transforms import DepthFilter

    p = load_zoo_config("dgcan_r50_cd").predict
    assert (p.collision_filter, p.collision_voxel_size, p.collision_thresh, p.collision_depth) == (
        True, 0.008, 0.001, "filtered"
    )  # fmt: skip
    gripper = GripperSpec.graspnet_baseline_detector()
    assert (gripper.finger_base + gripper.grasp_depth, gripper.finger_thickness) == pytest.approx((0.06, 0.01))
    assert load_zoo_config(None).predict.collision_depth == "raw"

    rows = (
        "[[60.0, 40.0, 0.0, 3.0, 1.0, 0.0, 0.9], [60.0, 40.0, 0.06, 3.0, 1.0, 0.0, 0.8],"
        " [90.0, 50.0, 0.01, 9.0, 2.0, 0.5, 0.7]]"
    )
    cd = ["predict.collision_voxel_size=0.008", "predict.collision_thresh=0.001", "predict.collision_depth='filtered'"]
    weights = weights_file(tmp_path / "model.pt", ["model.name=fixed", f"model.rows={rows}", *cd])
    plain = predict_shards(weights, tiny_shards, tmp_path / "plain", camera="realsense", scenes=[0], progress=False)
    filtered = predict_shards(weights, tiny_shards, tmp_path / "cd", camera="realsense", scenes=[0],
                              collision_filter=True, progress=False)  # fmt: skip
    depth_filter = DepthFilter()
    with Submission.open(plain.path) as a, Submission.open(filtered.path) as b:
        with ShardReader(tiny_shards / shard_name(0, "realsense")) as reader:
            for view in reader:
                before = a.load_view(0, "realsense", view.view).astype(np.float64)
                raw = view.depth().astype(np.float64) / view.intrinsics.depth_scale
                smooth = depth_filter(torch.from_numpy(raw.astype(np.float32)), 1.0).numpy().astype(np.float64)
                keep = collision_free(before, smooth, view.intrinsics, gripper=gripper, voxel_size=0.008,
                                      collision_thresh=0.001)  # fmt: skip
                np.testing.assert_allclose(b.load_view(0, "realsense", view.view), before[keep], rtol=1e-6)
    assert filtered.collisions > 0


def test_bad_requests(tiny_shards: Path, tmp_path: Path, registered: None) -> None:
    weights = weights_file(tmp_path / "run" / "model.pt", ["model.name=tiny"])
    with pytest.raises(ConfigError, match="pass --camera"):
        predict_shards(weights, tiny_shards, tmp_path / "p1", progress=False)
    with pytest.raises(ConfigError, match=r"no realsense shard for scene\(s\) \[7\]"):
        predict_shards(weights, tiny_shards, tmp_path / "p2", camera="realsense", scenes=[7], progress=False)
    with pytest.raises(SourceDataError, match="no model.pt and no checkpoints"):
        predict_shards(tmp_path, tiny_shards, tmp_path / "p3", camera="realsense", progress=False)
    # a run folder resolves to its model.pt
    result = predict_shards(tmp_path / "run", tiny_shards, tmp_path / "p4", camera="realsense", progress=False)
    assert result.path.is_dir() and not list(tmp_path.glob(".p4*"))
