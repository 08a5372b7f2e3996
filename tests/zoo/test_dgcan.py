"""DGCAN: output shapes, gradients through both streams for every fusion, options, weights files."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from graspnet_planar.errors import ConfigError  # noqa: E402
from model_zoo.dgcan import DGCAN, dgcan  # noqa: E402
from model_zoo.dgcan.fusion import FUSIONS  # noqa: E402
from model_zoo.dgcan.targets import DEPTH_MODES  # noqa: E402

from .dgcan_helpers import SMALL, grasp_batch  # noqa: E402

LOSS_PARTS = {"loss", "gpn_cls", "gpn_reg", "roi_cls", "roi_grasp", "roi_score"}


def check_predictions(preds, batch, most):
    assert len(preds) == len(batch)
    h, w = batch.rgb.shape[-2:]
    for p in preds:
        assert p.ndim == 2 and p.shape[1] == 7 and p.shape[0] <= most
        assert p.dtype == torch.float32 and torch.isfinite(p).all()
        assert (p[:, 0] >= -0.5).all() and (p[:, 0] <= w - 0.5).all()
        assert (p[:, 1] >= -0.5).all() and (p[:, 1] <= h - 0.5).all()
        assert (p[:, 2] > 0).all() and (p[:, 3] > 0).all() and (p[:, 4] > 0).all()
        assert (p[:, 5] >= -math.pi / 2).all() and (p[:, 5] < math.pi / 2).all()
        assert (p[:, 6][:-1] >= p[:, 6][1:]).all()  # by descending score


@pytest.mark.parametrize("depth_mode", DEPTH_MODES)
def test_shapes_with_an_odd_image_size(depth_mode):
    torch.manual_seed(0)
    model = dgcan(backbone="resnet18", depth_mode=depth_mode, score_threshold=0.0, max_detections=10, **SMALL)
    assert isinstance(model, DGCAN) and model.name == "dgcan"
    batch = grasp_batch(2, 50, 70, grasps=3)  # not a multiple of 32: padded inside
    losses = model(batch)
    expected = LOSS_PARTS | ({"roi_depth_cls"} if depth_mode == "classification" else set())
    assert set(losses) == expected
    assert all(v.ndim == 0 and torch.isfinite(v) for v in losses.values())
    parts = sum(v for k, v in losses.items() if k != "loss")
    torch.testing.assert_close(losses["loss"], parts)
    assert model.training
    preds = model.predict(batch)
    assert model.training  # mode restored
    check_predictions(preds, batch, 10)
    assert all(p.shape[0] > 0 for p in preds)
    if depth_mode == "center":  # measured depth at the centre + 20 mm
        p = preds[0]
        d = batch.depth[0, 0, p[:, 1].round().long().clamp(0, 49), p[:, 0].round().long().clamp(0, 69)]
        torch.testing.assert_close(p[:, 2], d + 0.02)


def test_resnet50_at_a_small_size():
    torch.manual_seed(0)
    model = dgcan(score_threshold=0.0, max_detections=5, train_proposals=16, test_proposals=2, roi_samples=2)
    assert model.backbone.out_channels == 1024
    assert model.roi_head.head.out_features == 7 * 7 * 2048  # flattened res5, as the official code
    batch = grasp_batch(1, 48, 48, grasps=2)
    losses = model(batch)
    assert set(losses) == LOSS_PARTS and torch.isfinite(losses["loss"])
    check_predictions(model.predict(batch), batch, 5)


@pytest.mark.parametrize("fusion", FUSIONS)
def test_gradients_reach_both_streams(fusion):
    torch.manual_seed(0)
    model = dgcan(backbone="resnet18", fusion=fusion, **SMALL)
    batch = grasp_batch(1, 48, 64, grasps=3)
    batch.depth.requires_grad_(True)
    model(batch)["loss"].backward()
    rgb_conv = model.backbone.rgb_stream.stem[0].weight
    assert rgb_conv.grad is not None and rgb_conv.grad.abs().sum() > 0
    if fusion in ("sum", "concat", "lca"):
        depth_conv = model.backbone.depth_stream.stem[0].weight
        assert depth_conv.grad is not None and depth_conv.grad.abs().sum() > 0
        last = model.backbone.depth_stream.stages[-1][-1].conv2.weight  # deep inside the depth stream
        assert last.grad is not None and last.grad.abs().sum() > 0
    else:
        assert model.backbone.depth_stream is None
    if fusion == "rgb":
        assert batch.depth.grad is None or batch.depth.grad.abs().sum() == 0
    else:
        assert batch.depth.grad.abs().sum() > 0
    assert model.roi_head.grasp.weight.grad.abs().sum() > 0
    assert model.gpn.head.cls.weight.grad.abs().sum() > 0


def test_views_without_grasps_train_as_background():
    torch.manual_seed(0)
    model = dgcan(backbone="resnet18", **SMALL)
    losses = model(grasp_batch(1, 48, 48, empty=(0,)))
    assert torch.isfinite(losses["loss"])
    assert losses["roi_grasp"] == 0 and losses["roi_score"] == 0 and losses["gpn_reg"] == 0
    losses["loss"].backward()


def test_code_depth_init_zeroes_every_residual_branch():
    model = dgcan(backbone="resnet18", depth_init="code", norm="batch", **SMALL)
    from torchvision.ops import FrozenBatchNorm2d

    stream = model.backbone.depth_stream
    blocks = [block for stage in stream.stages for block in stage]
    assert all(isinstance(b.bn2, FrozenBatchNorm2d) and b.bn2.weight.abs().max() == 0 for b in blocks)
    # the RGB stream keeps the trainable BN asked for
    assert isinstance(model.backbone.rgb_stream.stages[0][0].bn2, torch.nn.BatchNorm2d)
    paper = dgcan(backbone="resnet18", depth_init="paper", **SMALL)
    assert all(b.bn2.weight.abs().min() > 0 for stage in paper.backbone.depth_stream.stages for b in stage)


def test_weights_from_a_local_file(tmp_path):
    from torchvision.models import resnet18, resnet34

    torch.manual_seed(5)
    reference = resnet18()
    path = tmp_path / "r18.pth"
    torch.save(reference.state_dict(), path)
    model = dgcan(backbone="resnet18", pretrained=str(path), **SMALL)
    torch.testing.assert_close(model.backbone.rgb_stream.stem[0].weight, reference.conv1.weight)
    torch.testing.assert_close(model.backbone.depth_stream.stem[0].weight, reference.conv1.weight)  # paper init
    torch.testing.assert_close(model.roi_head.head.res5[0].conv1.weight, reference.layer4[0].conv1.weight)
    bn = model.backbone.rgb_stream.stem[1]
    torch.testing.assert_close(bn.running_var, reference.bn1.running_var)
    code = dgcan(backbone="resnet18", pretrained=str(path), depth_init="code", **SMALL)
    assert not torch.equal(code.backbone.depth_stream.stem[0].weight, reference.conv1.weight)

    wrapped = tmp_path / "wrapped.pth"
    torch.save({"state_dict": {f"module.{k}": v for k, v in reference.state_dict().items()}}, wrapped)
    dgcan(backbone="resnet18", pretrained=str(wrapped), fusion="rgb", **SMALL)

    other = tmp_path / "r34.pth"
    torch.save(resnet34().state_dict(), other)
    with pytest.raises(ConfigError, match=r"r34\.pth does not fit this network: .*unexpected"):
        dgcan(backbone="resnet18", pretrained=str(other), **SMALL)
    bad = {k: v for k, v in reference.state_dict().items() if k != "layer1.0.conv1.weight"}
    bad["layer2.0.conv1.weight"] = torch.zeros(3, 3, 3, 3)
    torch.save(bad, tmp_path / "bad.pth")
    with pytest.raises(ConfigError, match=r"1 missing \(layer1\.0\.conv1\.weight\); 1 of the wrong shape"):
        dgcan(backbone="resnet18", pretrained=str(tmp_path / "bad.pth"), **SMALL)
    with pytest.raises(ConfigError, match="does not exist"):
        dgcan(backbone="resnet18", pretrained=str(tmp_path / "missing.pth"), **SMALL)
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match=r"junk\.pth cannot be read"):
        dgcan(backbone="resnet18", pretrained=str(tmp_path / "junk.pth"), **SMALL)


def test_rotated_nms_option_and_thresholds():
    torch.manual_seed(0)
    batch = grasp_batch(1, 48, 64)
    plain = dgcan(backbone="resnet18", score_threshold=0.0, **SMALL)
    with_nms = dgcan(backbone="resnet18", score_threshold=0.0, nms_iou=0.1, **SMALL)
    with_nms.load_state_dict(plain.state_dict())
    a, b = plain.predict(batch)[0], with_nms.predict(batch)[0]
    assert 0 < b.shape[0] <= a.shape[0]
    strict = dgcan(backbone="resnet18", score_threshold=1.0, **SMALL)
    assert strict.predict(batch)[0].shape == (0, 7)


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("fusion", "late", "fusion must be one of lca, rgb, rgd, sum, concat"),
        ("backbone", "resnet101", "backbone must be one of"),
        ("depth_init", "imagenet", "depth_init must be one of paper, code"),
        ("norm", "group", "norm must be one of frozen, batch"),
        ("attention_logits", "dot", "attention logits must be one of head, channel"),
        ("depth_mode", "bins", "depth_mode must be one of"),
        ("roi_pool", "max", "roi_pool must be one of flatten, avg"),
        ("reg_normalizer", "all", "reg_normalizer must be one of positives, samples"),
        ("lca_windows", (5, 3), "three window sizes"),
        ("depth_bin_range", (0.3,), "two values"),
        ("size_divisor", 24, "multiple of the backbone stride"),
    ],
)
def test_bad_options_are_config_errors(option, value, message):
    options = {"backbone": "resnet18", option: value}
    with pytest.raises(ConfigError, match=message):
        dgcan(**options)


def test_malformed_batches_are_config_errors():
    model = dgcan(backbone="resnet18", **SMALL)
    batch = grasp_batch(1, 64, 64)
    batch.grasps[0] = batch.grasps[0][:, :5]
    with pytest.raises(ConfigError, match=r"grasps\[0\] \(scene 0, realsense, view 0\) must be \(N, 7\)"):
        model(batch)
    batch = grasp_batch(1, 64, 64)
    batch.depth = batch.depth[..., :32]
    with pytest.raises(ConfigError, match="batch.depth"):
        model.predict(batch)


def test_mixed_precision_keeps_labels_and_outputs_in_float32():
    # bfloat16 autocast on the CPU stands in for the CUDA fp16 path of training
    torch.manual_seed(0)
    model = dgcan(backbone="resnet18", score_threshold=0.0, **SMALL)
    batch = grasp_batch(1, 48, 64, grasps=3)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        losses = model(batch)
        preds = model.predict(batch)
    assert all(v.dtype == torch.float32 and torch.isfinite(v) for v in losses.values())
    losses["loss"].backward()
    assert preds[0].dtype == torch.float32 and preds[0].shape[0] > 0
    assert (preds[0][:, 0] >= -0.5).all() and (preds[0][:, 0] <= 63.5).all()
