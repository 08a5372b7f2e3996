"""ResNet streams for DGCAN and its baselines: torchvision ResNets cut into stages.

A stream is the stem and res2 … res4 (strides 4, 8, 16) of a torchvision ResNet; res5 (stride 32)
is kept apart as the RoI head of the second stage. Weights never come from a hub: ``weights`` is
a local ``.pth`` file holding a torchvision ResNet ``state_dict`` (e.g. what
``torchvision.models.resnet50(weights="IMAGENET1K_V2").state_dict()`` saves, or a dict with such
a ``state_dict`` under ``"state_dict"`` or ``"model"``); its ``fc.*`` entries are ignored and any
other mismatch is a :class:`~graspnet_planar.errors.ConfigError` naming the file and the keys.

Normalisation layers:

- ``"frozen"`` (default; the official code's ``BN(requires_grad=False)``, ``norm_eval=True``):
  :class:`torchvision.ops.FrozenBatchNorm2d` — the loaded statistics and affine parameters never
  change. Without a weights file they are the identity.
- ``"batch"``: trainable :class:`torch.nn.BatchNorm2d` (batch statistics in training), for training
  from scratch (no ImageNet weights here).

The depth stream's initialisation (``depth_init``) is where the paper and the official code part:

- ``"paper"``: "the model is initialized by the weights pre-trained on ImageNet" — the depth
  stream loads the same kind of weights file as the RGB one and uses ``norm``.
- ``"code"``: the official config builds the depth ResNet with no weights, frozen BN and
  ``zero_init_residual=True``, so every residual branch ends in a frozen zero scale and the stream
  reduces to the stem and the three shortcut 1×1 convolutions. Reproduced exactly: random
  (Kaiming) weights, last BN of every block zero, BN frozen whatever ``norm`` says.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

import torch
from torch import nn
from torchvision.models import resnet
from torchvision.ops import FrozenBatchNorm2d

from graspnet_planar.errors import ConfigError

__all__ = [
    "BACKBONES",
    "DEPTH_INITS",
    "NORMS",
    "NO_WEIGHTS",
    "ResNetStages",
    "build_resnet",
    "load_resnet_weights",
    "stage_channels",
]

log = logging.getLogger(__name__)

_BUILDERS: dict[str, Callable[..., resnet.ResNet]] = {
    "resnet18": resnet.resnet18,
    "resnet34": resnet.resnet34,
    "resnet50": resnet.resnet50,
}
#: Backbones a builder accepts (ResNet-50 is the paper's; the smaller ones are for quick tests).
BACKBONES = tuple(_BUILDERS)

#: ``model.pretrained`` value that asks for random backbone weights explicitly (training refuses an unset one).
NO_WEIGHTS = "none"
#: Normalisation layers of the streams.
NORMS = ("frozen", "batch")
#: Depth-stream initialisations: the paper's ImageNet weights, or the official code's zero residuals.
DEPTH_INITS = ("paper", "code")


def stage_channels(backbone: str) -> tuple[int, int, int, int]:
    """Output channels of res2, res3, res4 and res5 of a backbone.

    Parameters
    ----------
    backbone : {"resnet18", "resnet34", "resnet50"}

    Returns
    -------
    (int, int, int, int)
        ``(64, 128, 256, 512)`` for the basic-block ResNets, ``(256, 512, 1024, 2048)`` for ResNet-50.
    """
    _check_choice("backbone", backbone, BACKBONES)
    expansion = 4 if backbone == "resnet50" else 1
    return (64 * expansion, 128 * expansion, 256 * expansion, 512 * expansion)


def _check_choice(what: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{what} must be one of {', '.join(choices)}, got {value!r}")


def _weights_state(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(
            f"weights file {p} does not exist (give a local .pth holding a torchvision ResNet state_dict)"
        )
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds on a bad file
        raise ConfigError(f"weights file {p} cannot be read as a torch state_dict: {exc}") from exc
    for wrapper in ("state_dict", "model"):
        if isinstance(obj, Mapping) and wrapper in obj and isinstance(obj[wrapper], Mapping):
            obj = obj[wrapper]
    if not isinstance(obj, Mapping) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ConfigError(f"weights file {p} does not hold a state_dict of tensors")
    return {str(k).removeprefix("module."): v for k, v in obj.items()}


def load_resnet_weights(model: resnet.ResNet, path: str | os.PathLike[str]) -> None:
    """Load a torchvision ResNet ``state_dict`` from a local file into ``model``, strictly.

    Parameters
    ----------
    model : torchvision ResNet
        The network to fill (its classifier ``fc`` is not used and not loaded).
    path : path-like
        A ``.pth`` file (see the module docstring).

    Raises
    ------
    ConfigError
        The file is missing or unreadable, or its keys or shapes do not match the network (the
        message names the file and the first offending keys).
    """
    state = {k: v for k, v in _weights_state(path).items() if not k.startswith("fc.")}
    state = {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}
    own = {
        k: v for k, v in model.state_dict().items() if not k.startswith("fc.") and not k.endswith("num_batches_tracked")
    }
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong = sorted(k for k in set(own) & set(state) if tuple(own[k].shape) != tuple(state[k].shape))
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing ({', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''})")
        if unexpected:
            parts.append(
                f"{len(unexpected)} unexpected ({', '.join(unexpected[:5])}{' ...' if len(unexpected) > 5 else ''})"
            )
        if wrong:
            shown = ", ".join(f"{k} {tuple(state[k].shape)} ≠ {tuple(own[k].shape)}" for k in wrong[:5])
            parts.append(f"{len(wrong)} of the wrong shape ({shown}{' ...' if len(wrong) > 5 else ''})")
        raise ConfigError(f"weights file {path} does not fit this network: " + "; ".join(parts))
    model.load_state_dict(state, strict=False)
    log.info("loaded %d tensors from %s", len(state), path)


def build_resnet(
    backbone: str,
    *,
    norm: Literal["frozen", "batch"] = "frozen",
    weights: str | os.PathLike[str] | None = None,
    zero_init_residual: bool = False,
) -> resnet.ResNet:
    """A torchvision ResNet, randomly initialised or loaded from a local weights file.

    Parameters
    ----------
    backbone : {"resnet18", "resnet34", "resnet50"}
    norm : {"frozen", "batch"}
        Normalisation layers (see the module docstring).
    weights : path-like, optional
        Local torchvision ResNet ``state_dict`` file; None or ``"none"`` (the recipes' explicit
        "train from random weights", :data:`NO_WEIGHTS`) keeps the random initialisation.
    zero_init_residual : bool
        Zero the last BN scale of every residual block (torchvision's / mmdetection's option).

    Returns
    -------
    torchvision.models.ResNet
    """
    _check_choice("backbone", backbone, BACKBONES)
    _check_choice("norm", norm, NORMS)
    norm_layer = FrozenBatchNorm2d if norm == "frozen" else nn.BatchNorm2d
    model = _BUILDERS[backbone](weights=None, norm_layer=norm_layer, zero_init_residual=zero_init_residual)
    if weights is not None and str(weights) != NO_WEIGHTS:
        load_resnet_weights(model, weights)
    return model


class ResNetStages(nn.Module):
    """The stem and res2, res3, res4 of a ResNet, run stage by stage.

    Parameters
    ----------
    net : torchvision ResNet
        Its ``conv1 … layer3`` are taken over (``layer4`` and ``fc`` are not).
    frozen_stages : int
        Stages whose parameters get no gradient: -1 none, 0 the stem, 1 the stem and res2, …
    """

    def __init__(self, net: resnet.ResNet, *, frozen_stages: int = -1) -> None:
        super().__init__()
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
        self.stages = nn.ModuleList([net.layer1, net.layer2, net.layer3])
        if frozen_stages > 3:
            raise ConfigError(f"frozen_stages must be at most 3 (the stem and res2 … res4), got {frozen_stages}")
        for i, module in enumerate([self.stem, *self.stages]):
            if i <= frozen_stages:
                for param in module.parameters():
                    param.requires_grad_(False)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """(B, 3, H, W) image → [res2 (stride 4), res3 (stride 8), res4 (stride 16)] feature maps."""
        x = self.stem(x)
        out = []
        for stage in self.stages:
            x = stage(x)
            out.append(x)
        return out
