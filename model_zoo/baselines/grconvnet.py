"""GR-ConvNet (Kumra, Joshi & Sahin, IROS 2020): a residual encoder–decoder generating dense grasp maps.

Architecture of ``skumra/robotic-grasping`` ``inference/models/grconvnet3.py`` (written anew here), with
``channel_size`` c (32 by default): ``conv 9×9 (c) → conv 4×4/2 (2c) → conv 4×4/2 (4c)``, each with batch
norm and ReLU; five residual blocks of two 3×3 convs (4c); ``transposed conv 4×4/2 (2c) → transposed
conv 4×4/2 (c)`` with batch norm and ReLU; ``transposed conv 9×9 (c)``; one 2×2 conv per output map
behind an optional dropout. 1,900,900 parameters for RGB-D input, c = 32 and the original four maps;
``depth_mode="offset"`` adds the depth-offset map (129 parameters). Loss: smooth L1 per map (the
original's). Targets and decoding: :mod:`model_zoo.dense`.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from graspnet_planar.errors import ConfigError
from graspnet_planar.gripper import GRASPNETAPI_GRASP_DEPTH
from model_zoo.dense import DenseGraspNet, DenseSpec

__all__ = ["GRConvNet", "grconvnet"]


class _ResidualBlock(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        return x + self.bn2(self.conv2(y))


class _GRConvNet3(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, channel_size: int, dropout: float) -> None:
        super().__init__()
        c = channel_size
        self.conv1 = nn.Conv2d(in_channels, c, 9, stride=1, padding=4)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = nn.Conv2d(c, 2 * c, 4, stride=2, padding=1)
        self.bn2 = nn.BatchNorm2d(2 * c)
        self.conv3 = nn.Conv2d(2 * c, 4 * c, 4, stride=2, padding=1)
        self.bn3 = nn.BatchNorm2d(4 * c)
        self.residual = nn.Sequential(*(_ResidualBlock(4 * c) for _ in range(5)))
        self.conv4 = nn.ConvTranspose2d(4 * c, 2 * c, 4, stride=2, padding=1, output_padding=1)
        self.bn4 = nn.BatchNorm2d(2 * c)
        self.conv5 = nn.ConvTranspose2d(2 * c, c, 4, stride=2, padding=2, output_padding=1)
        self.bn5 = nn.BatchNorm2d(c)
        self.conv6 = nn.ConvTranspose2d(c, c, 9, stride=1, padding=4)
        self.dropout = nn.Dropout(p=dropout)
        self.heads = nn.ModuleList(nn.Conv2d(c, 1, 2) for _ in range(out_channels))
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight, gain=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = F.relu(self.bn3(self.conv3(x)))
        x = self.residual(x)
        x = F.relu(self.bn4(self.conv4(x)))
        x = F.relu(self.bn5(self.conv5(x)))
        x = self.dropout(self.conv6(x))
        return torch.cat([head(x) for head in self.heads], dim=1)


class GRConvNet(DenseGraspNet):
    """GR-ConvNet in the zoo protocol (:class:`model_zoo.api.GraspModel`); see the module docstring."""

    name = "grconvnet"
    stride = 4
    loss_kind = "smooth_l1"


def grconvnet(
    *,
    input: Literal["d", "rgb", "rgbd"] = "rgbd",
    channel_size: int = 32,
    dropout: float = 0.1,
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
) -> GRConvNet:
    """Build GR-ConvNet (the ``grconvnet3`` variant).

    Parameters
    ----------
    input : {"d", "rgb", "rgbd"}
        Network input; RGB-D by default.
    channel_size : int
        Width c of the first stage (16 and 32 are the published sizes).
    dropout : float
        Dropout probability before the heads (the training script's default 0.1; 0 = off).
    depth_mode, center_offset, length_fraction, width_scale, offset_scale, quality, quality_floor,
    peak_min_distance, peak_threshold, max_detections, regression_pixels
        See :class:`model_zoo.dense.DenseSpec`.
    """
    if isinstance(channel_size, bool) or not isinstance(channel_size, int) or channel_size < 1:
        raise ConfigError(f"channel_size must be a positive int, got {channel_size!r}")
    if not (isinstance(dropout, (int, float)) and 0.0 <= dropout < 1.0):
        raise ConfigError(f"dropout must be a probability in [0, 1), got {dropout!r}")
    spec = DenseSpec(
        length_fraction=length_fraction, width_scale=width_scale, offset_scale=offset_scale, quality=quality,
        quality_floor=quality_floor, depth_mode=depth_mode, center_offset=center_offset,
        peak_min_distance=peak_min_distance, peak_threshold=peak_threshold, max_detections=max_detections,
        regression_pixels=regression_pixels,
    )  # fmt: skip
    if input not in ("d", "rgb", "rgbd"):
        raise ConfigError(f"input must be 'd', 'rgb' or 'rgbd', got {input!r}")
    net = _GRConvNet3(DenseGraspNet.input_channels(input), spec.channels, channel_size, float(dropout))
    return GRConvNet(net, input=input, spec=spec)
