"""The zoo demo stage's check and picture (the stage itself runs in ``make demo``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmark.ground_truth import write_label_submission
from graspnet_planar.errors import GraspnetPlanarError
from graspnet_planar.shards import ShardReader, shard_name
from model_zoo.demo import DemoCheckError, check_demo_model, draw_predictions_beside_labels, median_jaw_openings


def test_the_check_fails_loudly_on_no_ap_or_pinched_jaws() -> None:
    check_demo_model(0.03, 114.0, 140.0)  # the fixed demo_tiny
    check_demo_model(0.01, 70.0, 140.0)
    check_demo_model(0.01, 280.0, 140.0)
    with pytest.raises(DemoCheckError, match=r"AP 0\.00 \(want > 0\)"):
        check_demo_model(0.0, 114.0, 140.0)
    with pytest.raises(DemoCheckError, match=r"median jaw opening 0\.7 px against the labels' 155\.0 px"):
        check_demo_model(0.0, 0.7, 155.0)  # the demo before the width fix: both problems named
    with pytest.raises(DemoCheckError, match="factor of 2"):
        check_demo_model(0.05, 290.0, 140.0)
    assert issubclass(DemoCheckError, GraspnetPlanarError)  # the CLI prints it and exits with status 2


def test_median_jaw_openings_of_the_best_rows(tiny_shards: Path, tmp_path: Path) -> None:
    pred = write_label_submission(tiny_shards, tmp_path / "labels", camera="realsense", scenes=[0])
    with ShardReader(tiny_shards / shard_name(0, "realsense")) as reader:
        views = reader.view_ids()
        grasps = [reader.read_view(v).grasps for v in views]
    best = np.concatenate([g.w[np.argsort(-g.score, kind="stable")[:10]] for g in grasps])
    every = np.concatenate([g.w for g in grasps])
    width, label_width, got_views = median_jaw_openings(pred, tiny_shards, 0, "realsense")
    assert got_views == views
    assert width == pytest.approx(float(np.median(best)), rel=1e-6)  # float32 rows in the submission
    assert label_width == pytest.approx(float(np.median(every)))
    assert median_jaw_openings(pred, tiny_shards, 0, "realsense", top=10**6)[0] == pytest.approx(label_width, rel=1e-6)


def test_the_picture_shows_predictions_beside_labels(tiny_shards: Path, tmp_path: Path) -> None:
    pred = write_label_submission(tiny_shards, tmp_path / "labels", camera="realsense", scenes=[0])
    with ShardReader(tiny_shards / shard_name(0, "realsense")) as reader:
        view = reader.view_ids()[0]
        rgb = reader.read_view(view).rgb()
    picture = np.asarray(draw_predictions_beside_labels(pred, tiny_shards, 0, "realsense", view, max_grasps=10**6))
    height, width = rgb.shape[:2]
    assert picture.shape == (height + 40, 2 * width + 10, 3)
    left, right = picture[40:, :width], picture[40:, width + 10 :]
    assert (left != rgb).any(axis=2).mean() > 0.001  # rectangles were drawn on the view
    # the labels as predictions, every one drawn: both halves alike (float32 scores round a colour
    # level here and there, float32 corners an edge pixel)
    differ = (np.abs(left.astype(int) - right.astype(int)) > 2).any(axis=2).mean()
    assert differ < 1e-3
