"""Hand-made batches for the DGCAN and Chu tests (no shards needed)."""

from __future__ import annotations

import math

import torch

from graspnet_planar.camera import CameraIntrinsics
from model_zoo.api import Batch, ViewMeta


def grasp_batch(
    batch_size: int = 2,
    height: int = 70,
    width: int = 100,
    grasps: int = 6,
    *,
    seed: int = 0,
    empty: tuple[int, ...] = (),
) -> Batch:
    """A batch of noisy images with random labelled grasps painted in.

    Grasps are 20–40 px wide, 10 px high, at random angles, inside the image, scores 0.1 … 1.0.
    Each grasp's rectangle is painted bright in RGB and 3 cm nearer in the depth map (a flat
    surface at ~0.55 m), so the labels are visible; fingertips lie 1 cm below the painted surface.
    Views whose index is in ``empty`` have no grasps (and nothing painted).
    """
    g = torch.Generator().manual_seed(seed)
    rgb = 0.2 * torch.randn(batch_size, 3, height, width, generator=g)
    depth = 0.55 - 0.01 * torch.rand(batch_size, 1, height, width, generator=g)
    vv, uu = torch.meshgrid(torch.arange(height).float(), torch.arange(width).float(), indexing="ij")
    rows = []
    for b in range(batch_size):
        n = 0 if b in empty else grasps
        u = 15 + (width - 30) * torch.rand(n, generator=g)
        v = 15 + (height - 30) * torch.rand(n, generator=g)
        w = 20 + 20 * torch.rand(n, generator=g)
        h = torch.full((n,), 10.0)
        theta = (torch.rand(n, generator=g) - 0.5) * 3.1
        score = torch.randint(1, 11, (n,), generator=g).float() / 10
        for i in range(n):
            du, dv = uu - u[i], vv - v[i]
            c, s = math.cos(theta[i]), math.sin(theta[i])
            inside = ((du * c + dv * s).abs() <= w[i] / 2) & ((-du * s + dv * c).abs() <= h[i] / 2)
            rgb[b, :, inside] += 2.0
            depth[b, 0, inside] -= 0.03
        d = depth[b, 0, v.round().long(), u.round().long()] + 0.01
        rows.append(torch.stack([u, v, d, w, h, theta, score], dim=1))
    intrinsics = CameraIntrinsics(900.0, 900.0, width / 2, height / 2, width, height)
    meta = [ViewMeta(0, "realsense", b, 1.0, intrinsics) for b in range(batch_size)]
    return Batch(rgb=rgb, depth=depth, depth_raw=depth.clone(), grasps=rows, meta=meta)


#: Options that keep a model test small: few proposals and samples.
SMALL = {
    "train_proposals": 32,
    "test_proposals": 8,
    "gpn_samples": 64,
    "roi_samples": 8,
}
