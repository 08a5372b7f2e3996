"""Dense targets, smoothing, peak detection and decoding of model_zoo.dense against hand-made cases and
slow references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.errors import ConfigError, GraspArrayError
from graspnet_planar.gripper import GripperSpec
from model_zoo.api import ViewMeta
from model_zoo.dense import DenseSpec, decode_peaks, dense_losses, draw_dense_targets, find_peaks, gaussian_blur

SPEC = DenseSpec()
META = ViewMeta(
    scene=0, camera="realsense", view=0, scale=0.5, intrinsics=CameraIntrinsics(900.0, 900.0, 640.0, 360.0, 1280, 720)
)


def slow_targets(grasps: np.ndarray, depth: np.ndarray, spec: DenseSpec, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Every pixel against every label; the highest-quality label covering a pixel wins (ties: the
    later label in a stable sort by quality); each label also covers its rounded centre pixel."""
    height, width = depth.shape
    maps = np.zeros((5, height, width))
    best = np.full((height, width), -np.inf)
    owner = np.full((height, width), -1)
    quality = np.clip(grasps[:, 6].astype(np.float32), np.float32(spec.quality_floor), np.float32(1.0))
    order = np.argsort(quality, kind="stable")
    for rank, i in enumerate(order):
        u, v, d, w, h, theta, _ = grasps[i]
        for y in range(height):
            for x in range(width):
                du, dv = x - u, y - v
                along = du * math.cos(theta) + dv * math.sin(theta)
                across = -du * math.sin(theta) + dv * math.cos(theta)
                inside = abs(along) <= w * spec.length_fraction / 2 and abs(across) <= h / 2
                if inside or (x == round(u) and y == round(v)):
                    if rank > best[y, x]:
                        best[y, x], owner[y, x] = rank, i
    for y, x in zip(*np.nonzero(owner >= 0), strict=True):
        u, v, d, w, h, theta, _ = grasps[owner[y, x]]
        maps[:, y, x] = (
            quality[owner[y, x]],
            math.cos(2 * theta),
            math.sin(2 * theta),
            min(w / (spec.width_scale * scale), 1.0),
            (d - depth[y, x]) / spec.offset_scale,
        )
    return maps, owner >= 0


def test_a_horizontal_label_paints_its_compact_rectangle():
    depth = torch.full((30, 40), 0.5)
    g = torch.tensor([[20.0, 10.0, 0.52, 30.0, 6.0, 0.0, 0.8]])
    maps, covered = draw_dense_targets(g, depth, scale=0.5, spec=SPEC)
    ys, xs = torch.nonzero(covered, as_tuple=True)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (15, 25, 7, 13)  # |du| ≤ 5 (30/3/2), |dv| ≤ 3
    assert int(covered.sum()) == 11 * 7
    inside = maps[:, covered]
    torch.testing.assert_close(inside[0], torch.full((77,), 0.8))
    torch.testing.assert_close(inside[1], torch.ones(77))
    torch.testing.assert_close(inside[2], torch.zeros(77), atol=1e-6, rtol=0)
    torch.testing.assert_close(inside[3], torch.full((77,), 30.0 / (300.0 * 0.5)))
    torch.testing.assert_close(inside[4], torch.full((77,), 0.02 / 0.05))
    assert float(maps[:, ~covered].abs().max()) == 0.0


def test_targets_equal_the_slow_reference(rng):
    height, width = 24, 32
    depth = rng.uniform(0.45, 0.55, (height, width)).astype(np.float32)
    n = 12
    grasps = np.stack(
        [
            rng.uniform(0, width - 1, n),
            rng.uniform(0, height - 1, n),
            rng.uniform(0.45, 0.6, n),
            rng.uniform(3, 40, n),
            rng.uniform(0.5, 8, n),
            rng.uniform(-math.pi / 2, math.pi / 2, n),
            rng.choice([-0.1, 0.1, 0.5, 0.9], n),
        ],
        axis=1,
    ).astype(np.float32)
    maps, covered = draw_dense_targets(torch.from_numpy(grasps), torch.from_numpy(depth)[None], scale=1.0, spec=SPEC)
    ref_maps, ref_covered = slow_targets(grasps.astype(np.float64), depth.astype(np.float64), SPEC, 1.0)
    np.testing.assert_array_equal(covered.numpy(), ref_covered)
    np.testing.assert_allclose(maps.numpy(), ref_maps, atol=2e-5)


