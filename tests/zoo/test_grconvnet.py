"""GR-ConvNet: parameter counts of the published networks, shapes at any size, gradients, an overfit run."""

from __future__ import annotations

import pytest
import torch

from graspnet_planar.errors import ConfigError
from model_zoo.baselines.grconvnet import GRConvNet, grconvnet
from model_zoo.registry import build_model

from .dense_models import (
    check_predictions,
    nearest_label_distance,
    one_thread,
    overfit,
    shard_batch,
    synthetic_batch,
)


def _params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def test_parameter_counts_are_the_published_ones():
    assert _params(grconvnet(depth_mode="center")) == 1_900_900  # RGB-D, 32 channels (grconvnet3)
    assert _params(grconvnet(channel_size=16, depth_mode="center")) == 479_156
    assert _params(grconvnet(input="d", depth_mode="center")) == 1_893_124
    assert _params(grconvnet()) == 1_900_900 + 32 * 4 + 1  # + the 2×2 depth-offset head


@one_thread()
def test_forward_and_predict_at_an_odd_size():
    batch = synthetic_batch(45, 78)
    model = grconvnet(channel_size=8)
    assert isinstance(model, GRConvNet) and model.name == "grconvnet"
    assert model.maps(batch).shape == (2, 5, 45, 78)
    losses = model(batch)
    losses["loss"].backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and bool(torch.isfinite(p.grad).all()), name
    rgb_grad = model.net.conv1.weight.grad[:, :3].abs().sum()
    depth_grad = model.net.conv1.weight.grad[:, 3].abs().sum()
    assert float(rgb_grad) > 0 and float(depth_grad) > 0  # both modalities feed the first layer
    model.eval()
    check_predictions(model.predict(batch), batch)


def test_registry_and_option_checks():
    model = build_model({"name": "grconvnet", "channel_size": 8, "dropout": 0.0, "input": "d"})
    assert isinstance(model, GRConvNet) and model.net.conv1.in_channels == 1
    with pytest.raises(ConfigError, match="channel_size"):
        grconvnet(channel_size=0)
    with pytest.raises(ConfigError, match="dropout"):
        grconvnet(dropout=1.0)


def test_overfits_one_view_and_finds_its_grasps(tiny_shards):
    batch = shard_batch(tiny_shards)
    model = grconvnet(channel_size=8, dropout=0.0, peak_min_distance=2)
    first, last = overfit(model, batch, steps=40, lr=3e-3)
    assert last < first / 3, (first, last)  # the stated factor: 3× in 40 Adam steps
    model.eval()
    preds = model.predict(batch)
    check_predictions(preds, batch)
    assert len(preds[0]) >= 1
    assert float(nearest_label_distance(preds[0][:5], batch.grasps[0]).median()) < 3.0
