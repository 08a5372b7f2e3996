"""Grasp Proposal Network (GPN): anchors on the fused res4 map, score-aware assignment, proposals.

The head is the RPN head of the official code: a 3×3 convolution (C → C, ReLU), then 1×1
convolutions to one objectness logit and four box deltas per anchor. Ground truth for the GPN is
the axis-aligned hull of each rotated grasp rectangle.

Score-aware assignment (:func:`assign`; the paper, §IV-B): an anchor whose IoU with some ground
truth is *over* ``pos_iou`` is positive and takes, among all ground truths over the threshold, the
one with the **highest grasp score** (ties: the higher IoU), not the one of highest IoU. Anchors
whose best IoU is under ``neg_iou`` are negative, the others ignored. With ``low_quality`` on (the
GPN, not the RoI head) every ground truth also claims the anchors of its own highest IoU (if that
is ≥ ``min_pos_iou``), so no ground truth goes unmatched; such an anchor joins the candidates of
its claimers and the same highest-score rule picks one. (The official code lets a low-quality
claim overwrite the score-aware choice, the last ground truth in file order winning; we keep the
score rule for every candidate.) With ``score_aware=False`` the rule reduces to the usual
highest IoU (Chu et al.'s plain Faster R-CNN).

Losses: binary cross-entropy over the sampled anchors divided by their number ``N_cls``, plus
``λ1`` × Smooth-L1 (β = 1) of the positives' deltas divided by ``N_reg`` — the number of positives
(the paper, ``reg_normalizer="positives"``) or of all sampled anchors (the official code,
``"samples"``). Sums run over the whole batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.ops import nms

from graspnet_planar.errors import ConfigError
from model_zoo.dgcan.anchors import decode_boxes, encode_boxes, grid_anchors, inside_image

__all__ = [
    "REG_NORMALIZERS",
    "Assignment",
    "GPNHead",
    "GraspProposalNetwork",
    "assign",
    "overlapping_pairs",
    "pair_iou",
    "sample",
]

#: What the regression losses are divided by: the positives (the paper) or all samples (the code).
REG_NORMALIZERS = ("positives", "samples")

#: Most candidate pairs tested at once by :func:`overlapping_pairs`; more are cut into chunks of boxes.
_CHUNK_ELEMENTS = 1 << 22

#: Ground truths per width group of :func:`overlapping_pairs` (fewer than four groups' worth: one sweep).
_WIDTH_GROUP = 64


@dataclass(frozen=True)
class Assignment:
    """Result of :func:`assign` for ``N`` boxes.

    Attributes
    ----------
    label : (N,) int64 tensor
        1 positive, 0 negative, -1 ignored.
    matched : (N,) int64 tensor
        Index of the assigned ground truth for positives, -1 otherwise.
    max_iou : (N,) float tensor
        Each box's highest IoU with any ground truth (0 without ground truth).
    """

    label: torch.Tensor
    matched: torch.Tensor
    max_iou: torch.Tensor


def overlapping_pairs(boxes: torch.Tensor, gt_boxes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every ``(box, ground truth)`` pair whose rectangles overlap with positive area.

    A sweep on ``x``: with the ground truths sorted by ``u1``, those that can reach a box lie in one
    run of that order (``u1`` between the box's ``u1`` less the widest ground truth and its ``u2``);
    only those candidates are tested on both axes. Pairs that do not overlap have IoU 0, so the
    assignment needs no others.

    Parameters
    ----------
    boxes : (N, 4) tensor
    gt_boxes : (G, 4) tensor
        Both ``(u1, v1, u2, v2)`` with ``u2 ≥ u1`` and ``v2 ≥ v1``.

    Returns
    -------
    (P,) and (P,) int64 tensors
        Box and ground-truth index of each overlapping pair (in no particular order).
    """
    g = gt_boxes.shape[0]
    if g < 4 * _WIDTH_GROUP:
        return _sweep(boxes, gt_boxes)
    # ground truths in groups of similar width: each group's run is bounded by its own widest
    box_parts, gt_parts = [], []
    for group in torch.tensor_split(torch.argsort(gt_boxes[:, 2] - gt_boxes[:, 0]), 4):
        ia, ib = _sweep(boxes, gt_boxes.index_select(0, group))
        box_parts.append(ia)
        gt_parts.append(group.index_select(0, ib))
    return torch.cat(box_parts), torch.cat(gt_parts)


