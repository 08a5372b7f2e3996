"""Shared checks of the two dense baselines (GG-CNN2, GR-ConvNet): a hand-made batch and an overfit run."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import torch

from graspnet_planar.camera import CameraIntrinsics
from model_zoo.api import Batch, ViewMeta
from model_zoo.data import ShardDataset, collate_views


def synthetic_batch(height: int = 45, width: int = 78, batch: int = 2) -> Batch:
    """Two views of odd size with a few labels (a plane at 0.6 m and a box at 0.55 m)."""
    gen = torch.Generator().manual_seed(0)
    depth = torch.full((batch, 1, height, width), 0.6)
    depth[:, :, 10:30, 20:50] = 0.55
    raw = depth.clone()
    raw[:, :, ::7, ::5] = 0.0
    grasps = [
        torch.tensor([[35.0, 20.0, 0.57, 24.0, 6.0, 0.3, 0.9], [60.0, 35.0, 0.62, 20.0, 6.0, -1.2, 0.4]]),
        torch.zeros(0, 7),
    ][:batch]
    meta = [
        ViewMeta(scene=0, camera="realsense", view=i, scale=0.125, intrinsics=CameraIntrinsics.preset("realsense"))
        for i in range(batch)
    ]
    return Batch(rgb=torch.randn(batch, 3, height, width, generator=gen), depth=depth, depth_raw=raw, grasps=grasps,
                 meta=meta)  # fmt: skip


def shard_batch(root, scale: float = 0.0625) -> Batch:
    """One real view of the tiny shards (realsense, scene 0), 80×45 at the default scale."""
    with ShardDataset(root, scale=scale, cameras="realsense", scenes=[0]) as ds:
        return collate_views([ds[0]])


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Run torch on one thread: on the shared 2-core test machine small convolutions are several
    times faster without intra-op threads competing with the other processes."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def overfit(model: torch.nn.Module, batch: Batch, steps: int, lr: float) -> tuple[float, float]:
    """Train on one batch with Adam; (first loss, the lowest of the last three)."""
    torch.manual_seed(0)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    model.train()
    losses = []
    with one_thread():
        for _ in range(steps):
            loss = model(batch)["loss"]
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
    return losses[0], min(losses[-3:])


def check_predictions(preds: list[torch.Tensor], batch: Batch) -> None:
    assert len(preds) == len(batch)
    height, width = batch.rgb.shape[-2:]
    for p in preds:
        assert p.ndim == 2 and p.shape[1] == 7 and p.dtype == torch.float32
        assert bool(torch.isfinite(p).all())
        assert bool(
            (p[:, 0] >= 0).all() and (p[:, 0] < width).all() and (p[:, 1] >= 0).all() and (p[:, 1] < height).all()
        )
        assert bool((p[:, 2] > 0).all() and (p[:, 3] >= 0).all() and (p[:, 4] > 0).all())
        assert bool((p[:, 5] >= -math.pi / 2).all() and (p[:, 5] < math.pi / 2).all())
        assert bool((p[1:, 6] <= p[:-1, 6]).all())  # by descending score


def nearest_label_distance(pred: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Pixel distance of each prediction's centre to the nearest label centre."""
    return torch.cdist(pred[:, :2], labels[:, :2]).min(dim=1).values
