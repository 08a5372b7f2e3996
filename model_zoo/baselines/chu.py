"""Chu, Xu and Vela (RA-L 2018): multi-object, multi-grasp detection as a two-stage Faster R-CNN.

Built from DGCAN's pieces: one ResNet stream on RGD (the blue channel replaced by the normalised
depth), the GPN (:mod:`model_zoo.dgcan.gpn`) with plain highest-IoU assignment, RoIAlign and the
res5 head with global average pooling, and a classifier over ``angle_classes + 1`` outputs:
background plus 19 orientation classes of 10° (``class = round((θ° + 90)/10) + 1``, so class 1 is
−90° and class 19 is +90°, the same jaw as class 1 — as in the original). The box is the
*unrotated* rectangle's axis-aligned box ``(u ± w/2, v ± h/2)``, regressed per class.

At inference every (RoI, angle class) pair is a candidate with its softmax probability as score;
per-class NMS (axis-aligned, IoU 0.3) and a probability threshold follow, and each surviving box
becomes a grasp at the class's angle. Chu et al. predict no depth: ``d`` is the measured depth
at the box centre + ``center_offset`` (20 mm), like DGCAN's ``center`` ablation.

The TensorFlow original (``ivalab/grasp_multiObject_multiGrasp``, on tf-faster-rcnn) is the default:
a 512-channel 3×3 RPN conv (``gpn_channels``), crops of 14×14 max-pooled to 7×7 followed by block 4
at stride 1 (``roi_crop = "crop7"``), Smooth-L1 with σ = 3 (β = 1/9) in the RPN (``gpn_beta``) and
σ = 1 in the second stage. The remaining difference, an option too: anchors default to DGCAN's
32–256 px (the original's 128–512 px were sized for 227-px Cornell crops; DGCAN's paper compares on
GraspNet-size images). This project's earlier variant — an RPN conv as wide as the features
(``gpn_channels = 0``), RoIAlign 14×14 and the stride-2 res5 (``roi_crop = "align14"``), β = 1
(``gpn_beta = 1.0``) — is what ``cpu_chu`` trains.
"""


from __future__ import annotations

import math
import os
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.ops import batched_nms

from graspnet_planar.errors import ConfigError
from graspnet_planar.gripper import GRASPNETAPI_GRASP_DEPTH
from model_zoo.api import Batch
from model_zoo.dgcan.anchors import decode_boxes, encode_boxes
from model_zoo.dgcan.backbone import stage_channels
from model_zoo.dgcan.fusion import RGBDBackbone, build_rgbd_backbone
from model_zoo.dgcan.gpn import GraspProposalNetwork, assign, sample
from model_zoo.dgcan.model import check_batch, pad_to_multiple
from model_zoo.dgcan.roi_head import ResRoIHead, pool_rois
from model_zoo.dgcan.targets import sample_depth

__all__ = ["ROI_CROPS", "Chu", "angle_class", "chu", "class_angle", "stride_one", "unrotated_boxes"]

#: Second-stage crops: ``crop7`` (the original: a 14×14 crop max-pooled to 7×7, block 4 at stride 1)
#: or ``align14`` (RoIAlign 14×14 and the stride-2 res5; the same 7×7 output grid).
ROI_CROPS = ("crop7", "align14")

#: Stds of the class-specific box deltas (Faster R-CNN's).
BOX_STDS = (0.1, 0.1, 0.2, 0.2)


def angle_class(theta: torch.Tensor, classes: int = 19) -> torch.Tensor:
    """Orientation class ``1 … classes`` of closing-axis angles (0 is background).

    Parameters
    ----------
    theta : (N,) float tensor
        Radians, any value (folded into ``[-π/2, π/2)`` first).
    classes : int
        Angle classes spanning [−90°, 90°] in steps of ``180° / (classes − 1)`` (19: 10°).

    Returns
    -------
    (N,) int64 tensor
    """
    t = torch.remainder(theta + math.pi / 2, math.pi) - math.pi / 2
    step = math.pi / (classes - 1)
    return torch.round((t + math.pi / 2) / step).long().clamp(0, classes - 1) + 1


def class_angle(cls: torch.Tensor, classes: int = 19) -> torch.Tensor:
    """Angle (radians, in ``[-π/2, π/2)``) of orientation classes ``1 … classes``."""
    step = math.pi / (classes - 1)
    t = (cls.to(torch.float32) - 1) * step - math.pi / 2
    return torch.where(t >= math.pi / 2 - 1e-6, t - math.pi, t)


