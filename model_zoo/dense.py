"""Dense grasp maps: the targets and the decoding shared by the GG-CNN2 and GR-ConvNet baselines.

A dense model predicts, at every pixel, five maps (:data:`DENSE_MAPS`):

``quality``
    Grasp quality Q: the label's score (``quality="score"``, floored at ``quality_floor`` so a
    poor grasp still differs from background 0) or 1 (``"binary"``, GG-CNN's target) inside each
    label's "compact" rectangle, 0 elsewhere.
``cos2theta``, ``sin2theta``
    ``cos 2θ`` and ``sin 2θ`` of the grasp angle (symmetric under ``θ + π``).
``width``
    Jaw opening ``w / (width_scale · scale)``, clipped to [0, 1]: ``width_scale`` is in pixels of
    the original image, so the target means the same at any input size.
``depth_offset``
    ``(d − D(p)) / offset_scale``: the label's fingertip depth minus the input depth at that pixel.

Losses (:func:`dense_losses`): Q over every pixel; the angle, width and depth-offset maps only inside
labels (``DenseSpec.regression_pixels``; the originals train the angle and width everywhere).

Targets (:func:`draw_dense_targets`) follow GG-CNN's ``GraspRectangle.draw``: each label paints its
compact rectangle — ``length_fraction`` (1/3) of the opening along the closing axis, the full jaw
size across it; where rectangles overlap, the one of higher quality wins (every map comes from
that label). Outputs are smoothed (:func:`smooth_maps`: Gaussian σ = 2 px on Q and the angle maps,
σ = 1 px on width and depth offset, as GG-CNN's ``post_process_output``, except that the angle is
smoothed through ``cos 2θ / sin 2θ`` rather than as an angle, which does not wrap) and grasps are
read at the local maxima of Q (:func:`find_peaks`, ``skimage.feature.peak_local_max`` semantics
with a max-pool): ``θ = atan2(sin, cos) / 2``, ``w`` from the width map, ``d = D(u, v) + offset``
(or ``D(u, v) + center_offset`` with ``depth_mode="center"``), ``h`` = the gripper's finger height
in pixels at ``d``, score = Q.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from graspnet_planar.errors import ConfigError, GraspArrayError
from graspnet_planar.gripper import GRASPNETAPI_GRASP_DEPTH, GripperSpec
from model_zoo.api import COL_D, COL_H, COL_SCORE, COL_THETA, COL_U, COL_V, COL_W, Batch, ViewMeta

__all__ = [
    "DENSE_MAPS",
    "DenseGraspNet",
    "DenseSpec",
    "decode_peaks",
    "dense_losses",
    "draw_dense_targets",
    "find_peaks",
    "gaussian_blur",
    "smooth_maps",
]

#: Channels of a dense model's output, in order.
DENSE_MAPS = ("quality", "cos2theta", "sin2theta", "width", "depth_offset")

_MAX_CELLS = 1 << 22  # pixel candidates rasterised at once (memory bound of draw_dense_targets)


@dataclass(frozen=True)
class DenseSpec:
    """How labels become dense maps and maps become grasps.

    Attributes
    ----------
    length_fraction : float
        Fraction of the opening a label paints along the closing axis (GG-CNN: 1/3).
    width_scale : float
        Opening, in original-image pixels, that maps to width 1.
    offset_scale : float
        Depth offset, metres, that maps to 1.
    quality : {"score", "binary"}
        Q target inside a label: its score, or 1.
    quality_floor : float
        Smallest Q of a label with ``quality="score"`` (scores reach −0.1 at μ = 1.2).
    depth_mode : {"offset", "center"}
        ``d`` from the predicted offset map, or the measured centre depth + ``center_offset``.
    center_offset : float
        Metres added to the centre depth in ``"center"`` mode (DGCAN's "center" row: 20 mm).
    peak_min_distance : int
        Peaks are at least this many pixels apart (Chebyshev), in batch pixels.
    peak_threshold : float or None
        A peak's Q must exceed this (the string ``"none"``, as a TOML file writes None, is None);
        ``None`` (default) keeps the best ``max_detections`` peaks
        whatever their Q — the AP divides P@k by k, so low-ranked extra grasps never lower it, and
        a briefly trained model still proposes its best guesses (GG-CNN uses 0.2).
    max_detections : int
        Most grasps per image.
    regression_pixels : {"labels", "all"}
        Where the width and angle maps are trained. ``"labels"`` (default): only inside the labels'
        compact rectangles, as the depth offset always is — these maps are read only at a peak of
        Q, and a background target of 0 (a zero-width, angle-less grasp) is never a valid output.
        ``"all"``: every pixel, background included (GG-CNN's and GR-ConvNet's original loss), which
        pulls the width map toward 0 everywhere until a long schedule separates it: briefly trained
        models then find the right centres but decode jaws of a few pixels (docs/zoo.md, "the width
        defect").
    """

    length_fraction: float = 1.0 / 3.0
    width_scale: float = 300.0
    offset_scale: float = 0.05
    quality: Literal["score", "binary"] = "score"
    quality_floor: float = 0.1
    depth_mode: Literal["offset", "center"] = "offset"
    center_offset: float = GRASPNETAPI_GRASP_DEPTH
    peak_min_distance: int = 5
    peak_threshold: float | None = None
    max_detections: int = 200
    regression_pixels: Literal["labels", "all"] = "labels"

    def __post_init__(self) -> None:
        positive = ("length_fraction", "width_scale", "offset_scale")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive number, got {value!r}")
        if self.quality not in ("score", "binary"):
            raise ConfigError(f"quality must be 'score' or 'binary', got {self.quality!r}")
        if self.depth_mode not in ("offset", "center"):
            raise ConfigError(f"depth_mode must be 'offset' or 'center', got {self.depth_mode!r}")
        if self.regression_pixels not in ("labels", "all"):
            raise ConfigError(f"regression_pixels must be 'labels' or 'all', got {self.regression_pixels!r}")
        for name in ("peak_min_distance", "max_detections"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < (0 if name[0] == "p" else 1):
                raise ConfigError(
                    f"{name} must be a {'non-negative' if name[0] == 'p' else 'positive'} int, got {value!r}"
                )
        if isinstance(self.peak_threshold, str) and self.peak_threshold.lower() == "none":  # TOML has no null
            object.__setattr__(self, "peak_threshold", None)
        for name in ("quality_floor", "center_offset", "peak_threshold"):
            value = getattr(self, name)
            if value is None and name == "peak_threshold":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{name} must be a finite number, got {value!r}")

    @property
    def channels(self) -> int:
        """Output maps of a model with this spec: 5, or 4 without the depth-offset map."""
        return 5 if self.depth_mode == "offset" else 4


# ----------------------------------------------------------------------------- targets
def draw_dense_targets(
    grasps: torch.Tensor,
    depth: torch.Tensor,
    *,
    scale: float,
    spec: DenseSpec,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rasterise one image's labels into dense target maps.

    Parameters
    ----------
    grasps : (N, 7) float tensor
        ``(u, v, d, w, h, θ, score)`` in the image's pixels.
    depth : (H, W) or (1, H, W) float tensor
        The filled input depth, metres (for the depth-offset map).
    scale : float
        Image pixels per original pixel (:attr:`model_zoo.api.ViewMeta.scale`).
    spec : DenseSpec

    Returns
    -------
    maps : (5, H, W) float32
        :data:`DENSE_MAPS`; 0 outside every label.
    covered : (H, W) bool
        Pixels inside some label's compact rectangle (each label covers at least the pixel
        nearest its centre).
    """
    if grasps.ndim != 2 or grasps.shape[1] != 7:
        raise GraspArrayError(f"grasps must have shape (N, 7), got {tuple(grasps.shape)}")
    d2 = depth[0] if depth.ndim == 3 else depth
    height, width = d2.shape
    device = d2.device
    maps = torch.zeros(len(DENSE_MAPS), height, width, device=device)
    covered = torch.zeros(height, width, dtype=torch.bool, device=device)
    g = grasps.to(device=device, dtype=torch.float32)
    if g.shape[0]:
        u, v = g[:, COL_U], g[:, COL_V]
        inside = (u > -0.5) & (u < width - 0.5) & (v > -0.5) & (v < height - 0.5)
        g = g[inside]
    if g.shape[0] == 0:
        return maps, covered
    score = g[:, COL_SCORE]
    quality = score.clamp(min=spec.quality_floor, max=1.0) if spec.quality == "score" else torch.ones_like(score)
    order = torch.argsort(quality, stable=True)  # rank r = r-th lowest quality: the highest rank wins
    g, quality = g[order], quality[order]
    n = g.shape[0]
    cos_t, sin_t = torch.cos(g[:, COL_THETA]), torch.sin(g[:, COL_THETA])
    half_len = g[:, COL_W] * (spec.length_fraction / 2.0)
    half_jaw = g[:, COL_H] / 2.0
    extent_u = (half_len * cos_t.abs() + half_jaw * sin_t.abs()).ceil()
    extent_v = (half_len * sin_t.abs() + half_jaw * cos_t.abs()).ceil()
    cu, cv = g[:, COL_U].round(), g[:, COL_V].round()
    ku = int(extent_u.max().item()) + 1
    kv = int(extent_v.max().item()) + 1
    off_u = torch.arange(-ku, ku + 1, device=device, dtype=torch.float32)
    off_v = torch.arange(-kv, kv + 1, device=device, dtype=torch.float32)
    cells = off_u.numel() * off_v.numel()
    rank_map = torch.full((height * width,), -1, dtype=torch.long, device=device)
    chunk = max(1, _MAX_CELLS // cells)
    for start in range(0, n, chunk):
        sl = slice(start, min(n, start + chunk))
        pu = cu[sl, None, None] + off_u[None, None, :]  # (n, 1, ku)
        pv = cv[sl, None, None] + off_v[None, :, None]  # (n, kv, 1)
        du, dv = pu - g[sl, 0, None, None], pv - g[sl, 1, None, None]
        along = du * cos_t[sl, None, None] + dv * sin_t[sl, None, None]
        across = -du * sin_t[sl, None, None] + dv * cos_t[sl, None, None]
        hit = (along.abs() <= half_len[sl, None, None]) & (across.abs() <= half_jaw[sl, None, None])
        hit = hit | ((off_u[None, None, :] == 0) & (off_v[None, :, None] == 0))
        hit = hit & (pu >= 0) & (pu < width) & (pv >= 0) & (pv < height)
        flat = (pv * width + pu).long().expand_as(hit)[hit]
        ranks = torch.arange(start, sl.stop, device=device)[:, None, None].expand_as(hit)[hit]
        rank_map.scatter_reduce_(0, flat, ranks, reduce="amax")
    pix = torch.nonzero(rank_map >= 0).squeeze(1)
    owner = rank_map[pix]
    best = g[owner]
    maps_flat = maps.view(len(DENSE_MAPS), -1)
    maps_flat[0, pix] = quality[owner]
    maps_flat[1, pix] = torch.cos(2.0 * best[:, COL_THETA])
    maps_flat[2, pix] = torch.sin(2.0 * best[:, COL_THETA])
    maps_flat[3, pix] = (best[:, COL_W] / (spec.width_scale * float(scale))).clamp(0.0, 1.0)
    maps_flat[4, pix] = (best[:, COL_D] - d2.reshape(-1)[pix].float()) / spec.offset_scale
    covered.view(-1)[pix] = True
    return maps, covered


def dense_losses(
    pred: torch.Tensor,
    targets: torch.Tensor,
    covered: torch.Tensor,
    *,
    kind: Literal["mse", "smooth_l1"] = "mse",
    regression_pixels: Literal["labels", "all"] = "labels",
) -> dict[str, torch.Tensor]:
    """The dense models' losses, the total under ``"loss"``.

    Q is trained over every pixel (GG-CNN, GR-ConvNet); the depth offset only inside labels; cos,
    sin and width inside labels (``regression_pixels="labels"``) or over every pixel (``"all"``, the
    originals' loss; see :class:`DenseSpec`). A batch without labels gives the masked maps a zero
    loss that keeps the graph.

    Parameters
    ----------
    pred : (B, C, H, W) with C = 4 or 5 (:data:`DENSE_MAPS` order)
    targets : (B, 5, H, W)
    covered : (B, H, W) bool
    kind : {"mse", "smooth_l1"}
    regression_pixels : {"labels", "all"}
    """
    loss_fn = F.mse_loss if kind == "mse" else F.smooth_l1_loss
    any_label = bool(covered.any())

    def masked(i: int) -> torch.Tensor:
        if any_label:
            return loss_fn(pred[:, i][covered], targets[:, i][covered])
        return pred[:, i].sum() * 0.0  # keeps the graph, no signal

    out = {}
    for i, name in enumerate(DENSE_MAPS[:4]):
        if name == "quality" or regression_pixels == "all":
            out[f"loss_{name}"] = loss_fn(pred[:, i], targets[:, i])
        else:
            out[f"loss_{name}"] = masked(i)
    if pred.shape[1] == 5:
        out["loss_depth_offset"] = masked(4)
    out["loss"] = torch.stack(list(out.values())).sum()
    return out


# ----------------------------------------------------------------------------- decoding
def gaussian_blur(x: torch.Tensor, sigma: float, *, truncate: float = 4.0) -> torch.Tensor:
    """Gaussian smoothing of ``(B, C, H, W)`` maps, edges extended by replication (scipy/skimage
    ``mode="nearest"``), kernel radius ``round(truncate · σ)``."""
    if sigma <= 0:
        return x
    radius = max(1, int(truncate * sigma + 0.5))
    t = torch.arange(-radius, radius + 1, dtype=x.dtype, device=x.device)
    kernel = torch.exp(-0.5 * (t / sigma) ** 2)
    kernel = kernel / kernel.sum()
    channels = x.shape[1]
    kh = kernel.view(1, 1, 1, -1).expand(channels, 1, 1, -1)
    kv = kernel.view(1, 1, -1, 1).expand(channels, 1, -1, 1)
    y = F.conv2d(F.pad(x, (radius, radius, 0, 0), mode="replicate"), kh, groups=channels)
    return F.conv2d(F.pad(y, (0, 0, radius, radius), mode="replicate"), kv, groups=channels)


def smooth_maps(maps: torch.Tensor) -> torch.Tensor:
    """GG-CNN's post-processing blur of raw ``(B, C, H, W)`` outputs: σ = 2 px on Q, cos 2θ and sin 2θ,
    σ = 1 px on width (and depth offset)."""
    return torch.cat([gaussian_blur(maps[:, :3], 2.0), gaussian_blur(maps[:, 3:], 1.0)], dim=1)


def find_peaks(
    quality: torch.Tensor,
    *,
    min_distance: int,
    threshold: float | None,
    num_peaks: int,
    exclude_border: bool = True,
) -> torch.Tensor:
    """Local maxima of a quality map, as ``skimage.feature.peak_local_max`` finds them.

    A pixel is a candidate when it equals the maximum of its ``(2·min_distance + 1)²`` window and
    exceeds ``threshold`` (``None``: any value); with ``exclude_border`` the pixels closer than
    ``min_distance`` to an edge are not. Candidates are taken in descending value (ties in raster
    order), and one closer than or at ``min_distance`` (Chebyshev) to an already taken peak is
    dropped, which thins plateaus as skimage's ``_ensure_spacing`` does. At most ``num_peaks`` are returned.

    Parameters
    ----------
    quality : (H, W) float tensor
    min_distance : int
        Pixels.
    threshold : float or None
    num_peaks : int

    Returns
    -------
    (K, 2) int64
        ``(row, col)`` of each peak, by descending value.
    """
    if quality.ndim != 2:
        raise GraspArrayError(f"find_peaks wants an (H, W) map, got {tuple(quality.shape)}")
    md = int(min_distance)
    q = quality.float()
    if md > 0:
        pooled = F.max_pool2d(q[None, None], kernel_size=2 * md + 1, stride=1, padding=md)[0, 0]
    else:
        pooled = q
    candidate = q == pooled
    if threshold is not None:
        candidate &= q > threshold
    if exclude_border and md > 0:
        candidate[:md] = False
        candidate[-md:] = False
        candidate[:, :md] = False
        candidate[:, -md:] = False
    idx = torch.nonzero(candidate)  # raster order
    if idx.shape[0] == 0 or num_peaks <= 0:
        return idx[:0]
    values = q[idx[:, 0], idx[:, 1]]
    order = torch.argsort(-values, stable=True)
    idx = idx[order]
    if md > 0 and idx.shape[0] > 1:
        idx = _thin(idx.cpu(), md, num_peaks).to(quality.device)
    return idx[:num_peaks]


def _thin(idx: torch.Tensor, md: int, num_peaks: int, block: int = 1024) -> torch.Tensor:
    """Greedy spacing of candidates sorted by value: keep one unless it lies within ``md``
    (Chebyshev) of a kept one. Blocks of candidates are checked against the kept peaks at once, so
    a large plateau costs neither a K×K matrix nor a pass per pixel against everything."""
    kept = idx[:0]
    for start in range(0, idx.shape[0], block):
        cand = idx[start : start + block]
        if kept.shape[0]:
            near = (cand[:, None, :] - kept[None, :, :]).abs().amax(-1) <= md
            cand = cand[~near.any(1)]
        if cand.shape[0] == 0:
            continue
        conflict = ((cand[:, None, :] - cand[None, :, :]).abs().amax(-1) <= md).numpy()
        suppressed = np.zeros(cand.shape[0], dtype=bool)
        accepted: list[int] = []
        for i in range(cand.shape[0]):
            if suppressed[i]:
                continue
            accepted.append(i)
            if kept.shape[0] + len(accepted) == num_peaks:
                break
            suppressed |= conflict[i]
        kept = torch.cat([kept, cand[torch.tensor(accepted, dtype=torch.long)]])
        if kept.shape[0] >= num_peaks:
            break
    return kept


def decode_peaks(
    maps: torch.Tensor,
    depth: torch.Tensor,
    peaks: torch.Tensor,
    meta: ViewMeta,
    *,
    spec: DenseSpec,
    gripper: GripperSpec | None = None,
) -> torch.Tensor:
    """Grasps at the peaks of smoothed maps.

    Parameters
    ----------
    maps : (C, H, W) smoothed outputs (:data:`DENSE_MAPS` order; C = 4 in ``"center"`` mode)
    depth : (H, W) or (1, H, W) the filled input depth, metres
    peaks : (K, 2) int64 ``(row, col)``
    meta : ViewMeta (its ``scale`` and ``fx`` turn the width map and the finger height into pixels)
    spec : DenseSpec
    gripper : GripperSpec, optional

    Returns
    -------
    (K', 7) float32
        ``(u, v, d, w, h, θ, score)`` in batch pixels, by descending score (grasps whose depth is
        not positive are dropped).
    """
    spec_gripper = gripper if gripper is not None else GripperSpec()
    d2 = depth[0] if depth.ndim == 3 else depth
    rows, cols = peaks[:, 0], peaks[:, 1]
    at = maps[:, rows, cols]  # (C, K)
    centre_depth = d2[rows, cols].float()
    if spec.depth_mode == "offset":
        d = centre_depth + at[4] * spec.offset_scale
    else:
        d = centre_depth + spec.center_offset
    theta = 0.5 * torch.atan2(at[2], at[1])
    theta = torch.remainder(theta + math.pi / 2, math.pi) - math.pi / 2
    w = at[3].clamp(min=0.0) * spec.width_scale * float(meta.scale)
    fx = float(meta.intrinsics.fx)
    h = spec_gripper.finger_height * fx * float(meta.scale) / d.clamp(min=1e-6)
    out = torch.stack([cols.float(), rows.float(), d, w, h, theta, at[0]], dim=1)
    return out[d > 0]


# ----------------------------------------------------------------------------- the model base
class DenseGraspNet(nn.Module):
    """A fully-convolutional grasp generator: ``net(x)`` maps ``(B, C_in, H, W)`` to ``(B, C_out, H, W)``
    for ``H, W`` multiples of :attr:`stride`; this class does the rest of the zoo protocol
    (:class:`model_zoo.api.GraspModel`): inputs from the batch, padding, targets, losses, decoding.

    Inputs (``input``): ``"d"`` — the filled depth minus its per-image mean, clipped to ±1 m
    (robotic-grasping's ``DepthImage.normalise``); ``"rgb"`` — the ImageNet-normalised RGB;
    ``"rgbd"`` — both (4 channels).
    """

    name = "dense"
    stride = 4
    loss_kind: Literal["mse", "smooth_l1"] = "mse"

    def __init__(self, net: nn.Module, *, input: str, spec: DenseSpec, gripper: GripperSpec | None = None) -> None:
        super().__init__()
        if input not in ("d", "rgb", "rgbd"):
            raise ConfigError(f"input must be 'd', 'rgb' or 'rgbd', got {input!r}")
        self.net = net
        self.input = input
        self.spec = spec
        self.gripper = gripper if gripper is not None else GripperSpec()

    @staticmethod
    def input_channels(input: str) -> int:
        return {"d": 1, "rgb": 3, "rgbd": 4}[input]

    def inputs(self, batch: Batch) -> torch.Tensor:
        """The network input of a batch, ``(B, C_in, H, W)``."""
        parts = []
        if "rgb" in self.input:
            parts.append(batch.rgb)
        if "d" in self.input:
            depth = batch.depth
            parts.append((depth - depth.mean(dim=(2, 3), keepdim=True)).clamp(-1.0, 1.0))
        return torch.cat(parts, dim=1)

    def maps(self, batch: Batch) -> torch.Tensor:
        """Raw output maps ``(B, C_out, H, W)`` at the batch's size (padded to the stride inside)."""
        x = self.inputs(batch)
        height, width = x.shape[-2:]
        ph, pw = (-height) % self.stride, (-width) % self.stride
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph), mode="replicate")
        return self.net(x)[..., :height, :width]

    def targets(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """Dense targets ``(B, 5, H, W)`` and label coverage ``(B, H, W)`` of a batch."""
        pairs = [
            draw_dense_targets(g, batch.depth[i], scale=m.scale, spec=self.spec)
            for i, (g, m) in enumerate(zip(batch.grasps, batch.meta, strict=True))
        ]
        return torch.stack([p[0] for p in pairs]), torch.stack([p[1] for p in pairs])

    def forward(self, batch: Batch) -> dict[str, torch.Tensor]:
        pred = self.maps(batch)
        targets, covered = self.targets(batch)
        return dense_losses(pred, targets, covered, kind=self.loss_kind, regression_pixels=self.spec.regression_pixels)

    @torch.no_grad()
    def predict(self, batch: Batch) -> list[torch.Tensor]:
        maps = smooth_maps(self.maps(batch))
        out = []
        for i, meta in enumerate(batch.meta):
            peaks = find_peaks(
                maps[i, 0],
                min_distance=self.spec.peak_min_distance,
                threshold=self.spec.peak_threshold,
                num_peaks=self.spec.max_detections,
            )
            out.append(decode_peaks(maps[i], batch.depth[i], peaks, meta, spec=self.spec, gripper=self.gripper))
        return out
