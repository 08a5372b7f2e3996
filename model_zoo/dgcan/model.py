"""DGCAN — Depth Guided Cross-modal Attention Network (Qin, Ma, Gao, Huang) — and its builder.

``DGCAN`` = :func:`~model_zoo.dgcan.fusion.build_rgbd_backbone` (two ResNet streams fused by LCA
after res2, res3, res4) → :class:`~model_zoo.dgcan.gpn.GraspProposalNetwork` on the fused res4
map → :class:`~model_zoo.dgcan.roi_head.GRoINet` (RoIAlign 14×14, res5, 6-D grasp outputs). It
implements :class:`model_zoo.api.GraspModel`: ``forward(batch)`` returns the losses (``loss`` and
its parts), ``predict(batch)`` the ranked grasps in batch pixels.

Images of any size are accepted: RGB and depth are padded (after normalisation, with zeros) at the
bottom and right to a multiple of ``size_divisor`` (32, as the official code); the GPN sees the
unpadded size for clipping and for which anchors may train, so outputs stay in the batch's own
pixel frame. Ground truth is every row of ``batch.grasps`` (the dataset keeps the force-closure
positives); the measured depth ``d_o`` is read from ``batch.depth`` (hole-filled and smoothed, as
the official code reads its filtered depth file).

Every option of :func:`dgcan` and the paper-vs-code choices are documented in ``docs/zoo-dgcan.md``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from graspnet_planar.errors import ConfigError
from graspnet_planar.gripper import GRASPNETAPI_GRASP_DEPTH
from model_zoo.api import COL_SCORE, Batch
from model_zoo.dgcan.backbone import stage_channels
from model_zoo.dgcan.fusion import RGBDBackbone, build_rgbd_backbone
from model_zoo.dgcan.gpn import GraspProposalNetwork
from model_zoo.dgcan.roi_head import GRoINet
from model_zoo.dgcan.targets import GraspCoder
from model_zoo.ops import grasp_hbb, rects_from_grasps

__all__ = ["DGCAN", "dgcan", "pad_to_multiple"]


def pad_to_multiple(x: torch.Tensor, divisor: int) -> torch.Tensor:
    """Zero-pad a (B, C, H, W) tensor at the bottom and right so that H and W are multiples of ``divisor``."""
    h, w = x.shape[-2:]
    ph, pw = (-h) % divisor, (-w) % divisor
    return F.pad(x, (0, pw, 0, ph)) if ph or pw else x


def check_batch(batch: Batch, *, training: bool) -> tuple[int, int]:
    """(H, W) of a well-formed batch; raises ConfigError naming what is off."""
    if batch.rgb.ndim != 4 or batch.rgb.shape[1] != 3:
        raise ConfigError(f"batch.rgb must be (B, 3, H, W), got {tuple(batch.rgb.shape)}")
    b, _, h, w = batch.rgb.shape
    if tuple(batch.depth.shape) != (b, 1, h, w):
        raise ConfigError(f"batch.depth must be ({b}, 1, {h}, {w}) like batch.rgb, got {tuple(batch.depth.shape)}")
    if training:
        if len(batch.grasps) != b:
            raise ConfigError(f"batch.grasps must hold {b} tensors (one per view), got {len(batch.grasps)}")
        for i, g in enumerate(batch.grasps):
            if g.ndim != 2 or g.shape[1] != 7:
                meta = batch.meta[i] if i < len(batch.meta) else None
                where = f" (scene {meta.scene}, {meta.camera}, view {meta.view})" if meta is not None else ""
                raise ConfigError(f"batch.grasps[{i}]{where} must be (N, 7) rows, got {tuple(g.shape)}")
    return h, w


class DGCAN(nn.Module):
    """The DGCAN detector (built by :func:`dgcan`).

    Parameters
    ----------
    backbone : RGBDBackbone
    gpn : GraspProposalNetwork
    roi_head : GRoINet
    size_divisor : int
        Padding multiple of the input.
    name : str
        Model name (``"dgcan"``).
    options : dict
        The builder's options (kept for checkpoints and logs).
    """

    def __init__(
        self,
        backbone: RGBDBackbone,
        gpn: GraspProposalNetwork,
        roi_head: GRoINet,
        *,
        size_divisor: int = 32,
        name: str = "dgcan",
        options: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        if size_divisor % backbone.stride:
            raise ConfigError(
                f"size_divisor must be a multiple of the backbone stride {backbone.stride}, got {size_divisor}"
            )
        self.backbone, self.gpn, self.roi_head = backbone, gpn, roi_head
        self.size_divisor = int(size_divisor)
        self.name = name
        self.options = dict(options or {})

    def features(self, batch: Batch) -> torch.Tensor:
        """Fused res4 features (B, C, H_p/16, W_p/16) of the padded batch."""
        rgb = pad_to_multiple(batch.rgb, self.size_divisor)
        # the padding is zero after normalisation: depth_mean in metres
        mean = self.backbone.depth_mean
        depth = pad_to_multiple(batch.depth - mean, self.size_divisor) + mean
        return self.backbone(rgb, depth)

    def forward(self, batch: Batch) -> dict[str, torch.Tensor]:
        """Training losses: ``loss`` (the total) and ``gpn_cls``, ``gpn_reg``, ``roi_cls``, ``roi_grasp``,
        ``roi_score`` (and ``roi_depth_cls`` with depth classification), each already weighted."""
        image_size = check_batch(batch, training=True)
        feats = self.features(batch)
        grasps = [g.float() for g in batch.grasps]  # labels stay float32 under autocast
        hulls = [grasp_hbb(rects_from_grasps(g)) for g in grasps]
        scores = [g[:, COL_SCORE] for g in grasps]
        proposals, losses = self.gpn(feats, image_size, hulls, scores)
        losses.update(self.roi_head.loss(feats, proposals, grasps, batch.depth[:, 0]))
        total = torch.stack([v for v in losses.values()]).sum()
        return {"loss": total, **losses}

    @torch.no_grad()
    def predict(self, batch: Batch) -> list[torch.Tensor]:
        """Ranked grasps ``(M_i, 7)`` — ``(u, v, d, w, h, θ, score)`` in batch pixels — per view.

        Runs in evaluation mode (the module's mode is restored afterwards).
        """
        image_size = check_batch(batch, training=False)
        was_training = self.training
        self.eval()
        try:
            feats = self.features(batch)
            proposals, _ = self.gpn(feats, image_size)
            return self.roi_head.predict(feats, proposals, batch.depth[:, 0], image_size)
        finally:
            self.train(was_training)


def _pair(value: Sequence[float], what: str) -> tuple[float, float]:
    vals = tuple(float(v) for v in value)
    if not vals and what == "depth_bin_range":
        raise ConfigError(
            "depth_bin_range = [] means 'from the training labels': zoo train resolves it "
            "(model_zoo.train.resolve_depth_bins) and stores the range in the checkpoint's recipe; "
            "to build the model directly give (min, max) in metres"
        )
    if len(vals) != 2:
        raise ConfigError(f"{what} needs two values (min, max), got {list(value)}")
    return vals[0], vals[1]


def dgcan(
    *,
    backbone: str = "resnet50",
    pretrained: str | os.PathLike[str] | None = None,
    depth_pretrained: str | os.PathLike[str] | None = None,
    depth_init: str = "paper",
    norm: str = "frozen",
    frozen_stages: int = -1,
    fusion: str = "lca",
    lca_windows: Sequence[int] = (5, 3, 3),
    lca_heads: int = 8,
    attention_logits: str = "head",
    positional_encoding: bool = True,
    lca_fuse_with_encoding: bool = False,
    depth_mean: float = 0.45317,
    depth_std: float = 0.07838,
    depth_mode: str = "regression",
    depth_bins: int = 40,
    depth_bin_range: Sequence[float] = (0.3, 0.7),
    center_offset: float = GRASPNETAPI_GRASP_DEPTH,
    grasp_target_stds: Sequence[float] = (0.1, 0.1, 0.01, 0.2, 0.2, 1.0, 1.0),
    anchor_sizes: Sequence[float] = (32, 64, 128, 256),
    anchor_ratios: Sequence[float] = (0.5, 1.0, 2.0),
    gpn_pos_iou: float = 0.7,
    gpn_neg_iou: float = 0.3,
    gpn_min_pos_iou: float = 0.5,
    gpn_samples: int = 512,
    gpn_pos_fraction: float = 0.5,
    allowed_border: float = 0.0,
    train_pre_nms: int = 12000,
    train_proposals: int = 2000,
    test_pre_nms: int = 6000,
    test_proposals: int = 1000,
    proposal_nms_iou: float = 0.7,
    roi_pos_iou: float = 0.5,
    roi_neg_iou: float = 0.5,
    roi_samples: int = 512,
    roi_pos_fraction: float = 0.25,
    roi_pool: str = "flatten",
    reg_normalizer: str = "positives",
    gpn_reg_weight: float = 1.0,
    grasp_weight: float = 1.0,
    score_weight: float = 4.0,
    score_threshold: float = 0.5,
    max_depth_offset: float | None = 0.05,
    nms_iou: float | None = None,
    max_detections: int = 1000,
    size_divisor: int = 32,
) -> DGCAN:
    """Build DGCAN (defaults: the paper; every option is a key of the TOML ``[model]`` table).

    Parameters
    ----------
    backbone : {"resnet50", "resnet18", "resnet34"}
        ResNet of both streams (the paper: ResNet-50; the smaller ones for quick tests).
    pretrained : path, optional
        Local torchvision ResNet ``state_dict`` for the RGB stream and res5 (ImageNet weights).
    depth_pretrained : path, optional
        Weights of the depth stream (``depth_init="paper"``); defaults to ``pretrained``.
    depth_init : {"paper", "code"}
        Depth stream as the paper (ImageNet-initialised, ``norm``) or the official code (random,
        zero-initialised residuals, frozen BN).
    norm : {"frozen", "batch"}
        Frozen BN (the code; right with pretrained weights) or trainable BN (training from scratch).
    frozen_stages : int
        Stages without gradients in both streams (-1: none, the code).
    fusion : {"lca", "rgb", "rgd", "sum", "concat"}
        Multi-modal fusion (the paper's Table V).
    lca_windows : 3 ints
        LCA windows after res2, res3, res4: (5, 3, 3).
    lca_heads : int
        LCA heads (8).
    attention_logits : {"head", "channel"}
        Per-head dot-product logits (the paper) or per-channel products (the official code).
    positional_encoding : bool
        Sine positional encodings on queries and keys.
    lca_fuse_with_encoding : bool
        Concatenate the position-encoded query (the code) instead of the plain one (the paper).
    depth_mean, depth_std : float
        Depth normalisation of the backbone input, metres (the code's RealSense statistics).
    depth_mode : {"regression", "classification", "center"}
        Grasp depth (the paper's Table IV).
    depth_bins, depth_bin_range : int, (float, float)
        Depth classes and their range in metres (``"classification"``); ``[]`` in a recipe: the
        training labels' range, as the paper ("from the maximum to the minimum depth value of
        scenes", ≈ 6 mm bins), filled in by ``zoo train`` (:func:`model_zoo.train.resolve_depth_bins`).
    center_offset : float
        Metres added to the measured centre depth (``"center"``).
    grasp_target_stds : 7 floats
        Stds of ``(t_u, t_v, t_d [m], t_w, t_h, t_sin, t_cos)``.
    anchor_sizes, anchor_ratios : floats
        GPN anchors: 32–256 px, ratios ``h/w`` 0.5, 1, 2; stride 16.
    gpn_pos_iou, gpn_neg_iou, gpn_min_pos_iou : float
        GPN assignment (0.7, 0.3, 0.5 with low-quality matches).
    gpn_samples, gpn_pos_fraction : int, float
        Anchors per image (512) and largest positive share (1:1).
    allowed_border : float
        How far (px) a training anchor may stick out of the image (0; negative: any).
    train_pre_nms, train_proposals, test_pre_nms, test_proposals : int
        Proposals before / after the GPN's NMS (12000 / 2000 training, 6000 / 1000 testing).
    proposal_nms_iou : float
        The GPN's NMS threshold (0.7).
    roi_pos_iou, roi_neg_iou : float
        RoI assignment (0.5, 0.5, no low-quality matches).
    roi_samples, roi_pos_fraction : int, float
        RoIs per image (512) and largest positive share (1:3).
    roi_pool : {"flatten", "avg"}
        res5 output flattened (the code) or averaged.
    reg_normalizer : {"positives", "samples"}
        Regression losses divided by the positives (the paper) or all samples (the code).
    gpn_reg_weight, grasp_weight, score_weight : float
        ``λ1 = 1``, ``λ2 = 1``, ``λ3 = 4``.
    score_threshold : float
        Least graspable probability kept at inference (0.5).
    max_depth_offset : float or None
        Inference drops regressed depths with ``|d − d_o| ≥`` this (0.05 m, the code); None keeps all.
    nms_iou : float or None
        Rotated NMS of the final grasps (off: None, as the code).
    max_detections : int
        Most grasps per view.
    size_divisor : int
        Inputs are padded to a multiple of this (32).

    Returns
    -------
    DGCAN
    """
    options = {k: v for k, v in locals().items()}
    extractor, res5 = build_rgbd_backbone(
        backbone=backbone,
        fusion=fusion,
        norm=norm,  # type: ignore[arg-type]
        pretrained=pretrained,
        depth_pretrained=depth_pretrained,
        depth_init=depth_init,  # type: ignore[arg-type]
        frozen_stages=frozen_stages,
        lca_windows=lca_windows,
        lca_heads=lca_heads,
        attention_logits=attention_logits,  # type: ignore[arg-type]
        positional_encoding=positional_encoding,
        lca_fuse_with_encoding=lca_fuse_with_encoding,
        depth_mean=depth_mean,
        depth_std=depth_std,
    )
    coder = GraspCoder(
        depth_mode,
        stds=grasp_target_stds,
        bins=depth_bins,
        bin_range=(  # an unresolved [] is no error where no class is used
            _pair(depth_bin_range, "depth_bin_range")
            if depth_mode == "classification" or depth_bin_range
            else (0.3, 0.7)
        ),
        center_offset=center_offset,
    )
    gpn = GraspProposalNetwork(
        extractor.out_channels,
        stride=extractor.stride,
        anchor_sizes=anchor_sizes,
        anchor_ratios=anchor_ratios,
        pos_iou=gpn_pos_iou,
        neg_iou=gpn_neg_iou,
        min_pos_iou=gpn_min_pos_iou,
        score_aware=True,
        samples=gpn_samples,
        pos_fraction=gpn_pos_fraction,
        allowed_border=allowed_border,
        train_pre_nms=train_pre_nms,
        train_post_nms=train_proposals,
        test_pre_nms=test_pre_nms,
        test_post_nms=test_proposals,
        nms_iou=proposal_nms_iou,
        reg_normalizer=reg_normalizer,
        reg_weight=gpn_reg_weight,
    )
    roi_head = GRoINet(
        res5,
        stage_channels(backbone)[3],
        coder,
        pool=roi_pool,
        stride=extractor.stride,
        pos_iou=roi_pos_iou,
        neg_iou=roi_neg_iou,
        samples=roi_samples,
        pos_fraction=roi_pos_fraction,
        reg_normalizer=reg_normalizer,
        grasp_weight=grasp_weight,
        score_weight=score_weight,
        score_threshold=score_threshold,
        max_depth_offset=max_depth_offset,
        nms_iou=nms_iou,
        max_detections=max_detections,
    )
    return DGCAN(extractor, gpn, roi_head, size_divisor=size_divisor, name="dgcan", options=options)