def test_the_better_label_wins_an_overlap_and_binary_quality():
    depth = torch.full((20, 20), 0.5)
    g = torch.tensor([[10.0, 10.0, 0.5, 12.0, 4.0, 0.0, 0.9], [10.0, 10.0, 0.5, 12.0, 4.0, 1.0, 0.3]])
    maps, _ = draw_dense_targets(g, depth, scale=1.0, spec=SPEC)
    assert float(maps[0, 10, 10]) == pytest.approx(0.9) and float(maps[1, 10, 10]) == pytest.approx(1.0)
    binary, _ = draw_dense_targets(g[1:], depth, scale=1.0, spec=DenseSpec(quality="binary"))
    assert float(binary[0, 10, 10]) == 1.0
    outside = torch.tensor([[-3.0, 5.0, 0.5, 12.0, 4.0, 0.0, 0.9]])
    empty, covered = draw_dense_targets(outside, depth, scale=1.0, spec=SPEC)
    assert not bool(covered.any()) and float(empty.abs().sum()) == 0.0
    with pytest.raises(GraspArrayError):
        draw_dense_targets(torch.zeros(2, 6), depth, scale=1.0, spec=SPEC)


def slow_peaks(q: np.ndarray, md: int, threshold: float, num: int) -> list[tuple[int, int]]:
    height, width = q.shape
    cands = []
    for y in range(md, height - md):
        for x in range(md, width - md):
            window = q[max(0, y - md) : y + md + 1, max(0, x - md) : x + md + 1]
            if q[y, x] > threshold and q[y, x] == window.max():
                cands.append((y, x))
    cands.sort(key=lambda p: -q[p])  # stable: raster order among equal values
    kept: list[tuple[int, int]] = []
    for p in cands:
        if all(max(abs(p[0] - k[0]), abs(p[1] - k[1])) > md for k in kept):
            kept.append(p)
    return kept[:num]


@pytest.mark.parametrize("md", [1, 3, 5])
def test_peaks_equal_the_slow_reference(rng, md):
    q = gaussian_filter(rng.random((40, 50)), 1.5)
    q = np.round(q * 40) / 40  # plateaus
    fast = find_peaks(torch.from_numpy(q), min_distance=md, threshold=0.45, num_peaks=50)
    assert [tuple(p) for p in fast.tolist()] == slow_peaks(q, md, 0.45, 50)


def test_peak_spacing_in_blocks_equals_one_pass(rng):
    from model_zoo.dense import _thin

    idx = torch.from_numpy(rng.integers(0, 60, (700, 2)))
    one_pass = _thin(idx, 4, 10_000, block=10_000)
    assert torch.equal(_thin(idx, 4, 10_000, block=7), one_pass)
    assert torch.equal(_thin(idx, 4, 9, block=7), one_pass[:9])
    flat = find_peaks(torch.zeros(90, 160), min_distance=5, threshold=None, num_peaks=10_000)
    assert len(flat) == 14 * 25  # a plateau thins to a 6-px grid from the first non-border pixel
    assert flat[:3].tolist() == [[5, 5], [5, 11], [5, 17]]


def test_peaks_by_hand():
    q = torch.zeros(20, 20)
    q[5, 5], q[5, 8], q[14, 14], q[1, 1] = 0.9, 0.8, 0.5, 1.0  # (1,1) is in the border
    peaks = find_peaks(q, min_distance=3, threshold=0.2, num_peaks=10)
    assert peaks.tolist() == [[5, 5], [14, 14]]  # (5, 8) is within 3 px of a higher peak
    assert find_peaks(q, min_distance=3, threshold=0.2, num_peaks=1).tolist() == [[5, 5]]
    assert find_peaks(q, min_distance=2, threshold=0.2, num_peaks=10).tolist() == [[5, 5], [5, 8], [14, 14]]
    assert find_peaks(q, min_distance=3, threshold=0.95, num_peaks=10).shape == (0, 2)
    low = q - 1.0  # every value negative: without a threshold the same peaks come back
    assert find_peaks(low, min_distance=3, threshold=None, num_peaks=2).tolist() == [[5, 5], [14, 14]]


