"""Anchors of the Grasp Proposal Network and the axis-aligned box coder.

Boxes are ``(u1, v1, u2, v2)`` in the batch's pixel frame (origin at the centre of the top-left
pixel, so the image covers ``[-0.5, W - 0.5] × [-0.5, H - 0.5]``); widths are ``u2 - u1``.

Anchor centres sit at the centres of the stride-``s`` feature cells: cell ``(i, j)`` covers pixels
``s·j … s·j + s − 1``, so its centre is ``u = s·j + (s − 1)/2`` — the point RoIAlign with
``aligned=True`` samples for that cell. For each centre there is one anchor per (size, ratio) with
``ratio = h / w`` and area ``size²`` (mmdetection's and torchvision's convention), ordered
size-major: ``(s0, r0), (s0, r1), …``. Anchors of a feature map are ordered ``(row, column,
anchor)``, the layout of a head output ``(B, A·k, H, W)`` after ``permute(0, 2, 3, 1)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from graspnet_planar.errors import ConfigError

__all__ = ["BBOX_CLAMP", "base_anchors", "decode_boxes", "encode_boxes", "grid_anchors", "inside_image"]

#: Largest |log(w/w_anchor)| a decoded box may have (as in torchvision's BoxCoder: log(1000/16)).
BBOX_CLAMP = math.log(1000.0 / 16)


def base_anchors(sizes: Sequence[float], ratios: Sequence[float]) -> torch.Tensor:
    """The anchors of one location, centred on the origin.

    Parameters
    ----------
    sizes : sequence of float
        Square roots of the anchor areas, pixels (DGCAN: 32, 64, 128, 256).
    ratios : sequence of float
        Aspect ratios ``h / w`` (DGCAN: 0.5, 1, 2).

    Returns
    -------
    (len(sizes) · len(ratios), 4) float32 tensor
        ``(u1, v1, u2, v2)``, size-major.
    """
    if not sizes or not ratios or min(sizes) <= 0 or min(ratios) <= 0:
        raise ConfigError(f"anchor sizes and ratios must be non-empty and positive, got {list(sizes)}, {list(ratios)}")
    rows = []
    for size in sizes:
        for ratio in ratios:
            w = size / math.sqrt(ratio)
            h = size * math.sqrt(ratio)
            rows.append([-w / 2, -h / 2, w / 2, h / 2])
    return torch.tensor(rows, dtype=torch.float32)


def grid_anchors(
    feature_size: tuple[int, int],
    stride: int,
    sizes: Sequence[float],
    ratios: Sequence[float],
    *,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """All anchors of a feature map.

    Parameters
    ----------
    feature_size : (int, int)
        ``(H_f, W_f)`` of the feature map.
    stride : int
        Pixels per feature cell.
    sizes, ratios : sequence of float
        As in :func:`base_anchors`.
    device : torch device, optional

    Returns
    -------
    (H_f · W_f · A, 4) float32 tensor
        ``(u1, v1, u2, v2)`` in pixels, ordered (row, column, anchor).
    """
    hf, wf = feature_size
    base = base_anchors(sizes, ratios).to(device)
    offset = (stride - 1) / 2.0
    cu = torch.arange(wf, dtype=torch.float32, device=device) * stride + offset
    cv = torch.arange(hf, dtype=torch.float32, device=device) * stride + offset
    grid_v, grid_u = torch.meshgrid(cv, cu, indexing="ij")
    shifts = torch.stack([grid_u, grid_v, grid_u, grid_v], dim=-1).reshape(-1, 1, 4)
    return (shifts + base.reshape(1, -1, 4)).reshape(-1, 4)


def inside_image(boxes: torch.Tensor, image_size: tuple[int, int], allowed_border: float) -> torch.Tensor:
    """Which boxes lie inside the image (plus ``allowed_border`` pixels); all when the border is < 0.

    Parameters
    ----------
    boxes : (N, 4) tensor
        ``(u1, v1, u2, v2)``.
    image_size : (int, int)
        ``(H, W)`` of the unpadded image.
    allowed_border : float
        Pixels a box may stick out; a negative value accepts every box (mmdetection's ``-1``).

    Returns
    -------
    (N,) bool tensor
    """
    if allowed_border < 0:
        return torch.ones(boxes.shape[0], dtype=torch.bool, device=boxes.device)
    h, w = image_size
    lo = -0.5 - allowed_border
    return (
        (boxes[:, 0] >= lo)
        & (boxes[:, 1] >= lo)
        & (boxes[:, 2] <= w - 0.5 + allowed_border)
        & (boxes[:, 3] <= h - 0.5 + allowed_border)
    )


def encode_boxes(reference: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Regression deltas ``(t_u, t_v, t_w, t_h)`` of ``target`` boxes against ``reference`` boxes.

    ``t_u = (u − u_a)/w_a``, ``t_v = (v − v_a)/h_a``, ``t_w = log(w/w_a)``, ``t_h = log(h/h_a)``
    (the paper's GPN parametrisation, target means 0 and stds 1).

    Parameters
    ----------
    reference, target : (N, 4) float tensors
        ``(u1, v1, u2, v2)`` boxes with positive sizes.

    Returns
    -------
    (N, 4) tensor
    """
    rw = (reference[:, 2] - reference[:, 0]).clamp(min=1e-3)
    rh = (reference[:, 3] - reference[:, 1]).clamp(min=1e-3)
    ru = reference[:, 0] + 0.5 * rw
    rv = reference[:, 1] + 0.5 * rh
    tw = (target[:, 2] - target[:, 0]).clamp(min=1e-3)
    th = (target[:, 3] - target[:, 1]).clamp(min=1e-3)
    tu = target[:, 0] + 0.5 * tw
    tv = target[:, 1] + 0.5 * th
    return torch.stack([(tu - ru) / rw, (tv - rv) / rh, torch.log(tw / rw), torch.log(th / rh)], dim=1)


def decode_boxes(reference: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`encode_boxes` (size deltas clamped to ``±BBOX_CLAMP``).

    Parameters
    ----------
    reference : (N, 4) float tensor
        ``(u1, v1, u2, v2)``.
    deltas : (N, 4) float tensor
        ``(t_u, t_v, t_w, t_h)``.

    Returns
    -------
    (N, 4) tensor
        ``(u1, v1, u2, v2)``.
    """
    rw = reference[:, 2] - reference[:, 0]
    rh = reference[:, 3] - reference[:, 1]
    ru = reference[:, 0] + 0.5 * rw
    rv = reference[:, 1] + 0.5 * rh
    u = ru + deltas[:, 0] * rw
    v = rv + deltas[:, 1] * rh
    w = rw * torch.exp(deltas[:, 2].clamp(-BBOX_CLAMP, BBOX_CLAMP))
    h = rh * torch.exp(deltas[:, 3].clamp(-BBOX_CLAMP, BBOX_CLAMP))
    return torch.stack([u - 0.5 * w, v - 0.5 * h, u + 0.5 * w, v + 0.5 * h], dim=1)