def unrotated_boxes(grasps: torch.Tensor) -> torch.Tensor:
    """Chu et al.'s box of each grasp: ``(u − w/2, v − h/2, u + w/2, v + h/2)`` whatever its angle.

    Parameters
    ----------
    grasps : (N, 7) float tensor
        ``(u, v, d, w, h, θ, score)`` rows.

    Returns
    -------
    (N, 4) tensor
    """
    u, v, w, h = grasps[:, 0], grasps[:, 1], grasps[:, 3], grasps[:, 4]
    return torch.stack([u - w / 2, v - h / 2, u + w / 2, v + h / 2], dim=1)


class Chu(nn.Module):
    """The Chu et al. detector (built by :func:`chu`; see the module docstring)."""

    def __init__(
        self,
        backbone: RGBDBackbone,
        gpn: GraspProposalNetwork,
        head: ResRoIHead,
        *,
        angle_classes: int = 19,
        roi_samples: int = 256,
        roi_pos_fraction: float = 0.25,
        roi_pos_iou: float = 0.5,
        roi_neg_iou: float = 0.5,
        score_threshold: float = 0.05,
        nms_iou: float = 0.3,
        max_detections: int = 100,
        center_offset: float = GRASPNETAPI_GRASP_DEPTH,
        size_divisor: int = 32,
        roi_crop: str = "crop7",
        options: dict | None = None,
    ) -> None:
        super().__init__()
        if roi_crop not in ROI_CROPS:
            raise ConfigError(f"roi_crop must be one of {', '.join(ROI_CROPS)}, got {roi_crop!r}")
        self.roi_crop = roi_crop
        if angle_classes < 2:
            raise ConfigError(f"angle_classes must be ≥ 2, got {angle_classes}")
        if max_detections < 1:
            raise ConfigError(f"max_detections must be ≥ 1, got {max_detections}")
        self.backbone, self.gpn, self.head = backbone, gpn, head
        self.angle_classes = int(angle_classes)
        k = self.angle_classes + 1
        self.cls = nn.Linear(head.out_features, k)
        self.box = nn.Linear(head.out_features, 4 * k)
        nn.init.normal_(self.cls.weight, std=0.01)
        nn.init.normal_(self.box.weight, std=0.001)
        nn.init.zeros_(self.cls.bias)
        nn.init.zeros_(self.box.bias)
        self.roi_samples, self.roi_pos_fraction = int(roi_samples), float(roi_pos_fraction)
        self.roi_pos_iou, self.roi_neg_iou = float(roi_pos_iou), float(roi_neg_iou)
        self.score_threshold, self.nms_iou = float(score_threshold), float(nms_iou)
        self.max_detections = int(max_detections)
        self.center_offset = float(center_offset)
        self.size_divisor = int(size_divisor)
        self.name = "chu"
        self.options = dict(options or {})

    def features(self, batch: Batch) -> torch.Tensor:
        rgb = pad_to_multiple(batch.rgb, self.size_divisor)
        mean = self.backbone.depth_mean
        depth = pad_to_multiple(batch.depth - mean, self.size_divisor) + mean
        return self.backbone(rgb, depth)

    def _outputs(self, feats: torch.Tensor, rois: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        pooled = pool_rois(feats, rois, output_size=14, stride=self.backbone.stride)
        if self.roi_crop == "crop7":  # tf-faster-rcnn's crop_pool_layer: crop_and_resize 14×14, max-pool 2
            pooled = F.max_pool2d(pooled, 2)
        x = self.head(pooled)
        return self.cls(x), self.box(x).reshape(x.shape[0], -1, 4)

    def forward(self, batch: Batch) -> dict[str, torch.Tensor]:
        """Training losses: ``loss`` and ``gpn_cls``, ``gpn_reg``, ``roi_cls``, ``roi_box``."""
        image_size = check_batch(batch, training=True)
        feats = self.features(batch)
        grasps = [g.float() for g in batch.grasps]
        boxes = [unrotated_boxes(g) for g in grasps]
        proposals, losses = self.gpn(feats, image_size, boxes, None)
        rois, labels, positive, pos_targets = [], [], [], []
        for b, gt in enumerate(boxes):
            candidates = torch.cat([proposals[b], gt])
            a = assign(candidates, gt, None, pos_iou=self.roi_pos_iou, neg_iou=self.roi_neg_iou, score_aware=False)
            pos, neg = sample(a.label, self.roi_samples, self.roi_pos_fraction)
            rois.append(candidates[torch.cat([pos, neg])])
            cls = angle_class(grasps[b][a.matched[pos], 5], self.angle_classes)
            labels.append(torch.cat([cls, torch.zeros_like(neg)]))
            positive.append(
                torch.cat([torch.ones_like(pos, dtype=torch.bool), torch.zeros_like(neg, dtype=torch.bool)])
            )
            pos_targets.append(encode_boxes(candidates[pos], gt[a.matched[pos]]))
        logits, deltas = self._outputs(feats, rois)
        label = torch.cat(labels)
        n = max(label.numel(), 1)
        pos_idx = torch.nonzero(torch.cat(positive)).flatten()
        pred = deltas[pos_idx, label[pos_idx]]
        target = torch.cat(pos_targets) / torch.tensor(BOX_STDS, device=deltas.device)
        losses["roi_cls"] = F.cross_entropy(logits.float(), label, reduction="sum") / n
        losses["roi_box"] = F.smooth_l1_loss(pred.float(), target.float(), beta=1.0, reduction="sum") / n
        total = torch.stack(list(losses.values())).sum()
        return {"loss": total, **losses}

    @torch.no_grad()
    def predict(self, batch: Batch) -> list[torch.Tensor]:
        """Ranked grasps ``(M_i, 7)`` per view (evaluation mode; the module's mode is restored)."""
        image_size = check_batch(batch, training=False)
        h, w = image_size
        was_training = self.training
        self.eval()
        try:
            feats = self.features(batch)
            proposals, _ = self.gpn(feats, image_size)
            results = []
            stds = torch.tensor(BOX_STDS, device=feats.device)
            for b, rois in enumerate(proposals):
                if rois.shape[0] == 0:
                    results.append(feats.new_zeros((0, 7), dtype=torch.float32))
                    continue
                logits, deltas = self._outputs(feats[b : b + 1], [rois])
                prob = torch.softmax(logits.float(), dim=1)[:, 1:]  # (R, classes)
                r, k = prob.shape
                boxes = decode_boxes(
                    rois.float().repeat_interleave(k, dim=0), (deltas[:, 1:].float() * stds).reshape(-1, 4)
                )
                boxes[:, 0::2] = boxes[:, 0::2].clamp(-0.5, w - 0.5)
                boxes[:, 1::2] = boxes[:, 1::2].clamp(-0.5, h - 0.5)
                score = prob.reshape(-1)
                cls = torch.arange(1, k + 1, device=feats.device).repeat(r)
                good = (score > self.score_threshold) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
                boxes, score, cls = boxes[good], score[good], cls[good]
                keep = batched_nms(boxes, score, cls, self.nms_iou)[: self.max_detections]
                boxes, score, cls = boxes[keep], score[keep], cls[keep]
                u, v = 0.5 * (boxes[:, 0] + boxes[:, 2]), 0.5 * (boxes[:, 1] + boxes[:, 3])
                d = sample_depth(batch.depth[b, 0].float(), u, v) + self.center_offset
                grasp = torch.stack(
                    [
                        u,
                        v,
                        d,
                        boxes[:, 2] - boxes[:, 0],
                        boxes[:, 3] - boxes[:, 1],
                        class_angle(cls, self.angle_classes),
                        score,
                    ],
                    dim=1,
                )
                results.append(grasp)
            return results
        finally:
            self.train(was_training)


def chu(
    *,
    backbone: str = "resnet50",
    pretrained: str | os.PathLike[str] | None = None,
    norm: str = "frozen",
    frozen_stages: int = 1,
    depth_mean: float = 0.45317,
    depth_std: float = 0.07838,
    angle_classes: int = 19,
    anchor_sizes: Sequence[float] = (32, 64, 128, 256),
    anchor_ratios: Sequence[float] = (0.5, 1.0, 2.0),
    gpn_pos_iou: float = 0.7,
    gpn_neg_iou: float = 0.3,
    gpn_min_pos_iou: float = 0.3,
    gpn_samples: int = 256,
    gpn_pos_fraction: float = 0.5,
    allowed_border: float = 0.0,
    train_pre_nms: int = 12000,
    train_proposals: int = 2000,
    test_pre_nms: int = 6000,
    test_proposals: int = 300,
    proposal_nms_iou: float = 0.7,
    roi_samples: int = 256,
    roi_pos_fraction: float = 0.25,
    roi_pos_iou: float = 0.5,
    roi_neg_iou: float = 0.5,
    score_threshold: float = 0.05,
    nms_iou: float = 0.3,
    max_detections: int = 100,
    center_offset: float = GRASPNETAPI_GRASP_DEPTH,
    size_divisor: int = 32,
    gpn_channels: int = 512,
    gpn_beta: float = 1.0 / 9.0,
    roi_crop: str = "crop7",
) -> Chu:
    """Build the Chu et al. baseline (defaults: the original's recipe where it applies).

    Parameters
    ----------
    backbone : {"resnet50", "resnet18", "resnet34"}
        ResNet of the RGD stream (the original: ResNet-50).
    pretrained : path, optional
        Local torchvision ResNet ``state_dict`` (ImageNet weights).
    norm : {"frozen", "batch"}
        Frozen BN (the original does not train BN) or trainable BN (from scratch).
    frozen_stages : int
        Stages without gradients (the original ``FIXED_BLOCKS = 1``: the stem and res2).
    depth_mean, depth_std : float
        Depth normalisation of the D channel, metres.
    angle_classes : int
        Orientation classes (19, plus background).
    anchor_sizes, anchor_ratios : floats
        GPN anchors (DGCAN's 32–256 px; ratios 0.5, 1, 2).
    gpn_pos_iou, gpn_neg_iou, gpn_min_pos_iou, gpn_samples, gpn_pos_fraction, allowed_border
        RPN training (0.7 / 0.3, 256 anchors, half positive).
    train_pre_nms, train_proposals, test_pre_nms, test_proposals, proposal_nms_iou
        Proposals (12000 → 2000 training, 6000 → 300 testing, NMS 0.7).
    roi_samples, roi_pos_fraction, roi_pos_iou, roi_neg_iou
        RoI training (256 RoIs, a quarter foreground at IoU ≥ 0.5).
    score_threshold : float
        Least class probability kept at inference.
    nms_iou : float
        Per-class NMS at inference (0.3).
    max_detections : int
        Most grasps per view (100).
    center_offset : float
        Metres added to the measured centre depth.
    size_divisor : int
        Padding multiple of the input.
    gpn_channels : int
        Channels of the RPN's 3×3 conv (the original: 512; 0 = as many as the features).
    gpn_beta : float
        The RPN's Smooth-L1 ``β`` (the original: σ = 3, β = 1/σ² = 1/9).
    roi_crop : {"crop7", "align14"}
        Second-stage crop (:data:`ROI_CROPS`; the original: ``crop7``).

    Returns
    -------
    Chu
    """
    options = {k: v for k, v in locals().items()}
    extractor, res5 = build_rgbd_backbone(
        backbone=backbone,
        fusion="rgd",
        norm=norm,  # type: ignore[arg-type]
        pretrained=pretrained,
        frozen_stages=frozen_stages,
        depth_mean=depth_mean,
        depth_std=depth_std,
    )
    gpn = GraspProposalNetwork(
        extractor.out_channels,
        stride=extractor.stride,
        anchor_sizes=anchor_sizes,
        anchor_ratios=anchor_ratios,
        pos_iou=gpn_pos_iou,
        neg_iou=gpn_neg_iou,
        min_pos_iou=gpn_min_pos_iou,
        score_aware=False,
        samples=gpn_samples,
        pos_fraction=gpn_pos_fraction,
        allowed_border=allowed_border,
        train_pre_nms=train_pre_nms,
        train_post_nms=train_proposals,
        test_pre_nms=test_pre_nms,
        test_post_nms=test_proposals,
        nms_iou=proposal_nms_iou,
        reg_normalizer="samples",
        head_channels=gpn_channels or None,
        reg_beta=gpn_beta,
    )
    if roi_crop == "crop7":
        res5 = stride_one(res5)
    head = ResRoIHead(res5, stage_channels(backbone)[3], pool="avg", pooled_size=7 if roi_crop == "crop7" else 14)
    return Chu(
        extractor,
        gpn,
        head,
        angle_classes=angle_classes,
        roi_samples=roi_samples,
        roi_pos_fraction=roi_pos_fraction,
        roi_pos_iou=roi_pos_iou,
        roi_neg_iou=roi_neg_iou,
        score_threshold=score_threshold,
        nms_iou=nms_iou,
        max_detections=max_detections,
        center_offset=center_offset,
        size_divisor=size_divisor,
        roi_crop=roi_crop,
        options=options,
    )


def stride_one(layer: nn.Module) -> nn.Module:
    """A torchvision ResNet stage with its first block's stride set to 1 (tf-faster-rcnn's block 4
    after a 7×7 crop); the weights are unchanged, so ImageNet weights still load."""
    for module in next(iter(layer.children())).modules():
        if isinstance(module, nn.Conv2d) and module.stride != (1, 1):
            module.stride = (1, 1)
    return layer
