"""GG-CNN2: parameter count of the published network, shapes at any size, gradients, an overfit run."""

from __future__ import annotations

import pytest
import torch

from graspnet_planar.errors import ConfigError
from model_zoo.baselines.ggcnn2 import GGCNN2, ggcnn2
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


def test_parameter_count_is_the_published_one():
    assert _params(ggcnn2(depth_mode="center")) == 66_676  # the four maps of dougsm/ggcnn's GG-CNN2
    assert _params(ggcnn2()) == 66_676 + 17  # + the 1×1 depth-offset head
    assert _params(ggcnn2(input="rgbd", depth_mode="center")) == 66_676 + 3 * 11 * 11 * 16


@one_thread()
def test_forward_and_predict_at_an_odd_size():
    batch = synthetic_batch(45, 78)
    model = ggcnn2()
    assert isinstance(model, GGCNN2) and model.name == "ggcnn2"
    maps = model.maps(batch)
    assert maps.shape == (2, 5, 45, 78)
    losses = model(batch)
    assert {"loss", "loss_quality", "loss_depth_offset"} <= set(losses) and losses["loss"].ndim == 0
    losses["loss"].backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and bool(torch.isfinite(p.grad).all()), name
    assert float(model.net.features[0].weight.grad.abs().sum()) > 0  # reaches the first layer
    model.eval()
    check_predictions(model.predict(batch), batch)


def test_registry_builds_it_from_recipe_options():
    model = build_model({"name": "ggcnn2", "depth_mode": "center", "peak_min_distance": 3})
    assert isinstance(model, GGCNN2) and model.spec.depth_mode == "center" and model.spec.channels == 4
    with pytest.raises(ConfigError):
        ggcnn2(input="rgbd-x")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        ggcnn2(width_scale=-1.0)


def test_overfits_one_view_and_finds_its_grasps(tiny_shards):
    batch = shard_batch(tiny_shards)
    model = ggcnn2(peak_min_distance=2)
    first, last = overfit(model, batch, steps=60, lr=3e-3)
    assert last < first / 3, (first, last)  # the stated factor: 3× in 60 Adam steps
    model.eval()
    preds = model.predict(batch)
    check_predictions(preds, batch)
    top = preds[0][:5]
    assert len(top) >= 1
    assert float(nearest_label_distance(top, batch.grasps[0]).median()) < 3.0  # on the labelled objects
