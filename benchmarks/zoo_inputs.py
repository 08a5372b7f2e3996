"""Synthetic model inputs for the model-zoo benchmarks (bench_zoo.py, gpu_check.py): a batch shaped
like real views, so timings include every part of a model (proposals, RoIs, dense targets)."""

from __future__ import annotations

import math

import torch

from model_zoo.api import Batch, ViewMeta


def synthetic_batch(batch_size: int, width: int, height: int, *, grasps: int = 50, seed: int = 0,
                    device: str | torch.device = "cpu") -> Batch:  # fmt: skip
    """``batch_size`` RGB-D views of ``width × height``: a table at 0.6 m with a few boxes 5–12 cm
    above it, ImageNet-normalised noise as RGB, and ``grasps`` labels per view on the boxes
    (jaw 4–8 cm, finger 2 cm, at the RealSense focal length scaled to the image)."""
    g = torch.Generator().manual_seed(seed)
    scale = width / 1280.0
    fx = 927.17 * scale
    rgb = torch.randn(batch_size, 3, height, width, generator=g)
    depth = torch.full((batch_size, 1, height, width), 0.6)
    labels, meta = [], []
    for b in range(batch_size):
        rows = []
        for _ in range(4):
            w, h = (torch.rand(2, generator=g) * 0.15 + 0.1) * torch.tensor([width, height])
            u0, v0 = torch.rand(2, generator=g) * (torch.tensor([width, height]) - torch.stack([w, h]))
            top = 0.6 - (0.05 + 0.07 * float(torch.rand(1, generator=g)))
            u0, v0, w, h = int(u0), int(v0), int(w), int(h)
            depth[b, 0, v0 : v0 + h, u0 : u0 + w] = top
            n = math.ceil(grasps / 4)
            u = u0 + torch.rand(n, generator=g) * w
            v = v0 + torch.rand(n, generator=g) * h
            d = torch.full((n,), top + 0.01)
            jaw = (torch.rand(n, generator=g) * 0.04 + 0.04) * fx / d
            finger = 0.02 * fx / d
            theta = (torch.rand(n, generator=g) - 0.5) * math.pi
            score = torch.randint(1, 11, (n,), generator=g).float() / 10
            rows.append(torch.stack([u, v, d, jaw, finger, theta, score], dim=1))
        labels.append(torch.cat(rows)[:grasps].to(device))
        meta.append(ViewMeta(0, "realsense", b, scale, (927.17, 927.37, 651.32, 349.62, 1280, 720)))
    return Batch(rgb=rgb.to(device), depth=depth.to(device), depth_raw=depth.clone().to(device), grasps=labels,
                 meta=meta)  # fmt: skip
