"""Chu et al.: angle classes and boxes (hand-made), forward losses and predicted grasps."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from graspnet_planar.errors import ConfigError  # noqa: E402
from model_zoo.baselines.chu import Chu, angle_class, chu, class_angle, unrotated_boxes  # noqa: E402

from .dgcan_helpers import SMALL, grasp_batch  # noqa: E402


def test_angle_classes_are_ten_degree_bins_from_minus_ninety():
    degrees = torch.tensor([-90.0, -86.0, -84.0, 0.0, 4.9, 5.1, 44.0, 84.0, 86.0, 89.9])
    cls = angle_class(torch.deg2rad(degrees))
    assert cls.tolist() == [1, 1, 2, 10, 10, 11, 14, 18, 19, 19]
    # θ + π is the same jaw, so the same class
    assert angle_class(torch.deg2rad(degrees) + math.pi).tolist() == cls.tolist()
    back = torch.rad2deg(class_angle(torch.arange(1, 20)))
    expected = torch.arange(-90.0, 91.0, 10.0)
    expected[-1] = -90.0  # +90° is −90° in the canonical range
    torch.testing.assert_close(back, expected, atol=1e-4, rtol=0)


def test_the_box_is_the_unrotated_rectangle():
    g = torch.tensor([[50.0, 40.0, 0.5, 30.0, 10.0, 1.2, 0.8]])
    torch.testing.assert_close(unrotated_boxes(g), torch.tensor([[35.0, 35.0, 65.0, 45.0]]))


def test_forward_and_predict_shapes():
    torch.manual_seed(0)
    small = {k: v for k, v in SMALL.items()}
    model = chu(backbone="resnet18", score_threshold=0.0, max_detections=12, **small)
    assert isinstance(model, Chu) and model.name == "chu"
    assert model.cls.out_features == 20 and model.box.out_features == 80
    assert model.backbone.fusion == "rgd" and model.backbone.depth_stream is None
    # the original freezes conv1 and block 1
    assert not any(p.requires_grad for p in model.backbone.rgb_stream.stem.parameters())
    assert all(p.requires_grad for p in model.backbone.rgb_stream.stages[1].parameters())
    batch = grasp_batch(2, 50, 70, grasps=3)
    losses = model(batch)
    assert set(losses) == {"loss", "gpn_cls", "gpn_reg", "roi_cls", "roi_box"}
    assert all(torch.isfinite(v) for v in losses.values())
    losses["loss"].backward()
    assert model.cls.weight.grad.abs().sum() > 0 and model.box.weight.grad.abs().sum() > 0
    preds = model.predict(batch)
    assert model.training
    assert len(preds) == 2
    for b, p in enumerate(preds):
        assert p.shape[1] == 7 and 0 < p.shape[0] <= 12 and torch.isfinite(p).all()
        assert (p[:, 6][:-1] >= p[:, 6][1:]).all()
        # angles are class angles; depth = measured depth at the centre + 2 cm
        steps = (p[:, 5] + math.pi / 2) / (math.pi / 18)
        torch.testing.assert_close(steps, steps.round(), atol=1e-4, rtol=0)
        d = batch.depth[b, 0, p[:, 1].round().long().clamp(0, 49), p[:, 0].round().long().clamp(0, 69)]
        torch.testing.assert_close(p[:, 2], d + 0.02)


def test_empty_views_and_bad_options():
    torch.manual_seed(0)
    model = chu(backbone="resnet18", **SMALL)
    losses = model(grasp_batch(1, 48, 48, empty=(0,)))
    assert losses["roi_box"] == 0 and torch.isfinite(losses["loss"])
    with pytest.raises(ConfigError, match="angle_classes"):
        chu(backbone="resnet18", angle_classes=1)
    with pytest.raises(ConfigError, match="backbone must be one of"):
        chu(backbone="vgg16")
