"""Rotated rectangles: hulls, the IoU's angle convention (hand-made cases) and greedy rotated NMS."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from graspnet_planar.errors import GraspArrayError  # noqa: E402
from graspnet_planar.grasps import PlanarGrasps  # noqa: E402
from model_zoo.ops import grasp_hbb, rects_from_grasps, rotated_iou, rotated_nms  # noqa: E402


def R(*rows):
    return torch.tensor(rows, dtype=torch.float32)


def test_hull_matches_the_corners_of_planar_grasps(rng):
    n = 50
    u, v = rng.uniform(0, 100, n), rng.uniform(0, 100, n)
    w, h, theta = rng.uniform(1, 40, n), rng.uniform(1, 20, n), rng.uniform(-3, 3, n)
    corners = PlanarGrasps(u=u, v=v, d=np.full(n, 0.5), w=w, h=h, theta=theta).corners()
    expected = np.concatenate([corners.min(axis=1), corners.max(axis=1)], axis=1)
    hull = grasp_hbb(torch.tensor(np.stack([u, v, w, h, theta], axis=1)))
    np.testing.assert_allclose(hull.numpy(), expected, atol=1e-9)


def test_positive_theta_turns_the_axis_toward_plus_v():
    # a long thin rectangle through the origin at θ = +45°: the closing axis runs toward (+u, +v),
    # so it overlaps a small square at (3, 3) and misses the one at (3, −3)
    thin = R([0, 0, 10, 2, math.pi / 4])
    squares = R([3, 3, 2, 2, 0], [3, -3, 2, 2, 0])
    iou = rotated_iou(thin, squares)[0]
    assert iou[0] > 0.1
    assert iou[1] == 0


def test_iou_hand_made_values():
    box = R([0, 0, 40, 20, 0])
    # the same box turned by 90°: intersection 20×20 = 400, union 800 + 800 − 400
    assert rotated_iou(box, R([0, 0, 40, 20, math.pi / 2]))[0, 0].item() == pytest.approx(1 / 3, abs=1e-5)
    # a jaw is symmetric under θ + π
    assert rotated_iou(box, R([0, 0, 40, 20, math.pi]))[0, 0].item() == pytest.approx(1.0, abs=1e-5)
    # half-shifted along u: intersection 20×20, union 1200
    assert rotated_iou(box, R([20, 0, 40, 20, 0]))[0, 0].item() == pytest.approx(1 / 3, abs=1e-5)
    assert rotated_iou(box[:0], box).shape == (0, 1)


def test_rotated_nms_hand_made_case():
    rects = R(
        [0, 0, 40, 10, 0.0],  # 0: best of the first cluster
        [1, 0, 40, 10, 0.05],  # 1: nearly the same as 0 → suppressed
        [0, 0, 40, 10, math.pi / 2],  # 2: same centre, crossing → IoU 1/7, kept
        [100, 100, 40, 10, 0.3],  # 3: far away, kept
        [101, 100, 40, 10, 0.3],  # 4: overlaps 3 (higher score) → suppresses 3
    )
    scores = torch.tensor([0.9, 0.8, 0.7, 0.5, 0.6])
    keep = rotated_nms(rects, scores, 0.5)
    assert keep.tolist() == [0, 2, 4]
    # a threshold above every overlap keeps everything, by descending score
    assert rotated_nms(rects, scores, 0.99).tolist() == [0, 1, 2, 4, 3]
    assert rotated_nms(rects[:0], scores[:0], 0.5).shape == (0,)


def test_rotated_nms_against_a_slow_loop(rng):
    n = 120
    rects = torch.tensor(
        np.stack(
            [
                rng.uniform(0, 60, n),
                rng.uniform(0, 60, n),
                rng.uniform(5, 30, n),
                rng.uniform(3, 10, n),
                rng.uniform(-1.6, 1.6, n),
            ],
            axis=1,
        ),
        dtype=torch.float32,
    )
    scores = torch.tensor(rng.uniform(0, 1, n), dtype=torch.float32)
    iou = rotated_iou(rects, rects)
    order = torch.argsort(scores, descending=True).tolist()
    kept: list[int] = []
    for i in order:
        if all(iou[i, j] <= 0.3 for j in kept):
            kept.append(i)
    assert rotated_nms(rects, scores, 0.3).tolist() == kept


def test_bad_shapes_are_typed_errors():
    with pytest.raises(GraspArrayError, match=r"\(N, 5\)"):
        rotated_iou(torch.zeros(3, 4), torch.zeros(2, 5))
    with pytest.raises(GraspArrayError, match="scores"):
        rotated_nms(torch.zeros(3, 5), torch.zeros(2), 0.5)
    with pytest.raises(GraspArrayError, match="grasp rows"):
        rects_from_grasps(torch.zeros(3, 5))