def _sweep(boxes: torch.Tensor, gt_boxes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`overlapping_pairs` with one sweep over all of ``gt_boxes``."""
    device = boxes.device
    order = torch.argsort(gt_boxes[:, 0], stable=True)
    starts = gt_boxes[order, 0].contiguous()
    widest = (gt_boxes[:, 2] - gt_boxes[:, 0]).max()
    # a margin for the rounding of u2 - u1: the run may be too long, never too short
    margin = widest * 1e-5 + 1e-3 * (1.0 + starts.abs().max())
    lo = torch.searchsorted(starts, (boxes[:, 0] - widest - margin).contiguous())
    hi = torch.searchsorted(starts, boxes[:, 2].contiguous())
    counts = (hi - lo).clamp(min=0)
    bx1, by1, bx2, by2 = (c.contiguous() for c in boxes.unbind(1))
    gx1, gy1, gx2, gy2 = (c.contiguous() for c in gt_boxes.unbind(1))
    box_parts, gt_parts = [], []
    ends = torch.cumsum(counts, 0)
    first = 0
    while first < boxes.shape[0]:
        # boxes [first, last) give at most _CHUNK_ELEMENTS candidate pairs (at least one box)
        base = int(ends[first - 1]) if first else 0
        last = int(torch.searchsorted(ends, torch.tensor(base + _CHUNK_ELEMENTS, device=device), right=True))
        last = max(last, first + 1)
        c = counts[first:last]
        ia = torch.repeat_interleave(torch.arange(first, last, device=device), c)
        offset = torch.arange(ia.numel(), device=device) - torch.repeat_interleave(torch.cumsum(c, 0) - c, c)
        ib = order.index_select(0, lo.index_select(0, ia) + offset)
        # 1-D gathers (index_select) of single columns: several times faster than row indexing
        keep = bx1.index_select(0, ia) < gx2.index_select(0, ib)
        keep &= gx1.index_select(0, ib) < bx2.index_select(0, ia)
        keep &= by1.index_select(0, ia) < gy2.index_select(0, ib)
        keep &= gy1.index_select(0, ib) < by2.index_select(0, ia)
        kept = torch.nonzero(keep).flatten()
        box_parts.append(ia.index_select(0, kept))
        gt_parts.append(ib.index_select(0, kept))
        first = last
    if not box_parts:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return empty, empty
    return torch.cat(box_parts), torch.cat(gt_parts)


def pair_iou(boxes: torch.Tensor, gt_boxes: torch.Tensor, ia: torch.Tensor, ib: torch.Tensor) -> torch.Tensor:
    """IoU of the pairs ``(boxes[ia], gt_boxes[ib])``, float32: the same operations in the same order
    as torchvision's ``box_iou``, so each value equals its entry of the dense matrix bit for bit."""
    area1 = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    area2 = (gt_boxes[:, 2] - gt_boxes[:, 0]) * (gt_boxes[:, 3] - gt_boxes[:, 1])
    b1 = [c.contiguous().index_select(0, ia) for c in boxes.unbind(1)]
    b2 = [c.contiguous().index_select(0, ib) for c in gt_boxes.unbind(1)]
    w = (torch.min(b1[2], b2[2]) - torch.max(b1[0], b2[0])).clamp(min=0)
    h = (torch.min(b1[3], b2[3]) - torch.max(b1[1], b2[1])).clamp(min=0)
    inter = w * h
    union = area1.index_select(0, ia) + area2.index_select(0, ib) - inter
    return (inter / union).to(torch.float32)


def assign(
    boxes: torch.Tensor,
    gt_boxes: torch.Tensor,
    gt_scores: torch.Tensor | None,
    *,
    pos_iou: float,
    neg_iou: float,
    min_pos_iou: float = 0.0,
    low_quality: bool = False,
    score_aware: bool = True,
) -> Assignment:
    """Score-aware assignment of ground truths to boxes (see the module docstring).

    Only overlapping pairs are scored (:func:`overlapping_pairs`): every rule here needs an IoU
    over 0 (a positive, a low-quality claim) or a box's best IoU, which is 0 without overlap. The
    result equals the dense ``N × G`` IoU matrix's (``tests/zoo/test_dgcan_gpn.py`` compares them).
    On cpu-v1 training views (~2,100 anchors or ~2,400 RoI candidates against ~2,100 labels) it is
    11× faster than the dense matrix for the GPN and 1.9× for the RoI head, where the labels' own
    hulls crowd on a few objects (``benchmarks/bench_assign.py``, docs/benchmarks.md).

    Parameters
    ----------
    boxes : (N, 4) float tensor
        Anchors or proposals, ``(u1, v1, u2, v2)``.
    gt_boxes : (G, 4) float tensor
        Axis-aligned ground-truth boxes.
    gt_scores : (G,) float tensor or None
        Grasp scores (higher is better); needed when ``score_aware``.
    pos_iou : float
        A box is positive when its IoU with a ground truth is strictly greater.
    neg_iou : float
        A box is negative when its best IoU is strictly smaller.
    min_pos_iou : float
        Least IoU of a low-quality match.
    low_quality : bool
        Let every ground truth claim its highest-IoU boxes.
    score_aware : bool
        Pick the highest-score candidate (DGCAN) instead of the highest-IoU one.

    Returns
    -------
    Assignment
    """
    n, g = boxes.shape[0], gt_boxes.shape[0]
    device = boxes.device
    label = torch.full((n,), -1, dtype=torch.int64, device=device)
    if g == 0 or n == 0:
        label[:] = 0
        return Assignment(label, torch.full((n,), -1, dtype=torch.int64, device=device), boxes.new_zeros(n))
    if score_aware:
        if gt_scores is None or gt_scores.shape != (g,):
            raise ConfigError(f"score-aware assignment needs one score per ground truth ({g})")
        scores = gt_scores.detach().to(torch.float32)
    else:
        scores = torch.zeros(g, dtype=torch.float32, device=device)
    boxes, gt_boxes = boxes.detach(), gt_boxes.detach()
    ia, ib = overlapping_pairs(boxes, gt_boxes)
    iou = pair_iou(boxes, gt_boxes, ia, ib)
    max_iou = torch.zeros(n, dtype=torch.float32, device=device).scatter_reduce_(0, ia, iou, "amax")
    candidate = iou > pos_iou
    if low_quality:
        gt_max = torch.zeros(g, dtype=torch.float32, device=device).scatter_reduce_(0, ib, iou, "amax")
        claims = (gt_max >= min_pos_iou) & (gt_max > 0)
        candidate |= (iou == gt_max.index_select(0, ib)) & claims.index_select(0, ib)
    pick = torch.nonzero(candidate).flatten()
    ca, cb, ciou = ia.index_select(0, pick), ib.index_select(0, pick), iou.index_select(0, pick)
    has = torch.zeros(n, dtype=torch.bool, device=device)
    has[ca] = True
    # per box: the candidates of the highest score, of those the highest IoU, of those the first
    cscore = scores.index_select(0, cb)
    best_score = torch.full((n,), -torch.inf, device=device).scatter_reduce_(0, ca, cscore, "amax")
    pick = torch.nonzero(cscore == best_score.index_select(0, ca)).flatten()
    ta, tb, tiou = ca.index_select(0, pick), cb.index_select(0, pick), ciou.index_select(0, pick)
    best_iou = torch.full((n,), -1.0, device=device).scatter_reduce_(0, ta, tiou, "amax")
    pick = torch.nonzero(tiou == best_iou.index_select(0, ta)).flatten()
    matched = torch.full((n,), g, dtype=torch.int64, device=device)
    matched.scatter_reduce_(0, ta.index_select(0, pick), tb.index_select(0, pick), "amin")
    label[max_iou < neg_iou] = 0
    label[has] = 1
    matched[~has] = -1
    return Assignment(label, matched, max_iou)


def sample(
    label: torch.Tensor, num: int, pos_fraction: float, *, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random positives and negatives: at most ``num · pos_fraction`` positives, negatives fill ``num``.

    Parameters
    ----------
    label : (N,) int64 tensor
        1 positive, 0 negative, -1 ignored.
    num : int
        Samples wanted.
    pos_fraction : float
        Largest share of positives.
    generator : torch.Generator, optional
        Randomness (the global torch generator when None).

    Returns
    -------
    (P,) and (Q,) int64 tensors
        Indices of the sampled positives and negatives, ``P + Q ≤ num``.
    """
    pos = torch.nonzero(label == 1).flatten()
    neg = torch.nonzero(label == 0).flatten()
    n_pos = min(pos.numel(), int(num * pos_fraction))
    n_neg = min(neg.numel(), num - n_pos)
    gen_device = generator.device if generator is not None else label.device
    pos = pos[torch.randperm(pos.numel(), generator=generator, device=gen_device).to(label.device)[:n_pos]]
    neg = neg[torch.randperm(neg.numel(), generator=generator, device=gen_device).to(label.device)[:n_neg]]
    return pos, neg


class GPNHead(nn.Module):
    """3×3 conv + ReLU, then per anchor one objectness logit and four deltas (1×1 convs)."""

    def __init__(self, in_channels: int, num_anchors: int, hidden_channels: int | None = None) -> None:
        super().__init__()
        hidden = int(hidden_channels) if hidden_channels else in_channels
        self.conv = nn.Conv2d(in_channels, hidden, 3, padding=1)
        self.cls = nn.Conv2d(hidden, num_anchors, 1)
        self.reg = nn.Conv2d(hidden, 4 * num_anchors, 1)
        for layer in (self.conv, self.cls, self.reg):
            nn.init.normal_(layer.weight, std=0.01)
            if layer.bias is not None:  # built with bias=True above
                nn.init.zeros_(layer.bias)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C, H, W) → logits (B, H·W·A) and deltas (B, H·W·A, 4), ordered (row, column, anchor)."""
        x = F.relu(self.conv(x))
        b = x.shape[0]
        logits = self.cls(x).permute(0, 2, 3, 1).reshape(b, -1)
        deltas = self.reg(x).permute(0, 2, 3, 1).reshape(b, -1, 4)
        return logits, deltas


class GraspProposalNetwork(nn.Module):
    """GPN: the head, its anchors, training targets and losses, and proposal selection.

    Parameters
    ----------
    in_channels : int
        Channels of the feature map.
    stride : int
        Its stride in pixels (16).
    anchor_sizes, anchor_ratios : sequences of float
        Anchor sizes (px) and ratios ``h / w`` (DGCAN: 32–256, 0.5/1/2).
    pos_iou, neg_iou, min_pos_iou : float
        Assignment thresholds (0.7, 0.3, 0.5 — with low-quality matches).
    score_aware : bool
        DGCAN's score-aware assignment (False: highest IoU).
    samples, pos_fraction : int, float
        Anchors sampled per image and their largest positive share (512, 1:1).
    allowed_border : float
        Training anchors may stick out of the image by this many pixels (0; negative: any).
    train_pre_nms, train_post_nms, test_pre_nms, test_post_nms : int
        Proposals kept per image before and after NMS (12000/2000 training, 6000/1000 testing).
    nms_iou : float
        Proposal NMS threshold (0.7).
    reg_normalizer : {"positives", "samples"}
        What the regression loss is divided by.
    reg_weight : float
        ``λ1``.
    head_channels : int, optional
        Channels of the head's 3×3 conv (``None`` or 0: ``in_channels``, as mmdet's RPN; Chu et
        al.'s original: 512).
    reg_beta : float
        Smooth-L1 ``β`` of the regression loss (1; tf-faster-rcnn's RPN: σ = 3, i.e. β = 1/9).
    """

    def __init__(
        self,
        in_channels: int,
        *,
        stride: int = 16,
        anchor_sizes: Sequence[float] = (32, 64, 128, 256),
        anchor_ratios: Sequence[float] = (0.5, 1.0, 2.0),
        pos_iou: float = 0.7,
        neg_iou: float = 0.3,
        min_pos_iou: float = 0.5,
        score_aware: bool = True,
        samples: int = 512,
        pos_fraction: float = 0.5,
        allowed_border: float = 0.0,
        train_pre_nms: int = 12000,
        train_post_nms: int = 2000,
        test_pre_nms: int = 6000,
        test_post_nms: int = 1000,
        nms_iou: float = 0.7,
        reg_normalizer: str = "positives",
        reg_weight: float = 1.0,
        head_channels: int | None = None,
        reg_beta: float = 1.0,
    ) -> None:
        super().__init__()
        if not reg_beta > 0:
            raise ConfigError(f"the GPN's smooth-L1 beta must be > 0, got {reg_beta!r}")
        if reg_normalizer not in REG_NORMALIZERS:
            raise ConfigError(f"reg_normalizer must be one of {', '.join(REG_NORMALIZERS)}, got {reg_normalizer!r}")
        if samples < 1 or not 0.0 < pos_fraction <= 1.0:
            raise ConfigError(f"GPN sampling needs samples ≥ 1 and 0 < pos_fraction ≤ 1, got {samples}, {pos_fraction}")
        self.stride = int(stride)
        self.anchor_sizes = tuple(float(s) for s in anchor_sizes)
        self.anchor_ratios = tuple(float(r) for r in anchor_ratios)
        self.num_anchors = len(self.anchor_sizes) * len(self.anchor_ratios)
        self.head = GPNHead(in_channels, self.num_anchors, head_channels)
        self.pos_iou, self.neg_iou, self.min_pos_iou = float(pos_iou), float(neg_iou), float(min_pos_iou)
        self.score_aware = bool(score_aware)
        self.samples, self.pos_fraction = int(samples), float(pos_fraction)
        self.allowed_border = float(allowed_border)
        self.train_pre_nms, self.train_post_nms = int(train_pre_nms), int(train_post_nms)
        self.test_pre_nms, self.test_post_nms = int(test_pre_nms), int(test_post_nms)
        self.nms_iou = float(nms_iou)
        self.reg_normalizer = reg_normalizer
        self.reg_weight = float(reg_weight)
        self.reg_beta = float(reg_beta)
        self._anchor_cache: dict[tuple[int, int, str], torch.Tensor] = {}

    def anchors(self, feature_size: tuple[int, int], device: torch.device) -> torch.Tensor:
        """(H_f · W_f · A, 4) anchors of a feature map (cached per size and device)."""
        key = (int(feature_size[0]), int(feature_size[1]), str(device))
        if key not in self._anchor_cache:
            self._anchor_cache[key] = grid_anchors(
                feature_size, self.stride, self.anchor_sizes, self.anchor_ratios, device=device
            )
        return self._anchor_cache[key]

    def forward(
        self,
        features: torch.Tensor,
        image_size: tuple[int, int],
        gt_boxes: list[torch.Tensor] | None = None,
        gt_scores: list[torch.Tensor] | None = None,
    ) -> tuple[list[torch.Tensor], dict[str, torch.Tensor]]:
        """Proposals for every image and, with ground truth, the GPN losses.

        Parameters
        ----------
        features : (B, C, H_f, W_f) tensor
        image_size : (int, int)
            ``(H, W)`` of the unpadded images (proposals are clipped to it).
        gt_boxes : B tensors (G_i, 4), optional
            Axis-aligned ground-truth boxes; given in training.
        gt_scores : B tensors (G_i,), optional
            Their grasp scores.

        Returns
        -------
        proposals : B tensors (K_i, 4)
            Detached boxes ``(u1, v1, u2, v2)`` by descending objectness.
        losses : dict
            ``gpn_cls`` and ``gpn_reg`` (weighted) when ground truth was given, else empty.
        """
        logits, deltas = self.head(features)
        anchors = self.anchors((int(features.shape[-2]), int(features.shape[-1])), features.device)
        losses: dict[str, torch.Tensor] = {}
        if gt_boxes is not None:
            losses = self.loss(logits, deltas, anchors, image_size, gt_boxes, gt_scores)
        proposals = self.propose(logits.detach(), deltas.detach(), anchors, image_size)
        return proposals, losses

    def loss(
        self,
        logits: torch.Tensor,
        deltas: torch.Tensor,
        anchors: torch.Tensor,
        image_size: tuple[int, int],
        gt_boxes: list[torch.Tensor],
        gt_scores: list[torch.Tensor] | None,
    ) -> dict[str, torch.Tensor]:
        """``gpn_cls`` (BCE / N_cls) and ``gpn_reg`` (λ1 · Smooth-L1 / N_reg) over the batch."""
        inside = inside_image(anchors, image_size, self.allowed_border)
        inside_idx = torch.nonzero(inside).flatten()
        cls_logits, cls_targets, reg_pred, reg_target = [], [], [], []
        for b, gt in enumerate(gt_boxes):
            scores = gt_scores[b] if gt_scores is not None else None
            a = assign(
                anchors[inside_idx],
                gt,
                scores,
                pos_iou=self.pos_iou,
                neg_iou=self.neg_iou,
                min_pos_iou=self.min_pos_iou,
                low_quality=True,
                score_aware=self.score_aware,
            )
            pos, neg = sample(a.label, self.samples, self.pos_fraction)
            idx = torch.cat([pos, neg])
            cls_logits.append(logits[b, inside_idx[idx]])
            cls_targets.append(torch.cat([torch.ones_like(pos), torch.zeros_like(neg)]).to(logits.dtype))
            reg_pred.append(deltas[b, inside_idx[pos]])
            reg_target.append(encode_boxes(anchors[inside_idx[pos]], gt[a.matched[pos]]))
        cls_l, cls_t = torch.cat(cls_logits), torch.cat(cls_targets)
        n_cls = max(cls_t.numel(), 1)
        pred, target = torch.cat(reg_pred), torch.cat(reg_target)
        n_reg = max(pred.shape[0] if self.reg_normalizer == "positives" else cls_t.numel(), 1)
        loss_cls = F.binary_cross_entropy_with_logits(cls_l.float(), cls_t.float(), reduction="sum") / n_cls
        loss_reg = F.smooth_l1_loss(pred.float(), target.float(), beta=self.reg_beta, reduction="sum") / n_reg
        return {"gpn_cls": loss_cls, "gpn_reg": self.reg_weight * loss_reg}

    def propose(
        self, logits: torch.Tensor, deltas: torch.Tensor, anchors: torch.Tensor, image_size: tuple[int, int]
    ) -> list[torch.Tensor]:
        """Top boxes per image: top-k by objectness, decode, clip, drop empty boxes, NMS, top-k."""
        pre = self.train_pre_nms if self.training else self.test_pre_nms
        post = self.train_post_nms if self.training else self.test_post_nms
        h, w = image_size
        out = []
        for b in range(logits.shape[0]):
            k = min(pre, logits.shape[1])
            top_scores, top_idx = logits[b].topk(k)
            boxes = decode_boxes(anchors[top_idx], deltas[b, top_idx].float())
            boxes[:, 0::2] = boxes[:, 0::2].clamp(-0.5, w - 0.5)
            boxes[:, 1::2] = boxes[:, 1::2].clamp(-0.5, h - 0.5)
            keep = ((boxes[:, 2] - boxes[:, 0]) > 0) & ((boxes[:, 3] - boxes[:, 1]) > 0)
            boxes, top_scores = boxes[keep], top_scores[keep].float()
            keep = nms(boxes, top_scores, self.nms_iou)[:post]
            out.append(boxes[keep])
        return out