def test_gaussian_blur_equals_scipy(rng):
    x = rng.random((2, 3, 17, 23))
    for sigma in (1.0, 2.0):
        ours = gaussian_blur(torch.from_numpy(x), sigma).numpy()
        ref = np.stack([[gaussian_filter(c, sigma, mode="nearest", truncate=4.0) for c in img] for img in x])
        np.testing.assert_allclose(ours, ref, atol=1e-10)


def test_decoding_the_targets_recovers_isolated_labels():
    depth = torch.full((1, 60, 80), 0.55)
    labels = torch.tensor([[20.0, 15.0, 0.58, 36.0, 10.0, 0.4, 0.9], [60.0, 45.0, 0.57, 30.0, 10.0, -1.0, 0.5]])
    maps, _ = draw_dense_targets(labels, depth, scale=META.scale, spec=SPEC)
    peaks = find_peaks(maps[0] + 1e-3 * _bump(60, 80, labels), min_distance=3, threshold=0.2, num_peaks=10)
    out = decode_peaks(maps, depth, peaks, META, spec=SPEC)
    assert out.shape == (2, 7)
    torch.testing.assert_close(out[:, [0, 1, 2, 3, 5, 6]], labels[:, [0, 1, 2, 3, 5, 6]], atol=1e-5, rtol=1e-5)
    expected_h = GripperSpec().finger_height * 900.0 * 0.5 / labels[:, 2]
    torch.testing.assert_close(out[:, 4], expected_h)
    centre = decode_peaks(maps[:4], depth, peaks, META, spec=DenseSpec(depth_mode="center"))
    torch.testing.assert_close(centre[:, 2], torch.full((2,), 0.57))  # 0.55 measured + 20 mm


def _bump(height: int, width: int, labels: torch.Tensor) -> torch.Tensor:
    """A tiny peak at each label centre, so the plateau of a painted rectangle has one maximum there."""
    v, u = torch.meshgrid(torch.arange(height, dtype=torch.float32), torch.arange(width, dtype=torch.float32),
                          indexing="ij")  # fmt: skip
    return sum(torch.exp(-((u - g[0]) ** 2 + (v - g[1]) ** 2) / 4.0) for g in labels)


def test_losses_cover_every_map_and_mask_the_offset():
    pred = torch.zeros(2, 5, 8, 8, requires_grad=True)
    targets = torch.zeros(2, 5, 8, 8)
    targets[:, 4] = 1.0
    covered = torch.zeros(2, 8, 8, dtype=torch.bool)
    covered[0, 2, 2] = True
    losses = dense_losses(pred, targets, covered)
    assert set(losses) == {
        "loss",
        "loss_quality",
        "loss_cos2theta",
        "loss_sin2theta",
        "loss_width",
        "loss_depth_offset",
    }
    assert float(losses["loss_depth_offset"].detach()) == 1.0 and float(losses["loss"].detach()) == 1.0
    losses["loss"].backward()
    assert int((pred.grad[:, 4] != 0).sum()) == 1  # only the covered pixel teaches the offset
    four = dense_losses(pred[:, :4], targets, covered, kind="smooth_l1")
    assert "loss_depth_offset" not in four


def test_spec_validation():
    with pytest.raises(ConfigError, match="width_scale"):
        DenseSpec(width_scale=0)
    with pytest.raises(ConfigError, match="depth_mode"):
        DenseSpec(depth_mode="regression")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="max_detections"):
        DenseSpec(max_detections=0)
    with pytest.raises(ConfigError, match="peak_threshold"):
        DenseSpec(peak_threshold=float("nan"))


