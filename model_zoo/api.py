"""The one interface every reference model, the data loader and the recipes share.

A batch of views (:class:`Batch`) goes into a model (:class:`GraspModel`); in training the model
returns its losses, in evaluation its ranked planar grasps. Grasp rows are always
:data:`GRASP_COLUMNS` — ``(u, v, d, w, h, θ, score)`` — in the *batch's* pixel frame (after
resizing and augmentation); :attr:`ViewMeta.scale` maps them back to the original image.

Conventions (``docs/conventions.md``): ``u, v`` pixels with the origin at the centre of the
top-left pixel; ``d`` metres (camera-frame depth of the fingertips); ``w`` jaw opening and ``h``
finger size in pixels at depth ``d``; ``θ`` radians, closing axis from +u toward +v, in
``[-π/2, π/2)``; ``score`` the grasp quality (the shards' ``1.1 − μ``: 0.9 at μ = 0.2 down to −0.1 at
μ = 1.2; higher is better).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from graspnet_planar.camera import CameraIntrinsics

if TYPE_CHECKING:  # torch is an optional extra: import it only where a model runs
    import torch

__all__ = [
    "COL_D",
    "COL_H",
    "COL_SCORE",
    "COL_THETA",
    "COL_U",
    "COL_V",
    "COL_W",
    "GRASP_COLUMNS",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "Batch",
    "GraspModel",
    "ViewMeta",
]

#: Columns of every grasp tensor a dataset yields and a model predicts.
GRASP_COLUMNS = ("u", "v", "d", "w", "h", "theta", "score")
#: The index of each column (``rows[:, COL_SCORE]``): the one place the zoo's code learns the layout.
COL_U, COL_V, COL_D, COL_W, COL_H, COL_THETA, COL_SCORE = (GRASP_COLUMNS.index(c) for c in GRASP_COLUMNS)

#: RGB normalisation of the ImageNet-trained torchvision backbones (applied by the dataset).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class ViewMeta:
    """Where a batch image came from and how to map its pixels back.

    ``u_original = u_batch / scale`` (the same for ``v``, ``w``, ``h``) for an un-augmented image;
    augmentation is applied in training only, so predictions are always un-augmented.
    """

    scene: int
    camera: str
    view: int
    scale: float
    #: the original image's camera (its size, focal lengths and depth scale)
    intrinsics: CameraIntrinsics
    #: whatever else a dataset wants to carry (shard path, flips applied, ...)
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class Batch:
    """A batch of ``B`` RGB-D views of one size ``H × W``.

    rgb : (B, 3, H, W) float32, normalised with :data:`IMAGENET_MEAN` / :data:`IMAGENET_STD`.
    depth : (B, 1, H, W) float32 metres, holes filled and smoothed (never 0).
    depth_raw : (B, 1, H, W) float32 metres as measured, 0 where the sensor had no reading.
    grasps : B tensors (N_i, 7) float32, :data:`GRASP_COLUMNS`; empty for unlabelled views.
    meta : B :class:`ViewMeta`.
    """

    rgb: torch.Tensor
    depth: torch.Tensor
    depth_raw: torch.Tensor
    grasps: list[torch.Tensor]
    meta: list[ViewMeta]

    def __len__(self) -> int:
        return len(self.meta)

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Batch:
        """The same batch with every tensor on ``device``."""
        return replace(
            self,
            rgb=self.rgb.to(device, non_blocking=non_blocking),
            depth=self.depth.to(device, non_blocking=non_blocking),
            depth_raw=self.depth_raw.to(device, non_blocking=non_blocking),
            grasps=[g.to(device, non_blocking=non_blocking) for g in self.grasps],
        )


class GraspModel:
    """What every model in the zoo is: a ``torch.nn.Module`` with these two methods.

    ``forward(batch)`` (training mode, labels in ``batch.grasps``) returns a dict of scalar loss
    tensors with the total under ``"loss"``. ``predict(batch)`` (under ``torch.no_grad()``, eval
    mode) returns ``B`` tensors ``(M_i, 7)`` of :data:`GRASP_COLUMNS` in the batch's pixel frame,
    sorted by descending score. Models are built by ``model_zoo.registry.build_model(config)``.

    This class is documentation and an ``isinstance``-free protocol; models subclass
    ``torch.nn.Module`` directly.
    """

    name: str

    def forward(self, batch: Batch) -> dict[str, torch.Tensor]:  # pragma: no cover - protocol
        raise NotImplementedError

    def predict(self, batch: Batch) -> list[torch.Tensor]:  # pragma: no cover - protocol
        raise NotImplementedError
