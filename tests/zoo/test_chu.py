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


def test_the_originals_rpn_crop_and_beta_are_the_paper_recipe():
    """chu.toml builds the tf-faster-rcnn original: RPN conv 512, a 14x14 crop max-pooled to 7x7 and
    block 4 at stride 1 (a 7x7 grid out), RPN Smooth-L1 beta 1/9; cpu_chu keeps the earlier variant."""
    from model_zoo.config import load_zoo_config
    from model_zoo.dgcan.roi_head import pool_rois

    paper = load_zoo_config("chu").model.options
    assert (paper["gpn_channels"], paper["roi_crop"]) == (512, "crop7")
    assert paper["gpn_beta"] == pytest.approx(1 / 9)
    cpu = load_zoo_config("cpu_chu").model.options
    assert (cpu["gpn_channels"], cpu["gpn_beta"], cpu["roi_crop"]) == (0, 1.0, "align14")

    torch.manual_seed(0)
    model = chu(backbone="resnet18", **SMALL)  # the builder's defaults are the original's
    assert model.gpn.head.conv.out_channels == 512 and model.gpn.head.cls.in_channels == 512
    assert model.gpn.reg_beta == pytest.approx(1 / 9) and model.roi_crop == "crop7"
    old = chu(backbone="resnet18", gpn_channels=0, gpn_beta=1.0, roi_crop="align14", **SMALL)
    assert old.gpn.head.conv.out_channels == 256  # resnet18 res4
    feats = torch.randn(1, 256, 8, 8)
    rois = [torch.tensor([[10.0, 10.0, 90.0, 70.0]])]
    for m in (model, old):
        m.eval()
        pooled = pool_rois(feats, rois, output_size=14, stride=16)
        grid = m.head.res5(torch.nn.functional.max_pool2d(pooled, 2) if m is model else pooled)
        assert grid.shape[-2:] == (7, 7)
    # the RPN's beta: a regression error of 0.05 is quadratic under beta 1/9 (0.5 x^2 / beta)
    x = torch.tensor([0.05])
    assert float(torch.nn.functional.smooth_l1_loss(x, torch.zeros(1), beta=model.gpn.reg_beta)) == pytest.approx(
        0.5 * 0.05**2 * 9
    )
    with pytest.raises(ConfigError, match="roi_crop"):
        chu(backbone="resnet18", roi_crop="pool5", **SMALL)