@pytest.mark.parametrize("scale", [0.125, 0.25, 1.0])
def test_width_round_trip_in_original_pixels(scale):
    """A label of 150 px (original image) → the dataset's batch pixels (× scale) → the width target
    150 / 300 = 0.5 (width_scale is in original pixels) → decoded at its peak → back to the
    original image by to_original_pixels: 150 px again; the angle, depth and centre too."""
    from model_zoo.predict import to_original_pixels

    intrinsics = CameraIntrinsics.preset("realsense")
    meta = ViewMeta(scene=0, camera="realsense", view=0, scale=scale, intrinsics=intrinsics)
    original = np.array([[640.0, 360.0, 0.52, 150.0, 40.0, 0.3, 0.8]])
    batch_rows = original.copy()
    batch_rows[:, [0, 1, 3, 4]] *= scale  # what ShardDataset does to the labels
    height, width = round(720 * scale), round(1280 * scale)
    depth = torch.full((1, height, width), 0.5)
    maps, covered = draw_dense_targets(torch.tensor(batch_rows, dtype=torch.float32), depth, scale=scale, spec=SPEC)
    cv, cu = round(360 * scale), round(640 * scale)
    assert bool(covered[cv, cu])
    assert float(maps[3, cv, cu]) == pytest.approx(150.0 / 300.0)
    assert float(maps[1, cv, cu]) == pytest.approx(math.cos(0.6), abs=1e-6)
    assert float(maps[2, cv, cu]) == pytest.approx(math.sin(0.6), abs=1e-6)
    assert float(maps[4, cv, cu]) == pytest.approx(0.02 / 0.05, abs=1e-5)
    decoded = decode_peaks(maps, depth, torch.tensor([[cv, cu]]), meta, spec=SPEC)
    back = to_original_pixels(decoded.numpy().astype(np.float64), meta)
    np.testing.assert_allclose(back[0, [0, 1]], [cu / scale, cv / scale])
    np.testing.assert_allclose(back[0, [2, 3, 5]], original[0, [2, 3, 5]], rtol=1e-5, atol=1e-5)
    expected_h = GripperSpec().finger_height * 927.17 / 0.52  # finger height in original pixels at d
    assert back[0, 4] == pytest.approx(expected_h, rel=1e-5)


def test_width_and_angle_train_only_inside_labels():
    """The width and angle maps learn where labels are (regression_pixels="labels", the default): a
    background pixel gives them no gradient, so they are not pulled toward a zero-width grasp;
    regression_pixels="all" (GG-CNN's loss) trains them everywhere. Q always trains everywhere."""
    pred = torch.full((1, 5, 6, 6), 0.3, requires_grad=True)
    targets = torch.zeros(1, 5, 6, 6)
    targets[0, 3, 2, 2] = 0.5
    covered = torch.zeros(1, 6, 6, dtype=torch.bool)
    covered[0, 2, 2] = True
    losses = dense_losses(pred, targets, covered)
    assert float(losses["loss_width"].detach()) == pytest.approx(0.2**2)
    losses["loss"].backward()
    grad = pred.grad[0]
    assert int((grad[0] != 0).sum()) == 36  # Q: every pixel
    for channel in (1, 2, 3, 4):  # cos, sin, width, depth offset: the covered pixel only
        assert int((grad[channel] != 0).sum()) == 1 and float(grad[channel, 2, 2]) != 0.0
    pred.grad = None
    everywhere = dense_losses(pred, targets, covered, regression_pixels="all")
    assert float(everywhere["loss_width"].detach()) == pytest.approx((35 * 0.3**2 + 0.2**2) / 36)
    everywhere["loss"].backward()
    assert all(int((pred.grad[0, c] != 0).sum()) == 36 for c in (0, 1, 2, 3))
    none = dense_losses(pred, targets, torch.zeros_like(covered))
    assert float(none["loss_width"].detach()) == 0.0 and none["loss_width"].requires_grad
    with pytest.raises(ConfigError, match="regression_pixels"):
        DenseSpec(regression_pixels="some")  # type: ignore[arg-type]
