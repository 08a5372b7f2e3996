"""GRoI-Net regression targets: 6-D grasps ``(u, v, d, w, h, θ)`` against horizontal RoIs.

For a RoI with centre ``(u_r, v_r)``, size ``w_r × h_r`` and reference depth ``d_o`` (the measured —
hole-filled and smoothed — depth at the RoI centre), a grasp is encoded as (paper, §IV-C)

``t = (t_u, t_v, t_d, t_w, t_h, t_sin, t_cos)`` with ``t_u = (u − u_r)/w_r``, ``t_v = (v − v_r)/h_r``,
``t_d = d − d_o``, ``t_w = log(w/w_r)``, ``t_h = log(h/h_r)``, ``t_sin = sin 2θ``, ``t_cos = cos 2θ``

(the RoI's own angle is 0), each divided by its target std (the official code's
``(0.1, 0.1, 10 mm, 0.2, 0.2, 1, 1)``, in this order). Decoding: ``θ = atan2(sin, cos)/2`` folded
into ``[-π/2, π/2)``, ``d = d_o + t_d``.

``depth_mode`` switches the depth part (the paper's Table IV):

- ``"regression"`` (DGCAN): as above, 7 regression outputs.
- ``"classification"``: depth as one of ``bins`` classes uniformly covering ``bin_range`` (metres;
  the paper: 40 bins between the scenes' minimum and maximum depth, about 6 mm wide); 6 regression
  outputs plus ``bins`` logits; decoded at the bin centre. Depths outside the range fall in the end
  bins.
- ``"center"``: no depth output (6 regression outputs); ``d`` = the measured depth at the decoded
  grasp centre + ``center_offset`` (20 mm).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from graspnet_planar.errors import ConfigError
from graspnet_planar.gripper import GRASPNETAPI_GRASP_DEPTH
from model_zoo.dgcan.anchors import BBOX_CLAMP

__all__ = ["DEPTH_MODES", "GraspCoder", "sample_depth"]

#: Grasp-depth modes (the rows of the paper's Table IV).
DEPTH_MODES = ("regression", "classification", "center")


def sample_depth(depth: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """The depth map at the pixels nearest to ``(u, v)`` (clamped into the image).

    Parameters
    ----------
    depth : (H, W) float tensor
        Metres.
    u, v : (N,) float tensors
        Pixel coordinates (origin at the centre of the top-left pixel).

    Returns
    -------
    (N,) tensor
        Metres.
    """
    h, w = depth.shape
    col = torch.round(u.detach()).long().clamp(0, w - 1)
    row = torch.round(v.detach()).long().clamp(0, h - 1)
    return depth[row, col]


class GraspCoder:
    """Encode 6-D grasps against RoIs and decode head outputs back (see the module docstring).

    Parameters
    ----------
    depth_mode : {"regression", "classification", "center"}
    stds : 7 floats
        Target stds of ``(t_u, t_v, t_d, t_w, t_h, t_sin, t_cos)``; ``t_d``'s in metres (only
        ``"regression"`` uses it).
    bins : int
        Depth classes (``"classification"``).
    bin_range : (float, float)
        ``(d_min, d_max)`` metres covered by the depth classes.
    center_offset : float
        Metres added to the measured centre depth (``"center"``).
    """

    def __init__(
        self,
        depth_mode: str = "regression",
        *,
        stds: Sequence[float] = (0.1, 0.1, 0.01, 0.2, 0.2, 1.0, 1.0),
        bins: int = 40,
        bin_range: Sequence[float] = (0.3, 0.7),
        center_offset: float = GRASPNETAPI_GRASP_DEPTH,
    ) -> None:
        if depth_mode not in DEPTH_MODES:
            raise ConfigError(f"depth_mode must be one of {', '.join(DEPTH_MODES)}, got {depth_mode!r}")
        stds = tuple(float(s) for s in stds)
        if len(stds) != 7 or min(stds) <= 0:
            raise ConfigError(f"grasp target stds need 7 positive values (u, v, d, w, h, sin, cos), got {list(stds)}")
        lo, hi = (float(x) for x in bin_range)
        if depth_mode == "classification" and (bins < 2 or not hi > lo):
            raise ConfigError(
                f"depth classification needs bins ≥ 2 and bin_range (min, max) with max > min, got {bins}, {[lo, hi]}"
            )
        self.depth_mode = depth_mode
        self.stds = stds
        self.bins = int(bins) if depth_mode == "classification" else 0
        self.bin_range = (lo, hi)
        self.center_offset = float(center_offset)

    @property
    def num_regression(self) -> int:
        """Regression outputs per RoI: 7 with depth regression, else 6."""
        return 7 if self.depth_mode == "regression" else 6

    def _std(self, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
        s = list(self.stds)
        if self.depth_mode != "regression":
            del s[2]
        return torch.tensor(s, device=device, dtype=dtype)

    def depth_class(self, d: torch.Tensor) -> torch.Tensor:
        """(N,) metres → (N,) int64 depth class in ``[0, bins)``."""
        lo, hi = self.bin_range
        k = torch.floor((d - lo) / (hi - lo) * self.bins).long()
        return k.clamp(0, self.bins - 1)

    def bin_centres(self, device: torch.device | None = None) -> torch.Tensor:
        """(bins,) float32 centre depth of every class, metres."""
        lo, hi = self.bin_range
        width = (hi - lo) / self.bins
        return lo + width * (torch.arange(self.bins, dtype=torch.float32, device=device) + 0.5)

    def encode(
        self, grasps: torch.Tensor, rois: torch.Tensor, ref_depth: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Regression (and depth-class) targets of grasps against their RoIs.

        Parameters
        ----------
        grasps : (N, ≥6) float tensor
            ``(u, v, d, w, h, θ, …)`` in pixels, metres and radians (``w``, ``h`` > 0).
        rois : (N, 4) float tensor
            ``(u1, v1, u2, v2)``.
        ref_depth : (N,) float tensor
            ``d_o`` of each RoI, metres.

        Returns
        -------
        targets : (N, num_regression) tensor
            Normalised deltas (``t_d`` omitted unless ``"regression"``).
        depth_class : (N,) int64 tensor or None
            Only for ``"classification"``.
        """
        rw = (rois[:, 2] - rois[:, 0]).clamp(min=1.0)
        rh = (rois[:, 3] - rois[:, 1]).clamp(min=1.0)
        ru = 0.5 * (rois[:, 0] + rois[:, 2])
        rv = 0.5 * (rois[:, 1] + rois[:, 3])
        u, v, d, w, h, theta = grasps[:, :6].unbind(1)
        cols = [(u - ru) / rw, (v - rv) / rh]
        if self.depth_mode == "regression":
            cols.append(d - ref_depth)
        cols += [
            torch.log(w.clamp(min=1e-3) / rw),
            torch.log(h.clamp(min=1e-3) / rh),
            torch.sin(2 * theta),
            torch.cos(2 * theta),
        ]
        targets = torch.stack(cols, dim=1) / self._std(grasps.device, grasps.dtype)
        return targets, (self.depth_class(d) if self.depth_mode == "classification" else None)

    def decode(
        self,
        deltas: torch.Tensor,
        rois: torch.Tensor,
        ref_depth: torch.Tensor,
        *,
        depth_logits: torch.Tensor | None = None,
        depth_map: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Grasps from head outputs.

        Parameters
        ----------
        deltas : (N, num_regression) float tensor
            Normalised regression outputs.
        rois : (N, 4) float tensor
            ``(u1, v1, u2, v2)``.
        ref_depth : (N,) float tensor
            ``d_o`` of each RoI (``"regression"``).
        depth_logits : (N, bins) float tensor, optional
            Needed for ``"classification"``.
        depth_map : (H, W) float tensor, optional
            Measured depth, needed for ``"center"``.

        Returns
        -------
        (N, 6) tensor
            ``(u, v, d, w, h, θ)`` with ``θ`` in ``[-π/2, π/2)``.
        """
        t = deltas * self._std(deltas.device, deltas.dtype)
        rw = (rois[:, 2] - rois[:, 0]).clamp(min=1.0)
        rh = (rois[:, 3] - rois[:, 1]).clamp(min=1.0)
        ru = 0.5 * (rois[:, 0] + rois[:, 2])
        rv = 0.5 * (rois[:, 1] + rois[:, 3])
        if self.depth_mode == "regression":
            tu, tv, td, tw, th, ts, tc = t.unbind(1)
        else:
            tu, tv, tw, th, ts, tc = t.unbind(1)
        u = ru + tu * rw
        v = rv + tv * rh
        w = rw * torch.exp(tw.clamp(-BBOX_CLAMP, BBOX_CLAMP))
        h = rh * torch.exp(th.clamp(-BBOX_CLAMP, BBOX_CLAMP))
        theta = 0.5 * torch.atan2(ts, tc)
        theta = torch.where(theta >= math.pi / 2, theta - math.pi, theta)
        if self.depth_mode == "regression":
            d = ref_depth + td
        elif self.depth_mode == "classification":
            if depth_logits is None:
                raise ConfigError("depth classification decoding needs the depth logits")
            d = self.bin_centres(deltas.device).to(deltas.dtype)[depth_logits.argmax(dim=1)]
        else:
            if depth_map is None:
                raise ConfigError("centre-depth decoding needs the depth map")
            d = sample_depth(depth_map, u, v) + self.center_offset
        return torch.stack([u, v, d, w, h, theta], dim=1)
