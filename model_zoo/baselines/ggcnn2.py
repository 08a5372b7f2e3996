"""GG-CNN2 (Morrison, Corke & Leitner, IJRR 2019): a 66,676-parameter dense grasp generator on depth.

Architecture as ``dougsm/ggcnn`` ``models/ggcnn2.py`` describes it (written anew here):
``conv 11×11 (16) → conv 5×5 (16) → max-pool → conv 5×5 (16) ×2 → max-pool → dilated conv 5×5 (32, d = 2)
→ dilated conv 5×5 (32, d = 4) → [bilinear ×2 → conv 3×3 (16)] ×2``, ReLU after every conv, and one
1×1 conv per output map. The four maps of the original (Q, cos 2θ, sin 2θ, width) gain a fifth, the
depth offset (``depth_mode="offset"``, 17 more parameters), so the grasp depth is the measured centre
depth + the predicted offset; ``depth_mode="center"`` drops it and uses centre + 20 mm instead. Loss:
MSE per map (the original's). Targets and decoding: :mod:`model_zoo.dense`.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

from graspnet_planar.errors import ConfigError
from graspnet_planar.gripper import GRASPNETAPI_GRASP_DEPTH
from model_zoo.dense import DenseGraspNet, DenseSpec

__all__ = ["GGCNN2", "ggcnn2"]


class _GGCNN2Net(nn.Module):
    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        relu = nn.ReLU
        self.features = nn.Sequential(
            nn.Conv2d(in_channels, 16, 11, padding=5), relu(inplace=True),
            nn.Conv2d(16, 16, 5, padding=2), relu(inplace=True),
            nn.MaxPool2d(2, 2),
            nn.Conv2d(16, 16, 5, padding=2), relu(inplace=True),
            nn.Conv2d(16, 16, 5, padding=2), relu(inplace=True),
            nn.MaxPool2d(2, 2),
            nn.Conv2d(16, 32, 5, dilation=2, padding=4), relu(inplace=True),
            nn.Conv2d(32, 32, 5, dilation=4, padding=8), relu(inplace=True),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
            nn.Conv2d(32, 16, 3, padding=1), relu(inplace=True),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
            nn.Conv2d(16, 16, 3, padding=1), relu(inplace=True),
        )  # fmt: skip
        self.heads = nn.ModuleList(nn.Conv2d(16, 1, 1) for _ in range(out_channels))
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.xavier_uniform_(m.weight, gain=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.features(x)
        return torch.cat([head(x) for head in self.heads], dim=1)


class GGCNN2(DenseGraspNet):
    """GG-CNN2 in the zoo protocol (:class:`model_zoo.api.GraspModel`); see the module docstring."""

    name = "ggcnn2"
    stride = 4
    loss_kind = "mse"


def ggcnn2(
    *,
    input: Literal["d", "rgb", "rgbd"] = "d",
    depth_mode: Literal["offset", "center"] = "offset",
    center_offset: float = GRASPNETAPI_GRASP_DEPTH,
    length_fraction: float = 1.0 / 3.0,
    width_scale: float = 300.0,
    offset_scale: float = 0.05,
    quality: Literal["score", "binary"] = "score",
    quality_floor: float = 0.1,
    peak_min_distance: int = 5,
    peak_threshold: float | None = None,
    max_detections: int = 200,
    regression_pixels: Literal["labels", "all"] = "labels",
) -> GGCNN2:
    """Build GG-CNN2.

    Parameters
    ----------
    input : {"d", "rgb", "rgbd"}
        Network input; the original is depth only.
    depth_mode, center_offset, length_fraction, width_scale, offset_scale, quality, quality_floor,
    peak_min_distance, peak_threshold, max_detections, regression_pixels
        See :class:`model_zoo.dense.DenseSpec`.
    """
    spec = DenseSpec(
        length_fraction=length_fraction, width_scale=width_scale, offset_scale=offset_scale, quality=quality,
        quality_floor=quality_floor, depth_mode=depth_mode, center_offset=center_offset,
        peak_min_distance=peak_min_distance, peak_threshold=peak_threshold, max_detections=max_detections,
        regression_pixels=regression_pixels,
    )  # fmt: skip
    if input not in ("d", "rgb", "rgbd"):
        raise ConfigError(f"input must be 'd', 'rgb' or 'rgbd', got {input!r}")
    net = _GGCNN2Net(DenseGraspNet.input_channels(input), spec.channels)
    return GGCNN2(net, input=input, spec=spec)
