"""GRoI-Net: RoIAlign on the fused res4 map, the res5 head and the 6-D grasp outputs.

Per RoI: ``roi_align`` to 14×14 (``aligned=True``, ``sampling_ratio=0``, scale 1/16 — the official
mmcv setting), the ResNet's res5 stage (stride 2 → 7×7), then either flattened (the official code:
7·7·2048 = 100,352 inputs for ResNet-50) or averaged (``pool="avg"``), and three linear layers:
``cls`` (2: background, grasp; softmax cross-entropy), ``score`` (1: grasp quality; Smooth-L1,
weight ``λ3`` = 4) and ``grasp`` (the :class:`~model_zoo.dgcan.targets.GraspCoder` deltas;
Smooth-L1, weight ``λ2`` = 1), plus ``depth`` logits when the depth is classified.

Training: ground-truth hulls join the proposals; score-aware assignment (IoU over 0.5 positive,
under 0.5 negative, no low-quality matches); 512 RoIs per image with at most a quarter positive
(the paper's 1:3). The classification loss is averaged over the sampled RoIs, the regression
losses are summed over positives and divided by the number of positives (the paper) or of sampled
RoIs (the official code), see ``reg_normalizer``.

Inference (the official code): keep RoIs whose grasp probability exceeds ``score_threshold``
(0.5), decode, drop grasps whose regressed depth offset is ``≥ max_depth_offset`` (50 mm) or whose
centre lies outside the image, rank by the *score head* (not the class probability); rotated NMS
is off unless ``nms_iou`` is given (the paper mentions NMS only after the GPN; the code has none
at this stage and leaves it to the evaluation's grasp NMS).

Pixel frames: our boxes use the pixel-centre origin, torchvision's ``roi_align(aligned=True)`` the
pixel-corner one, so boxes are shifted by +0.5 px before pooling.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.ops import roi_align

from graspnet_planar.errors import ConfigError
from model_zoo.api import COL_D, COL_SCORE, COL_U, COL_V
from model_zoo.dgcan.gpn import REG_NORMALIZERS, assign, sample
from model_zoo.dgcan.targets import GraspCoder, sample_depth
from model_zoo.ops import grasp_hbb, rects_from_grasps, rotated_nms

__all__ = ["POOLS", "GRoINet", "ResRoIHead", "RoITargets", "pool_rois"]

#: How res5 features become one vector per RoI.
POOLS = ("flatten", "avg")

#: RoIs run through res5 at once at inference (bounds the memory of 1000-proposal images).
_INFERENCE_CHUNK = 256


def pool_rois(
    features: torch.Tensor, rois: Sequence[torch.Tensor], *, output_size: int = 14, stride: int = 16
) -> torch.Tensor:
    """RoIAlign of per-image boxes (pixel-centre frame) on a stride-``stride`` feature map.

    Parameters
    ----------
    features : (B, C, H_f, W_f) tensor
    rois : B tensors (K_i, 4)
        ``(u1, v1, u2, v2)`` in image pixels.
    output_size : int
        Side of the pooled grid (14).
    stride : int
        Feature stride (16).

    Returns
    -------
    (Σ K_i, C, output_size, output_size) tensor
    """
    # float32 boxes (half precision cannot hold pixel coordinates of a 1280-px image); pooled in
    # float32 as torchvision's autocast rule does, returned in the features' dtype
    boxes = [r.float() + 0.5 for r in rois]
    pooled = roi_align(features.float(), boxes, output_size, spatial_scale=1.0 / stride, sampling_ratio=0, aligned=True)
    return pooled.to(features.dtype)


class ResRoIHead(nn.Module):
    """res5 on pooled RoIs, flattened or averaged to one vector per RoI.

    Parameters
    ----------
    res5 : nn.Module
        A ResNet ``layer4`` (stride 2).
    channels : int
        Its output channels.
    pool : {"flatten", "avg"}
    pooled_size : int
        Side of the RoIAlign grid (14 → 7×7 after res5).
    """

    def __init__(self, res5: nn.Module, channels: int, *, pool: str = "flatten", pooled_size: int = 14) -> None:
        super().__init__()
        if pool not in POOLS:
            raise ConfigError(f"roi_pool must be one of {', '.join(POOLS)}, got {pool!r}")
        self.res5, self.pool = res5, pool
        side = math.ceil(pooled_size / 2)
        self.out_features = channels * side * side if pool == "flatten" else channels

    def forward(self, pooled: torch.Tensor) -> torch.Tensor:
        """(R, C4, S, S) pooled features → (R, out_features)."""
        x = self.res5(pooled)
        return x.flatten(1) if self.pool == "flatten" else x.mean(dim=(2, 3))


@dataclass
class RoITargets:
    """Sampled RoIs of a batch and their targets (positives first within each image)."""

    rois: list[torch.Tensor]  # B × (K_i, 4)
    labels: torch.Tensor  # (K,) int64, 1 grasp / 0 background
    positive: torch.Tensor  # (K,) bool
    grasp_targets: torch.Tensor  # (P, num_regression)
    depth_classes: torch.Tensor | None  # (P,) int64
    score_targets: torch.Tensor  # (P,)


class GRoINet(nn.Module):
    """The second stage of DGCAN (see the module docstring).

    Parameters
    ----------
    res5 : nn.Module
        A ResNet ``layer4``.
    res5_channels : int
        Its output channels.
    coder : GraspCoder
        Target encoding and decoding (depth mode).
    pool : {"flatten", "avg"}
    pooled_size, stride : int
        RoIAlign grid side (14) and feature stride (16).
    pos_iou, neg_iou : float
        Assignment thresholds (0.5, 0.5).
    samples, pos_fraction : int, float
        RoIs per image and their largest positive share (512, 0.25).
    reg_normalizer : {"positives", "samples"}
    grasp_weight, score_weight : float
        ``λ2`` and ``λ3``.
    score_threshold : float
        Least grasp probability kept at inference.
    max_depth_offset : float or None
        Largest ``|d − d_o|`` kept at inference (metres; depth regression only; None keeps all).
    nms_iou : float or None
        Rotated-NMS threshold at inference; None (default) for none.
    max_detections : int
        Most grasps returned per image.
    """

    def __init__(
        self,
        res5: nn.Module,
        res5_channels: int,
        coder: GraspCoder,
        *,
        pool: str = "flatten",
        pooled_size: int = 14,
        stride: int = 16,
        pos_iou: float = 0.5,
        neg_iou: float = 0.5,
        samples: int = 512,
        pos_fraction: float = 0.25,
        reg_normalizer: str = "positives",
        grasp_weight: float = 1.0,
        score_weight: float = 4.0,
        score_threshold: float = 0.5,
        max_depth_offset: float | None = 0.05,
        nms_iou: float | None = None,
        max_detections: int = 1000,
    ) -> None:
        super().__init__()
        if reg_normalizer not in REG_NORMALIZERS:
            raise ConfigError(f"reg_normalizer must be one of {', '.join(REG_NORMALIZERS)}, got {reg_normalizer!r}")
        if samples < 1 or not 0.0 < pos_fraction <= 1.0:
            raise ConfigError(f"RoI sampling needs samples ≥ 1 and 0 < pos_fraction ≤ 1, got {samples}, {pos_fraction}")
        if max_detections < 1:
            raise ConfigError(f"max_detections must be ≥ 1, got {max_detections}")
        self.head = ResRoIHead(res5, res5_channels, pool=pool, pooled_size=pooled_size)
        self.coder = coder
        n = self.head.out_features
        self.cls = nn.Linear(n, 2)
        self.score = nn.Linear(n, 1)
        self.grasp = nn.Linear(n, coder.num_regression)
        self.depth = nn.Linear(n, coder.bins) if coder.bins else None
        nn.init.normal_(self.cls.weight, std=0.01)
        for layer in (self.score, self.grasp):
            nn.init.normal_(layer.weight, std=0.001)
        if self.depth is not None:
            nn.init.normal_(self.depth.weight, std=0.01)
        layers: tuple[nn.Linear | None, ...] = (self.cls, self.score, self.grasp, self.depth)
        for part in layers:
            if part is not None:
                nn.init.zeros_(part.bias)
        self.pooled_size, self.stride = int(pooled_size), int(stride)
        self.pos_iou, self.neg_iou = float(pos_iou), float(neg_iou)
        self.samples, self.pos_fraction = int(samples), float(pos_fraction)
        self.reg_normalizer = reg_normalizer
        self.grasp_weight, self.score_weight = float(grasp_weight), float(score_weight)
        self.score_threshold = float(score_threshold)
        self.max_depth_offset = None if max_depth_offset is None else float(max_depth_offset)
        self.nms_iou = None if nms_iou is None else float(nms_iou)
        self.max_detections = int(max_detections)

    def outputs(self, features: torch.Tensor, rois: Sequence[torch.Tensor]) -> dict[str, torch.Tensor]:
        """Head outputs for per-image RoIs: ``cls`` (K, 2), ``score`` (K,), ``grasp`` (K, R)[, ``depth`` (K, bins)]."""
        x = self.head(pool_rois(features, rois, output_size=self.pooled_size, stride=self.stride))
        out = {"cls": self.cls(x), "score": self.score(x).squeeze(1), "grasp": self.grasp(x)}
        if self.depth is not None:
            out["depth"] = self.depth(x)
        return out

    def targets(self, proposals: list[torch.Tensor], grasps: list[torch.Tensor], depth: torch.Tensor) -> RoITargets:
        """Sample RoIs and build their targets.

        Parameters
        ----------
        proposals : B tensors (K_i, 4)
        grasps : B tensors (G_i, 7)
            Ground truth ``(u, v, d, w, h, θ, score)``.
        depth : (B, H, W) tensor
            Measured (filled) depth, metres, unpadded.
        """
        rois, labels, positive, g_t, d_t, s_t = [], [], [], [], [], []
        depth, grasps = depth.detach(), [g.detach() for g in grasps]  # targets are constants
        for b, gt in enumerate(grasps):
            hull = grasp_hbb(rects_from_grasps(gt))
            candidates = torch.cat([proposals[b].detach(), hull.to(proposals[b].dtype)])
            a = assign(candidates, hull, gt[:, COL_SCORE], pos_iou=self.pos_iou, neg_iou=self.neg_iou, score_aware=True)
            pos, neg = sample(a.label, self.samples, self.pos_fraction)
            boxes = candidates[torch.cat([pos, neg])]
            rois.append(boxes)
            labels.append(torch.cat([torch.ones_like(pos), torch.zeros_like(neg)]))
            positive.append(
                torch.cat([torch.ones_like(pos, dtype=torch.bool), torch.zeros_like(neg, dtype=torch.bool)])
            )
            pos_boxes, matched = candidates[pos], gt[a.matched[pos]]
            ref = sample_depth(
                depth[b], 0.5 * (pos_boxes[:, 0] + pos_boxes[:, 2]), 0.5 * (pos_boxes[:, 1] + pos_boxes[:, 3])
            )
            t, dc = self.coder.encode(matched, pos_boxes, ref)
            g_t.append(t)
            if dc is not None:
                d_t.append(dc)
            s_t.append(matched[:, COL_SCORE])
        return RoITargets(
            rois=rois,
            labels=torch.cat(labels),
            positive=torch.cat(positive),
            grasp_targets=torch.cat(g_t),
            depth_classes=torch.cat(d_t) if d_t else None,
            score_targets=torch.cat(s_t),
        )

    def loss(
        self, features: torch.Tensor, proposals: list[torch.Tensor], grasps: list[torch.Tensor], depth: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """``roi_cls``, ``roi_grasp`` (λ2), ``roi_score`` (λ3)[, ``roi_depth_cls`` (λ2)] over the batch."""
        t = self.targets(proposals, grasps, depth)
        out = self.outputs(features, t.rois)
        n_cls = max(t.labels.numel(), 1)
        n_pos = int(t.positive.sum())
        n_reg = max(n_pos if self.reg_normalizer == "positives" else t.labels.numel(), 1)
        losses = {
            "roi_cls": F.cross_entropy(out["cls"].float(), t.labels, reduction="sum") / n_cls,
            "roi_grasp": self.grasp_weight
            * F.smooth_l1_loss(out["grasp"][t.positive].float(), t.grasp_targets.float(), beta=1.0, reduction="sum")
            / n_reg,
            "roi_score": self.score_weight
            * F.smooth_l1_loss(out["score"][t.positive].float(), t.score_targets.float(), beta=1.0, reduction="sum")
            / n_reg,
        }
        if "depth" in out and t.depth_classes is not None:
            losses["roi_depth_cls"] = (
                self.grasp_weight
                * F.cross_entropy(out["depth"][t.positive].float(), t.depth_classes, reduction="sum")
                / n_reg
            )
        return losses

    def predict(
        self, features: torch.Tensor, proposals: list[torch.Tensor], depth: torch.Tensor, image_size: tuple[int, int]
    ) -> list[torch.Tensor]:
        """Ranked grasps per image.

        Parameters
        ----------
        features : (B, C, H_f, W_f) tensor
        proposals : B tensors (K_i, 4)
        depth : (B, H, W) tensor
            Measured (filled) depth, metres.
        image_size : (int, int)
            ``(H, W)`` of the unpadded images.

        Returns
        -------
        B tensors (M_i, 7)
            ``(u, v, d, w, h, θ, score)`` by descending score.
        """
        h, w = image_size
        results = []
        for b, rois in enumerate(proposals):
            chunks: dict[str, list[torch.Tensor]] = {}
            for s in range(0, rois.shape[0], _INFERENCE_CHUNK):
                for key, value in self.outputs(features[b : b + 1], [rois[s : s + _INFERENCE_CHUNK]]).items():
                    chunks.setdefault(key, []).append(value.float())
            if not chunks:
                results.append(features.new_zeros((0, 7), dtype=torch.float32))
                continue
            out = {key: torch.cat(v) for key, v in chunks.items()}
            prob = torch.softmax(out["cls"], dim=1)[:, 1]
            keep = prob > self.score_threshold
            boxes = rois[keep].float()
            ref = sample_depth(depth[b], 0.5 * (boxes[:, 0] + boxes[:, 2]), 0.5 * (boxes[:, 1] + boxes[:, 3]))
            grasp = self.coder.decode(
                out["grasp"][keep],
                boxes,
                ref,
                depth_logits=out["depth"][keep] if "depth" in out else None,
                depth_map=depth[b].float(),
            )
            score = out["score"][keep]
            good = torch.isfinite(grasp).all(dim=1) & torch.isfinite(score) & (grasp[:, COL_D] > 0)
            good &= (
                (grasp[:, COL_U] >= -0.5)
                & (grasp[:, COL_U] <= w - 0.5)
                & (grasp[:, COL_V] >= -0.5)
                & (grasp[:, COL_V] <= h - 0.5)
            )
            if self.coder.depth_mode == "regression" and self.max_depth_offset is not None:
                good &= (grasp[:, COL_D] - ref).abs() < self.max_depth_offset
            grasp, score = grasp[good], score[good]
            if self.nms_iou is not None:
                kept = rotated_nms(grasp[:, [0, 1, 3, 4, 5]], score, self.nms_iou)
                grasp, score = grasp[kept], score[kept]
            order = torch.argsort(score, descending=True, stable=True)[: self.max_detections]
            results.append(torch.cat([grasp[order], score[order, None]], dim=1))
        return results
