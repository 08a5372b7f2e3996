"""Rotated-rectangle operations on planar grasps: axis-aligned hulls, rotated IoU and greedy rotated NMS.

A *rectangle* here is a row ``(u, v, w, h, θ)`` in pixels and radians with the project's convention
(``docs/conventions.md``): ``(u, v)`` the centre, ``w`` the extent along the closing axis, ``h`` the
extent across it, ``θ`` the closing axis's angle from +u toward +v — with image rows growing
downward, a positive ``θ`` turns the axis *clockwise* on screen.

The rotated IoU is torchvision's compiled ``box_iou(..., fmt="cxcywhr")`` (CPU and CUDA, not
differentiable). Its angle is in degrees and positive angles turn the box's width axis from +x
toward −y (counter-clockwise on screen with y down), so ``angle_deg = −θ · 180/π``; the tests pin
this with a hand-made case. torchvision has no rotated NMS: :func:`rotated_nms` is a greedy loop
over the kept boxes, each pass computing one row of IoUs against the remaining candidates whose
axis-aligned hulls touch it.
"""

from __future__ import annotations

import math

import torch
from torchvision.ops import box_iou

from graspnet_planar.errors import GraspArrayError

__all__ = ["grasp_hbb", "rects_from_grasps", "rotated_iou", "rotated_nms", "to_torchvision_rotated"]


def _check_rects(rects: torch.Tensor, what: str) -> torch.Tensor:
    if rects.ndim != 2 or rects.shape[1] != 5:
        raise GraspArrayError(f"{what}: expected (N, 5) rectangles (u, v, w, h, theta), got shape {tuple(rects.shape)}")
    return rects


def rects_from_grasps(grasps: torch.Tensor) -> torch.Tensor:
    """The rectangles ``(u, v, w, h, θ)`` of grasp rows ``(u, v, d, w, h, θ, score)``.

    Parameters
    ----------
    grasps : (N, 7) float tensor
        Rows of :data:`model_zoo.api.GRASP_COLUMNS` (at least the first six columns are read).

    Returns
    -------
    (N, 5) tensor
        ``u, v, w, h`` in pixels and ``θ`` in radians.
    """
    if grasps.ndim != 2 or grasps.shape[1] < 6:
        raise GraspArrayError(f"expected (N, 7) grasp rows (u, v, d, w, h, theta, score), got {tuple(grasps.shape)}")
    return grasps[:, [0, 1, 3, 4, 5]]


def grasp_hbb(rects: torch.Tensor) -> torch.Tensor:
    """Axis-aligned hulls of rotated rectangles.

    Parameters
    ----------
    rects : (N, 5) float tensor
        ``(u, v, w, h, θ)``, pixels and radians.

    Returns
    -------
    (N, 4) tensor
        ``(u1, v1, u2, v2)``: the smallest axis-aligned box holding each rectangle, in the same
        pixel frame (a box edge at ``u1`` is the continuous coordinate, not a pixel index).
    """
    _check_rects(rects, "grasp_hbb")
    u, v, w, h, theta = rects.unbind(1)
    c, s = torch.cos(theta).abs(), torch.sin(theta).abs()
    half_u = 0.5 * (w * c + h * s)
    half_v = 0.5 * (w * s + h * c)
    return torch.stack([u - half_u, v - half_v, u + half_u, v + half_v], dim=1)


def to_torchvision_rotated(rects: torch.Tensor) -> torch.Tensor:
    """Our rectangles in torchvision's ``cxcywhr`` format (angle in degrees, opposite sign).

    Parameters
    ----------
    rects : (N, 5) float tensor
        ``(u, v, w, h, θ)`` with ``θ`` from +u toward +v, radians.

    Returns
    -------
    (N, 5) tensor
        ``(cx, cy, w, h, angle_deg)`` with ``angle_deg = −θ · 180/π``.
    """
    _check_rects(rects, "to_torchvision_rotated")
    out = rects.clone()
    out[:, 4] = rects[:, 4] * (-180.0 / math.pi)
    return out


def rotated_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of rotated rectangles.

    Parameters
    ----------
    a : (N, 5) float tensor
        ``(u, v, w, h, θ)`` rectangles.
    b : (M, 5) float tensor
        Same format, same device.

    Returns
    -------
    (N, M) tensor
        Intersection over union in [0, 1]; NaN for a pair of two empty (zero-area) rectangles.
        Not differentiable.
    """
    _check_rects(a, "rotated_iou (first)")
    _check_rects(b, "rotated_iou (second)")
    if a.shape[0] == 0 or b.shape[0] == 0:
        return a.new_zeros((a.shape[0], b.shape[0]))
    return box_iou(to_torchvision_rotated(a.detach()), to_torchvision_rotated(b.detach()), fmt="cxcywhr")


def rotated_nms(rects: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy non-maximum suppression of rotated rectangles.

    Visits the rectangles by descending score; each one not yet suppressed is kept and suppresses
    every later one whose rotated IoU with it is greater than ``iou_threshold``.

    Parameters
    ----------
    rects : (N, 5) float tensor
        ``(u, v, w, h, θ)`` rectangles.
    scores : (N,) float tensor
        Higher is better.
    iou_threshold : float
        Suppression threshold in [0, 1].

    Returns
    -------
    (K,) int64 tensor
        Indices into ``rects`` of the kept rectangles, by descending score.
    """
    _check_rects(rects, "rotated_nms")
    if scores.shape != (rects.shape[0],):
        raise GraspArrayError(f"rotated_nms: {rects.shape[0]} rectangles but scores of shape {tuple(scores.shape)}")
    if not 0.0 <= iou_threshold <= 1.0:
        raise GraspArrayError(f"rotated_nms: iou_threshold must lie in [0, 1], got {iou_threshold}")
    n = rects.shape[0]
    if n == 0:
        return torch.zeros(0, dtype=torch.int64, device=rects.device)
    order = torch.argsort(scores.detach(), descending=True, stable=True)
    boxes = rects.detach()[order]
    hull = grasp_hbb(boxes)
    alive = torch.ones(n, dtype=torch.bool, device=rects.device)
    kept: list[int] = []
    tv = to_torchvision_rotated(boxes)
    for i in range(n):
        if not bool(alive[i]):
            continue
        kept.append(i)
        if i + 1 == n:
            break
        rest = torch.arange(i + 1, n, device=rects.device)
        h = hull[i + 1 :]
        touches = (
            alive[i + 1 :]
            & (h[:, 0] <= hull[i, 2])
            & (h[:, 2] >= hull[i, 0])
            & (h[:, 1] <= hull[i, 3])
            & (h[:, 3] >= hull[i, 1])
        )
        candidates = rest[touches]
        if candidates.numel():
            iou = box_iou(tv[i : i + 1], tv[candidates], fmt="cxcywhr")[0]
            alive[candidates[iou > iou_threshold]] = False
    return order[torch.tensor(kept, dtype=torch.int64, device=rects.device)]
