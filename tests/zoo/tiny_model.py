"""A small dense grasp model of the recipes' tests: follows ``model_zoo.api`` and trains in seconds.

Per cell of a stride-``stride`` grid it predicts graspability, ``cos 2θ``, ``sin 2θ``, the log
jaw opening and the fingertip depth's offset from the measured depth of the cell. A label's cell
is the one containing its centre. It is here so the recipes (train, checkpoint, predict, CLI) are
tested through the protocol alone, independently of the reference models.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from model_zoo.api import Batch


class TinyGraspNet(nn.Module):
    name = "tiny"

    def __init__(self, *, channels: int = 8, stride: int = 8, top_k: int = 20, threshold: float = 0.5) -> None:
        super().__init__()
        self.stride, self.top_k, self.threshold = stride, top_k, threshold
        self.body = nn.Sequential(
            nn.Conv2d(4, channels, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(),
        )
        self.head = nn.Conv2d(channels, 5, 1)

    def _maps(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([batch.rgb, (batch.depth - 0.7) / 0.3], dim=1)
        h, w = x.shape[-2:]
        s = self.stride
        x = F.pad(x, (0, (-w) % s, 0, (-h) % s))
        x = F.avg_pool2d(x, s)
        depth = F.avg_pool2d(F.pad(batch.depth, (0, (-w) % s, 0, (-h) % s), mode="replicate"), s)
        return self.head(self.body(x)), depth

    def forward(self, batch: Batch) -> dict[str, torch.Tensor]:
        out, depth = self._maps(batch)
        b, _, gh, gw = out.shape
        target = torch.zeros(b, gh, gw, device=out.device)
        reg_loss = out.sum() * 0.0
        n_pos = 0
        for i, g in enumerate(batch.grasps):
            if len(g) == 0:
                continue
            cu = (g[:, 0] / self.stride).long().clamp(0, gw - 1)
            cv = (g[:, 1] / self.stride).long().clamp(0, gh - 1)
            target[i, cv, cu] = 1.0
            pred = out[i, 1:, cv, cu]  # (4, n)
            want = torch.stack(
                [
                    torch.cos(2 * g[:, 5]),
                    torch.sin(2 * g[:, 5]),
                    torch.log(g[:, 3].clamp(min=1.0) / 32.0),
                    (g[:, 2] - depth[i, 0, cv, cu]) / 0.01,
                ]
            )
            reg_loss = reg_loss + F.smooth_l1_loss(pred, want, reduction="sum")
            n_pos += len(g)
        cls_loss = F.binary_cross_entropy_with_logits(out[:, 0], target)
        reg_loss = reg_loss / max(n_pos, 1)
        return {"loss": cls_loss + reg_loss, "loss_cls": cls_loss, "loss_reg": reg_loss}

    @torch.no_grad()
    def predict(self, batch: Batch) -> list[torch.Tensor]:
        out, depth = self._maps(batch)
        b, _, _, gw = out.shape
        h, w = batch.rgb.shape[-2:]
        results = []
        for i in range(b):
            prob = torch.sigmoid(out[i, 0]).flatten()
            keep = torch.nonzero(prob > self.threshold).flatten()
            keep = keep[torch.argsort(prob[keep], descending=True)][: self.top_k]
            cv, cu = keep // gw, keep % gw
            u = ((cu.float() + 0.5) * self.stride).clamp(max=w - 1)
            v = ((cv.float() + 0.5) * self.stride).clamp(max=h - 1)
            cos2, sin2, logw, dd = out[i, 1:, cv, cu]
            theta = torch.atan2(sin2, cos2) / 2
            theta = torch.remainder(theta + math.pi / 2, math.pi) - math.pi / 2
            width = 32.0 * torch.exp(logw.clamp(-3, 3))
            d = depth[i, 0, cv, cu] + 0.01 * dd
            results.append(torch.stack([u, v, d, width, width / 2, theta, prob[keep]], dim=1))
        return results


def tiny(*, channels: int = 8, stride: int = 8, top_k: int = 20, threshold: float = 0.5) -> TinyGraspNet:
    """A tiny dense grasp model (tests only)."""
    return TinyGraspNet(channels=channels, stride=stride, top_k=top_k, threshold=threshold)


class FixedGrasps(nn.Module):
    """Predicts the same batch-pixel rectangles in every view (a model whose output a test knows).

    ``rows``: ``(u, v, d_offset, w, h, θ, score)``; the fingertip depth is the view's ``depth`` at
    ``(u, v)`` plus ``d_offset``. A learnable scalar keeps it a trainable module.
    """

    name = "fixed"

    def __init__(self, *, rows: tuple[tuple[float, ...], ...] = ((10.0, 5.0, 0.01, 4.0, 2.0, 0.3, 0.9),)) -> None:
        super().__init__()
        self.rows = torch.tensor(rows, dtype=torch.float32).reshape(-1, 7)
        self.bias = nn.Parameter(torch.zeros(()))

    def forward(self, batch: Batch) -> dict[str, torch.Tensor]:
        loss = (self.bias - 1.0) ** 2
        return {"loss": loss}

    @torch.no_grad()
    def predict(self, batch: Batch) -> list[torch.Tensor]:
        out = []
        for i in range(len(batch)):
            rows = self.rows.clone()
            u = rows[:, 0].long().clamp(0, batch.depth.shape[-1] - 1)
            v = rows[:, 1].long().clamp(0, batch.depth.shape[-2] - 1)
            rows[:, 2] = batch.depth[i, 0, v, u] + rows[:, 2]
            out.append(rows[torch.argsort(rows[:, 6], descending=True)])
        return out


def fixed(*, rows: tuple[tuple[float, ...], ...] = ((10.0, 5.0, 0.01, 4.0, 2.0, 0.3, 0.9),)) -> FixedGrasps:
    """A model with known output (tests only)."""
    return FixedGrasps(rows=rows)
