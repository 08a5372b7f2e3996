"""The paper recipes do what the paper (or its released code) did, one test per deviation of issue 12;
the cpu_* recipes keep what was measured to train from scratch on CPU (docs/zoo-dgcan.md)."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from graspnet_planar.errors import ConfigError  # noqa: E402
from model_zoo.config import load_zoo_config  # noqa: E402
from model_zoo.dgcan.gpn import GraspProposalNetwork  # noqa: E402
from model_zoo.registry import build_model  # noqa: E402

from .dgcan_helpers import SMALL  # noqa: E402

PAPER = ("dgcan_r50", "dgcan_cls", "dgcan_center", "dgcan_rgb", "dgcan_rgd", "dgcan_sum", "dgcan_concat",
         "dgcan_r50_cd")  # fmt: skip
SMALL_SET = [f"model.{k}={v}" for k, v in SMALL.items()] + ["model.backbone='resnet18'"]


def lca_modules(model: torch.nn.Module) -> list[torch.nn.Module]:
    return [m for m in model.modules() if type(m).__name__ == "LocalCrossAttention"]


@pytest.mark.parametrize("name", PAPER)
def test_dgcan_paper_recipes_are_the_released_code(name: str) -> None:
    """(2) refinement on, (3) per-channel logits + the encoded query concatenated, (4) the code's
    depth stream, (5) regression losses over all samples, (7) depth bins from the data."""
    cfg = load_zoo_config(name)
    m = cfg.model.options
    assert cfg.data.refine_labels and cfg.data.refine_top_fraction == 0.1 and m["depth_bin_range"] == ()
    assert (cfg.data.refine_nms_distance, cfg.data.refine_nms_angle_deg) == (0.02, 10.0)
    assert (m["attention_logits"], m["lca_fuse_with_encoding"], m["depth_init"], m["reg_normalizer"]) == (
        "channel", True, "code", "samples"
    )  # fmt: skip


def test_the_paper_dgcan_builds_those_modules() -> None:
    from torchvision.ops import FrozenBatchNorm2d

    cfg = load_zoo_config("dgcan_r50", SMALL_SET)
    torch.manual_seed(0)
    model = build_model(cfg)
    lca = lca_modules(model)
    assert len(lca) == 3 and all(x.logits == "channel" and x.fuse_with_encoding for x in lca)
    blocks = [b for stage in model.backbone.depth_stream.stages for b in stage]
    assert all(isinstance(b.bn2, FrozenBatchNorm2d) and b.bn2.weight.abs().max() == 0 for b in blocks)
    assert model.gpn.reg_normalizer == "samples" and model.roi_head.reg_normalizer == "samples"
    # cpu_dgcan keeps its measured variant
    cpu = build_model(load_zoo_config("cpu_dgcan", SMALL_SET))
    assert all(x.logits == "head" and not x.fuse_with_encoding for x in lca_modules(cpu))
    assert all(b.bn2.weight.abs().min() > 0 for stage in cpu.backbone.depth_stream.stages for b in stage)
    assert not load_zoo_config("cpu_dgcan").data.refine_labels


def test_regression_normalised_by_all_samples_on_a_hand_example() -> None:
    """(5) One ground truth exactly on one of 16 anchors, every delta 0.5: the smooth-L1 sum of the
    positive is 4 x 0.125 = 0.5; divided by the positives (1) or by the 16 sampled anchors."""
    losses = {}
    for normalizer in ("positives", "samples"):
        gpn = GraspProposalNetwork(4, anchor_sizes=(16,), anchor_ratios=(1.0,), samples=16, allowed_border=-1.0,
                                   reg_normalizer=normalizer)  # fmt: skip
        anchors = gpn.anchors((4, 4), torch.device("cpu"))
        assert anchors.shape == (16, 4)
        logits = torch.zeros(1, 16)
        deltas = torch.full((1, 16, 4), 0.5)
        out = gpn.loss(logits, deltas, anchors, (64, 64), [anchors[5:6].clone()], [torch.ones(1)])
        losses[normalizer] = float(out["gpn_reg"])
    assert losses["positives"] == pytest.approx(0.5)
    assert losses["samples"] == pytest.approx(0.5 / 16)


@pytest.mark.parametrize("name", ["ggcnn2", "grconvnet"])
def test_dense_baselines_as_the_paper_ran_them(name: str) -> None:
    """(6) centre depth + 20 mm (no depth-offset head), binary Q, peaks 20 px apart above 0.2; the
    cpu_* recipes keep the stronger variant."""
    cfg = load_zoo_config(name)
    model = build_model(cfg)
    spec = model.spec
    assert (spec.depth_mode, spec.quality, spec.peak_min_distance, spec.peak_threshold) == ("center", "binary", 20, 0.2)
    assert spec.channels == 4 and spec.center_offset == pytest.approx(0.02)  # no offset map
    assert cfg.data.refine_labels
    ours = build_model(load_zoo_config(f"cpu_{name}")).spec
    assert (ours.depth_mode, ours.quality, ours.peak_min_distance, ours.peak_threshold) == ("offset", "score", 5, None)
    assert ours.channels == 5
    demo = build_model(load_zoo_config("demo_tiny")).spec
    assert (demo.depth_mode, demo.peak_threshold) == ("offset", None)


def test_depth_bins_from_the_training_labels(tiny_shards) -> None:
    """(7) dgcan_cls: 40 bins over the training labels' depth range (the paper: ~6 mm on GraspNet)."""
    import numpy as np

    from graspnet_planar.shards import ShardReader, read_manifest
    from model_zoo.train import make_dataset, resolve_depth_bins

    cfg = load_zoo_config("dgcan_cls", ["data.train_scenes='0-1'", "data.cameras=['realsense', 'kinect']"])
    assert cfg.model.options["depth_bin_range"] == () and "depth_bins" not in cfg.model.options  # 40: the builder's
    with pytest.raises(ConfigError, match="from the training labels"):
        build_model(cfg)
    dataset = make_dataset(cfg, tiny_shards, train=True)
    resolved = resolve_depth_bins(cfg, dataset)
    d = []
    for entry in read_manifest(tiny_shards)["shards"]:
        with ShardReader(tiny_shards / entry["file"]) as reader:
            for view in reader:
                d.append(view.grasps.d[view.grasps.friction_coefficient > 0])
    d = np.concatenate(d)
    lo, hi = resolved.model.options["depth_bin_range"]
    assert lo <= d.min() < lo + 0.001 and hi - 0.001 < d.max() <= hi
    model = build_model(load_zoo_config("dgcan_cls", [*SMALL_SET, f"model.depth_bin_range=[{lo}, {hi}]"]))
    assert model.roi_head.coder.bin_range == (lo, hi)
    # a recipe with a range is left alone
    fixed = load_zoo_config("dgcan_cls", ["model.depth_bin_range=[0.3, 0.7]"])
    assert resolve_depth_bins(fixed, dataset) is fixed
