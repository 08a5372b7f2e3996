"""The RGB-D feature extractor of DGCAN and of the fusion ablations (the paper's Table V).

``fusion`` picks how depth enters:

==========  ==============================================================================
``rgb``     one ResNet on RGB only (uni-modal baseline)
``rgd``     one ResNet on RGD: the blue channel replaced by the normalised depth (early
            fusion, as Chu et al.)
``sum``     two ResNets; after res2, res3 and res4 the RGB stream continues with
            ``X_R + X_D``
``concat``  two ResNets; after each stage ``conv1x1([X_R ‖ X_D])`` (2C → C, no bias)
``lca``     two ResNets; after each stage Local Cross-modal Attention (:mod:`.lca`) with
            windows (5, 3, 3) — DGCAN
==========  ==============================================================================

In the two-stream modes the fused map replaces the RGB stream and the depth stream runs on
unchanged (as in the official code); the output is the fused res4 map (stride 16) on which the
GPN and the RoI head work.

Depth input: metres, normalised as ``(d − depth_mean) / depth_std`` (defaults: the official code's
RealSense statistics, 453.17 mm and 78.38 mm) and replicated to 3 channels. RGB arrives
ImageNet-normalised (:class:`model_zoo.api.Batch`), matching torchvision's ImageNet weights.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn
from torchvision.models import resnet

from graspnet_planar.errors import ConfigError
from model_zoo.dgcan.backbone import DEPTH_INITS, ResNetStages, build_resnet, stage_channels
from model_zoo.dgcan.lca import LocalCrossAttention

__all__ = ["FUSIONS", "ConcatFusion", "RGBDBackbone", "SumFusion", "build_rgbd_backbone"]

#: Fusion modes (the rows of the paper's Table V).
FUSIONS = ("lca", "rgb", "rgd", "sum", "concat")


class SumFusion(nn.Module):
    """``X_R + X_D``."""

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return rgb + depth


class ConcatFusion(nn.Module):
    """``conv1x1([X_R ‖ X_D])``, 2C → C channels, no bias (the fuse layer of LCA without attention)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.fuse = nn.Conv2d(2 * channels, channels, 1, bias=False)
        nn.init.kaiming_normal_(self.fuse.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return self.fuse(torch.cat([rgb, depth], dim=1))


class RGBDBackbone(nn.Module):
    """RGB (or RGD) stream, optional depth stream and the fusion blocks after res2, res3, res4.

    Built by :func:`build_rgbd_backbone`; ``forward(rgb, depth)`` returns the fused res4 map.

    Attributes
    ----------
    out_channels : int
        Channels of the res4 map (1024 for ResNet-50, 256 for ResNet-18/34).
    stride : int
        16.
    """

    stride = 16

    def __init__(
        self,
        fusion: str,
        rgb_stream: ResNetStages,
        depth_stream: ResNetStages | None,
        fusers: nn.ModuleList | None,
        out_channels: int,
        *,
        depth_mean: float,
        depth_std: float,
    ) -> None:
        super().__init__()
        self.fusion = fusion
        self.rgb_stream = rgb_stream
        self.depth_stream = depth_stream
        self.fusers = fusers
        self.out_channels = out_channels
        self.depth_mean, self.depth_std = float(depth_mean), float(depth_std)

    def normalise_depth(self, depth: torch.Tensor) -> torch.Tensor:
        """(B, 1, H, W) metres → (B, 1, H, W) ``(d − depth_mean) / depth_std``."""
        return (depth - self.depth_mean) / self.depth_std

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Fused res4 features.

        Parameters
        ----------
        rgb : (B, 3, H, W) float tensor
            ImageNet-normalised RGB; ``H`` and ``W`` multiples of 16.
        depth : (B, 1, H, W) float tensor
            Metres, holes filled.

        Returns
        -------
        (B, out_channels, H/16, W/16) tensor
        """
        d = self.normalise_depth(depth)
        if self.fusion == "rgd":
            x = torch.cat([rgb[:, :2], d], dim=1)
        else:
            x = rgb
        x = self.rgb_stream.stem(x)
        if self.depth_stream is None or self.fusers is None:
            for stage in self.rgb_stream.stages:
                x = stage(x)
            return x
        y = self.depth_stream.stem(d.expand(-1, 3, -1, -1))
        for rgb_stage, depth_stage, fuser in zip(
            self.rgb_stream.stages, self.depth_stream.stages, self.fusers, strict=True
        ):
            x = rgb_stage(x)
            y = depth_stage(y)
            x = fuser(x, y)
        return x


def build_rgbd_backbone(
    *,
    backbone: str = "resnet50",
    fusion: str = "lca",
    norm: Literal["frozen", "batch"] = "frozen",
    pretrained: str | os.PathLike[str] | None = None,
    depth_pretrained: str | os.PathLike[str] | None = None,
    depth_init: Literal["paper", "code"] = "paper",
    frozen_stages: int = -1,
    lca_windows: Sequence[int] = (5, 3, 3),
    lca_heads: int = 8,
    attention_logits: Literal["head", "channel"] = "head",
    positional_encoding: bool = True,
    lca_fuse_with_encoding: bool = False,
    depth_mean: float = 0.45317,
    depth_std: float = 0.07838,
) -> tuple[RGBDBackbone, nn.Module]:
    """The feature extractor and the res5 stage (for the RoI head) of the RGB stream's ResNet.

    Parameters
    ----------
    backbone : {"resnet50", "resnet18", "resnet34"}
    fusion : {"lca", "rgb", "rgd", "sum", "concat"}
    norm : {"frozen", "batch"}
        Normalisation of the RGB stream, the res5 head and (``depth_init="paper"``) the depth stream.
    pretrained : path-like, optional
        Local torchvision ResNet weights for the RGB (or RGD) stream and res5.
    depth_pretrained : path-like, optional
        Weights of the depth stream under ``depth_init="paper"``; defaults to ``pretrained``.
    depth_init : {"paper", "code"}
        See :mod:`model_zoo.dgcan.backbone`.
    frozen_stages : int
        Stages of both streams without gradients (-1 none, 0 stem, 1 stem + res2, …).
    lca_windows : three odd ints
        LCA windows after res2, res3, res4.
    lca_heads, attention_logits, positional_encoding, lca_fuse_with_encoding
        :class:`~model_zoo.dgcan.lca.LocalCrossAttention` options.
    depth_mean, depth_std : float
        Depth normalisation, metres.

    Returns
    -------
    (RGBDBackbone, nn.Module)
        The extractor and the RGB ResNet's ``layer4``.
    """
    if fusion not in FUSIONS:
        raise ConfigError(f"fusion must be one of {', '.join(FUSIONS)}, got {fusion!r}")
    if depth_init not in DEPTH_INITS:
        raise ConfigError(f"depth_init must be one of {', '.join(DEPTH_INITS)}, got {depth_init!r}")
    if depth_std <= 0:
        raise ConfigError(f"depth_std must be positive, got {depth_std}")
    channels = stage_channels(backbone)
    rgb_net: resnet.ResNet = build_resnet(backbone, norm=norm, weights=pretrained)
    rgb_stream = ResNetStages(rgb_net, frozen_stages=frozen_stages)
    depth_stream = fusers = None
    if fusion in ("sum", "concat", "lca"):
        if depth_init == "code":
            depth_net = build_resnet(backbone, norm="frozen", weights=None, zero_init_residual=True)
        else:
            weights = depth_pretrained if depth_pretrained is not None else pretrained
            depth_net = build_resnet(backbone, norm=norm, weights=weights)
        depth_stream = ResNetStages(depth_net, frozen_stages=frozen_stages)
        windows = [int(k) for k in lca_windows]
        if len(windows) != 3:
            raise ConfigError(f"lca_windows needs three window sizes (res2, res3, res4), got {list(lca_windows)}")
        blocks: list[nn.Module] = []
        for c, k in zip(channels[:3], windows, strict=True):
            if fusion == "sum":
                blocks.append(SumFusion())
            elif fusion == "concat":
                blocks.append(ConcatFusion(c))
            else:
                blocks.append(
                    LocalCrossAttention(
                        c,
                        k,
                        heads=lca_heads,
                        logits=attention_logits,
                        positional_encoding=positional_encoding,
                        fuse_with_encoding=lca_fuse_with_encoding,
                    )
                )
        fusers = nn.ModuleList(blocks)
    extractor = RGBDBackbone(
        fusion, rgb_stream, depth_stream, fusers, channels[2], depth_mean=depth_mean, depth_std=depth_std
    )
    return extractor, rgb_net.layer4
