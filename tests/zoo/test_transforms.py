"""Depth filters, resizing and the augmentation of model_zoo.transforms, against slow references and
hand-made cases; labels and images must move together."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from graspnet_planar.errors import ConfigError, GraspArrayError, SourceDataError
from graspnet_planar.grasps import canonical_angle as np_canonical_angle
from model_zoo.transforms import (
    Augmentation,
    AugmentParams,
    DepthFilter,
    apply_augmentation,
    bilateral_filter,
    canonical_angle,
    denormalize_rgb,
    fill_depth_holes,
    flip_grasps,
    normalize_rgb,
    resample_axis_weights,
    resize_depth,
    resize_image,
    rotate_grasps,
    rotate_image,
)


# ----------------------------------------------------------------------------- bilateral filter
def slow_bilateral(depth: np.ndarray, radius: int, sigma_space: float, sigma_range: float) -> np.ndarray:
    """Per-pixel loop over the window, edges replicated."""
    height, width = depth.shape
    out = np.zeros_like(depth)
    for y in range(height):
        for x in range(width):
            num = den = 0.0
            for dy in range(-radius, radius + 1):
                for dx in range(-radius, radius + 1):
                    q = depth[min(max(y + dy, 0), height - 1), min(max(x + dx, 0), width - 1)]
                    w = math.exp(-(dx * dx + dy * dy) / (2 * sigma_space**2)) * math.exp(
                        -((q - depth[y, x]) ** 2) / (2 * sigma_range**2)
                    )
                    num += w * q
                    den += w
            out[y, x] = num / den
    return out


def test_bilateral_filter_equals_the_slow_loop(rng):
    depth = 0.5 + 0.02 * rng.standard_normal((9, 13))
    depth[3:7, 4:9] -= 0.05  # an object: an edge the filter must keep
    fast = bilateral_filter(torch.from_numpy(depth).float(), sigma_space=1.5, sigma_range=0.01, radius=2)
    slow = slow_bilateral(depth.astype(np.float32).astype(np.float64), 2, 1.5, 0.01)
    np.testing.assert_allclose(fast.numpy(), slow, rtol=0, atol=2e-6)
    # the batched (B, 1, H, W) form gives the same result per image
    batched = bilateral_filter(torch.from_numpy(np.stack([depth, depth])[:, None]).float(), sigma_space=1.5,
                               sigma_range=0.01, radius=2)  # fmt: skip
    np.testing.assert_allclose(batched[1, 0].numpy(), fast.numpy(), atol=1e-7)


def test_bilateral_filter_keeps_edges_and_smooths_noise(rng):
    depth = np.full((40, 40), 0.6)
    depth[:, 20:] = 0.5
    noisy = depth + 0.002 * rng.standard_normal(depth.shape)
    out = bilateral_filter(torch.from_numpy(noisy).float(), sigma_space=2.0, sigma_range=0.01).numpy()
    assert np.std(out[5:-5, 3:17] - 0.6) < 0.5 * np.std(noisy[5:-5, 3:17] - 0.6)
    assert abs(out[20, 19] - 0.6) < 0.003 and abs(out[20, 20] - 0.5) < 0.003  # 10 cm step not blurred
    with pytest.raises(ConfigError, match="sigma_range"):
        bilateral_filter(torch.ones(4, 4), sigma_space=1.0, sigma_range=0.0)


# ----------------------------------------------------------------------------- hole filling
def test_nearest_fill_takes_a_nearest_valid_pixel(rng):
    depth = rng.uniform(0.4, 0.8, (15, 17)).astype(np.float32)
    holes = rng.random(depth.shape) < 0.3
    holes[4:9, 5:12] = True
    depth[holes] = 0.0
    depth[0, 0] = np.nan  # non-finite counts as a hole
    out = fill_depth_holes(torch.from_numpy(depth)).numpy()
    valid = np.isfinite(depth) & (depth > 0)
    np.testing.assert_array_equal(out[valid], depth[valid])
    vy, vx = np.nonzero(valid)
    for y, x in zip(*np.nonzero(~valid), strict=True):
        dist = (vy - y) ** 2 + (vx - x) ** 2
        nearest = dist == dist.min()
        assert out[y, x] in depth[vy[nearest], vx[nearest]]  # one of the equally near valid pixels


def test_farthest_fill_prefers_the_background():
    depth = np.zeros((5, 7), np.float32)
    depth[:, :3] = 0.5  # object
    depth[:, 4:] = 0.8  # table
    out = fill_depth_holes(torch.from_numpy(depth)[None], method="farthest")
    assert out.shape == (1, 5, 7)
    np.testing.assert_array_equal(out[0, :, 3].numpy(), np.float32(0.8))  # the shadow takes the far side
    np.testing.assert_array_equal(fill_depth_holes(torch.from_numpy(depth))[:, 3].numpy() > 0, True)


def test_fill_refuses_an_image_without_readings():
    with pytest.raises(SourceDataError, match="no valid reading"):
        fill_depth_holes(torch.zeros(4, 5))
    with pytest.raises(ConfigError, match="hole-filling method"):
        fill_depth_holes(torch.tensor([[0.0, 1.0]]), method="bogus")  # type: ignore[arg-type]


def test_depth_filter_output_is_positive_everywhere(rng):
    depth = torch.from_numpy(rng.uniform(0.4, 0.6, (30, 40)).astype(np.float32))
    depth[10:20, 10:30] = 0
    out = DepthFilter()(depth[None], scale=0.5)
    assert out.shape == (1, 30, 40) and bool((out > 0).all())
    with pytest.raises(ConfigError):
        DepthFilter(fill="mean")  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- resizing
def test_resample_weights_are_the_identity_at_scale_one():
    index, weight = resample_axis_weights(7, 7, 1.0)
    dense = torch.zeros(7, 7).scatter_add_(1, index, weight)
    torch.testing.assert_close(dense, torch.eye(7))


@pytest.mark.parametrize("scale", [0.5, 0.25, 0.3, 2.0])
def test_resize_maps_pixel_u_to_scale_times_u(scale):
    # a linear ramp f(u) = u resized must read s·u ↦ u, i.e. g(j) = j / s, away from the edges; a
    # sampled tent off the pixel grid (s = 0.3) is not exactly symmetric: a few hundredths of a pixel,
    # against the 0.5 (1/s − 1) px a half-pixel convention error would make
    width = 64
    ramp = torch.arange(width, dtype=torch.float32).repeat(8, 1)[None]
    out = resize_image(ramp, scale)
    j = torch.arange(out.shape[-1], dtype=torch.float32)
    interior = (j / scale > 1 / scale + 1) & (j / scale < width - 2 - 1 / scale)
    torch.testing.assert_close(out[0, 0, interior], j[interior] / scale, atol=0.05, rtol=0)
    assert out.shape[-1] == round(width * scale)


def test_resize_depth_ignores_holes():
    depth = torch.full((40, 60), 0.7)
    depth[::3, ::2] = 0.0  # scattered dropouts
    depth[20:, 40:] = 0.0  # a large hole
    out = resize_depth(depth, 0.25)
    assert out.shape == (10, 15)
    torch.testing.assert_close(out[:4, :8], torch.full((4, 8), 0.7))  # dropouts do not pull depth to 0
    assert bool((out[6:, 11:] == 0).all())  # the large hole stays a hole


# ----------------------------------------------------------------------------- flip and rotation
def _render_points(points: np.ndarray, height: int, width: int) -> torch.Tensor:
    """A (1, H, W) image with a 3×3 bright block at each (u, v) point."""
    img = torch.zeros(1, height, width)
    for u, v in np.round(points).astype(int):
        img[0, max(v - 1, 0) : v + 2, max(u - 1, 0) : u + 2] = 1.0
    return img


def _jaw_points(grasps: torch.Tensor) -> np.ndarray:
    g = grasps.numpy().astype(np.float64)
    a = 0.5 * g[:, 3:4] * np.stack([np.cos(g[:, 5]), np.sin(g[:, 5])], axis=1)
    c = g[:, :2]
    return np.concatenate([c, c + a, c - a])


def _blob_centroid(img: torch.Tensor, u: float, v: float, r: int = 3) -> tuple[float, float]:
    y0, x0 = max(round(v) - r, 0), max(round(u) - r, 0)
    patch = img[0, y0 : round(v) + r + 1, x0 : round(u) + r + 1].numpy()
    ys, xs = np.mgrid[y0 : y0 + patch.shape[0], x0 : x0 + patch.shape[1]]
    return float((xs * patch).sum() / patch.sum()), float((ys * patch).sum() / patch.sum())


GRASPS = torch.tensor(
    [
        [30.0, 22.0, 0.5, 16.0, 4.0, 0.3, 0.9],
        [61.0, 40.0, 0.6, 20.0, 4.0, -1.2, 0.5],
        [45.0, 30.0, 0.55, 12.0, 4.0, 0.0, 0.7],
    ]
)


@pytest.mark.parametrize(
    "params", [AugmentParams(flip=True), AugmentParams(angle=0.7), AugmentParams(flip=True, angle=-2.4)]
)
def test_augmentation_moves_labels_with_the_image(params):
    height, width = 64, 90
    image = _render_points(_jaw_points(GRASPS), height, width)
    rgb = image.expand(3, -1, -1).clone() * 255
    depth_raw = torch.full((1, height, width), 0.6)
    rgb2, depth2, grasps2 = apply_augmentation(params, rgb, depth_raw, GRASPS)
    assert len(grasps2) == len(GRASPS)  # all centres stay inside for these angles
    np.testing.assert_allclose(grasps2[:, [2, 3, 4, 6]].numpy(), GRASPS[:, [2, 3, 4, 6]].numpy())
    for u, v in _jaw_points(grasps2):
        assert rgb2[0, round(v), round(u)] > 0.3 * 255, (u, v)
        cu, cv = _blob_centroid(rgb2[:1] / 255, u, v)
        assert abs(cu - u) < 0.75 and abs(cv - v) < 0.75, ((u, v), (cu, cv))
    assert depth2.shape == (1, height, width)
    if params.angle:
        assert bool((depth2[0, 0, 0] == 0) | (depth2[0, -1, -1] == 0))  # rotated-in corners are holes


def test_rotation_conventions_by_hand():
    x = torch.arange(25.0).view(1, 5, 5)
    # +90° (from +u toward +v) is clockwise on the screen: top row → right column
    torch.testing.assert_close(rotate_image(x, math.pi / 2), torch.rot90(x, k=-1, dims=(-2, -1)), atol=1e-4, rtol=0)
    g = torch.tensor([[2.0, 0.0, 0.5, 2.0, 1.0, 0.0, 1.0]])  # top middle, closing axis along +u
    r = rotate_grasps(g, math.pi / 2, 5, 5)
    torch.testing.assert_close(r[0, :2], torch.tensor([4.0, 2.0]))  # right middle
    assert abs(float(r[0, 5]) - (-math.pi / 2)) < 1e-6  # +π/2 folds to −π/2
    f = flip_grasps(torch.tensor([[0.0, 1.0, 0.5, 2.0, 1.0, 0.4, 1.0]]), 10)
    assert float(f[0, 0]) == 9.0 and abs(float(f[0, 5]) + 0.4) < 1e-6
    out = rotate_grasps(torch.tensor([[0.0, 0.0, 0.5, 2.0, 1.0, 0.0, 1.0]]), math.pi / 4, 10, 30)
    assert len(out) == 0  # the corner leaves a wide image
    with pytest.raises(GraspArrayError):
        flip_grasps(torch.zeros(3, 6), 10)


def test_canonical_angle_matches_the_numpy_one(rng):
    theta = rng.uniform(-10, 10, 1000)
    np.testing.assert_allclose(canonical_angle(torch.from_numpy(theta)).numpy(), np_canonical_angle(theta), atol=1e-12)


def test_augmentation_draws(rng):
    aug = Augmentation()
    a = [aug.sample(np.random.default_rng(3)) for _ in range(2)]
    assert a[0] == a[1]
    draws = [aug.sample(rng) for _ in range(400)]
    flips = np.mean([d.flip for d in draws])
    rotated = [d.angle for d in draws if d.angle != 0.0]
    assert 0.4 < flips < 0.6 and 0.4 < len(rotated) / 400 < 0.6
    assert max(abs(r) for r in rotated) <= math.pi and max(abs(r) for r in rotated) > 2.5
    none = Augmentation(hflip_prob=0.0, rotate_prob=0.0)
    assert all(none.sample(rng) == AugmentParams() for _ in range(20))
    with pytest.raises(ConfigError, match="probability"):
        Augmentation(hflip_prob=1.5)


def test_rgb_normalisation_round_trip(rng):
    rgb = rng.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    x = normalize_rgb(rgb)
    assert x.shape == (3, 6, 7)
    np.testing.assert_allclose(denormalize_rgb(x).permute(1, 2, 0).numpy(), rgb, atol=1e-3)
    with pytest.raises(GraspArrayError):
        normalize_rgb(rgb[..., :2])
