"""Image and label transforms of the model zoo's data pipeline: depth filtering, resizing, normalisation
and the training augmentation (random horizontal flip and rotation), applied to images and grasp
labels alike.

Everything here works on ``torch`` tensors on any device; images are ``(C, H, W)`` float32, depth
images ``(H, W)`` or ``(1, H, W)`` float32 metres with 0 (or a non-finite value) meaning "no reading",
and grasp labels ``(N, 7)`` float32 rows of :data:`model_zoo.api.GRASP_COLUMNS`
``(u, v, d, w, h, θ, score)`` in the image's pixels.

Coordinates follow ``docs/conventions.md``: ``u`` right, ``v`` down, the origin at the centre of the
top-left pixel. So the last column of a ``W``-wide image is ``u = W − 1``, a resize by ``scale`` maps
``u`` to ``scale · u`` exactly (the convention of :class:`model_zoo.api.ViewMeta`), a horizontal flip
maps ``u`` to ``W − 1 − u``, and a rotation turns about the image centre ``((W − 1)/2, (H − 1)/2)``.

Rotation angles, like grasp angles, are measured from +u toward +v (clockwise on the screen, since
``v`` points down): rotating an image by ``α`` moves the content at ``p`` to
``c + R(α)(p − c)`` with ``R(α) = [[cos α, −sin α], [sin α, cos α]]`` and turns every grasp angle
``θ`` into ``θ + α`` (folded into ``[−π/2, π/2)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from graspnet_planar.errors import ConfigError, GraspArrayError, SourceDataError
from model_zoo.api import COL_THETA, COL_U, COL_V, IMAGENET_MEAN, IMAGENET_STD

__all__ = [
    "AugmentParams",
    "Augmentation",
    "DepthFilter",
    "apply_augmentation",
    "augment_filled_depth",
    "bilateral_filter",
    "canonical_angle",
    "denormalize_rgb",
    "fill_depth_holes",
    "flip_grasps",
    "hflip_image",
    "normalize_depth",
    "normalize_rgb",
    "resample_axis_weights",
    "resize_depth",
    "resize_image",
    "resized_shape",
    "rotate_depth",
    "rotate_grasps",
    "rotate_image",
]



# ----------------------------------------------------------------------------- helpers
def canonical_angle(theta: torch.Tensor) -> torch.Tensor:
    """Fold grasp angles into ``[−π/2, π/2)`` (a parallel jaw is symmetric under ``θ + π``); the
    torch twin of :func:`graspnet_planar.grasps.canonical_angle`."""
    return torch.remainder(theta + math.pi / 2, math.pi) - math.pi / 2


def _check_grasps(grasps: torch.Tensor) -> None:
    if grasps.ndim != 2 or grasps.shape[1] != 7:
        raise GraspArrayError(
            f"grasp labels must have shape (N, 7) (u, v, d, w, h, theta, score), got {tuple(grasps.shape)}"
        )


def _as_depth_2d(depth: torch.Tensor) -> tuple[torch.Tensor, bool]:
    if depth.ndim == 3 and depth.shape[0] == 1:
        return depth[0], True
    if depth.ndim != 2:
        raise GraspArrayError(f"a depth image must have shape (H, W) or (1, H, W), got {tuple(depth.shape)}")
    return depth, False


def _valid(depth: torch.Tensor) -> torch.Tensor:
    return torch.isfinite(depth) & (depth > 0)


# ----------------------------------------------------------------------------- normalisation
def normalize_rgb(rgb: torch.Tensor | np.ndarray) -> torch.Tensor:
    """An 8-bit RGB image as the backbones want it: ``(x / 255 − mean) / std`` with the ImageNet
    statistics of :data:`model_zoo.api.IMAGENET_MEAN` / ``IMAGENET_STD``.

    Parameters
    ----------
    rgb : (H, W, 3) uint8 array, or (3, H, W) float tensor with values in [0, 255]

    Returns
    -------
    (3, H, W) float32 tensor
    """
    if isinstance(rgb, np.ndarray):
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise GraspArrayError(f"an RGB array must have shape (H, W, 3), got {rgb.shape}")
        x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float()
    else:
        if rgb.ndim != 3 or rgb.shape[0] != 3:
            raise GraspArrayError(f"an RGB tensor must have shape (3, H, W), got {tuple(rgb.shape)}")
        x = rgb.float()
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32, device=x.device).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32, device=x.device).view(3, 1, 1)
    return (x / 255.0 - mean) / std


def denormalize_rgb(rgb: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`normalize_rgb`: ``(…, 3, H, W)`` normalised → float values in [0, 255]."""
    mean = torch.tensor(IMAGENET_MEAN, dtype=rgb.dtype, device=rgb.device).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=rgb.dtype, device=rgb.device).view(3, 1, 1)
    return (rgb * std + mean) * 255.0


def normalize_depth(depth: torch.Tensor, mean: float, std: float) -> torch.Tensor:
    """``(depth − mean) / std`` (metres in, unitless out); each model chooses its own statistics."""
    if not (math.isfinite(std) and std > 0):
        raise ConfigError(f"depth normalisation std must be positive, got {std!r}")
    return (depth - mean) / std


# ----------------------------------------------------------------------------- depth filters
def fill_depth_holes(
    depth: torch.Tensor,
    *,
    method: Literal["nearest", "farthest"] = "nearest",
    max_iterations: int = 64,
) -> torch.Tensor:
    """Fill the pixels without a depth reading (0 or non-finite).

    ``"nearest"`` gives each hole the depth of the nearest valid pixel (Euclidean distance, exact,
    one pass: ``scipy.ndimage.distance_transform_edt``). ``"farthest"`` grows the valid region one
    pixel ring at a time, each hole pixel taking the *largest* depth among its valid 8-neighbours
    (the RealSense SDK's "farthest from around" rule: holes next to an object edge are usually the
    background's shadow), for at most ``max_iterations`` rings; what is left is filled by nearest.

    Parameters
    ----------
    depth : (H, W) or (1, H, W) float tensor
        Metres; 0 or non-finite = no reading.
    method : {"nearest", "farthest"}
    max_iterations : int
        Ring limit of ``"farthest"``.

    Returns
    -------
    float32 tensor of the input's shape and device, every value > 0.

    Raises
    ------
    SourceDataError
        If the image has no valid pixel at all.
    """
    d2, had_channel = _as_depth_2d(depth)
    valid = _valid(d2)
    if bool(valid.all()):
        out = d2.float().clone()
        return out[None] if had_channel else out
    if not bool(valid.any()):
        raise SourceDataError("the depth image has no valid reading, its holes cannot be filled")
    out = torch.where(valid, d2.float(), torch.zeros((), dtype=torch.float32, device=d2.device))
    if method == "farthest":
        for _ in range(int(max_iterations)):
            hole = ~valid
            if not bool(hole.any()):
                break
            grown = F.max_pool2d(out[None, None], kernel_size=3, stride=1, padding=1)[0, 0]
            newly = hole & (grown > 0)
            if not bool(newly.any()):
                break
            out = torch.where(newly, grown, out)
            valid = valid | newly
    elif method != "nearest":
        raise ConfigError(f"unknown hole-filling method {method!r}; expected 'nearest' or 'farthest'")
    if not bool(valid.all()):
        from scipy.ndimage import distance_transform_edt

        hole_np = (~valid).cpu().numpy()
        _, (rows, cols) = distance_transform_edt(hole_np, return_indices=True)
        filled = out.cpu().numpy()[rows, cols]
        out = torch.from_numpy(filled.astype(np.float32)).to(d2.device)
    return out[None] if had_channel else out


def bilateral_filter(
    depth: torch.Tensor,
    *,
    sigma_space: float,
    sigma_range: float,
    radius: int | None = None,
) -> torch.Tensor:
    """Edge-preserving smoothing of a (filled) depth image.

    ``out(p) = Σ_q w(p, q) D(q) / Σ_q w(p, q)`` over the ``(2r + 1)²`` window around ``p``, with
    ``w = exp(−|p − q|² / 2σ_s²) · exp(−(D(p) − D(q))² / 2σ_r²)``; the image is extended by
    replicating its border. Vectorised: one pass per window offset over the whole image.

    Parameters
    ----------
    depth : (H, W), (1, H, W) or (B, 1, H, W) float tensor
        Metres, no holes (fill them first).
    sigma_space : float
        Spatial standard deviation, pixels (≤ 0 returns the input unchanged).
    sigma_range : float
        Depth standard deviation, metres, > 0.
    radius : int, optional
        Window half-size, pixels; default ``ceil(2 σ_s)``.

    Returns
    -------
    float32 tensor of the input's shape.
    """
    if not (math.isfinite(sigma_range) and sigma_range > 0):
        raise ConfigError(f"bilateral sigma_range must be a positive depth in metres, got {sigma_range!r}")
    if not math.isfinite(sigma_space):
        raise ConfigError(f"bilateral sigma_space must be finite, got {sigma_space!r}")
    r = math.ceil(2.0 * sigma_space) if radius is None else int(radius)
    shape = depth.shape
    if depth.ndim == 2:
        x = depth[None, None]
    elif depth.ndim == 3 and shape[0] == 1:
        x = depth[None]
    elif depth.ndim == 4 and shape[1] == 1:
        x = depth
    else:
        raise GraspArrayError(f"bilateral_filter wants (H, W), (1, H, W) or (B, 1, H, W), got {tuple(shape)}")
    x = x.float()
    if sigma_space <= 0 or r <= 0:
        return x.reshape(shape).clone()
    height, width = x.shape[-2:]
    padded = F.pad(x, (r, r, r, r), mode="replicate")
    num = torch.zeros_like(x)
    den = torch.zeros_like(x)
    inv_s = -0.5 / sigma_space**2
    inv_r = -0.5 / sigma_range**2
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            spatial = math.exp((dx * dx + dy * dy) * inv_s)
            q = padded[..., r + dy : r + dy + height, r + dx : r + dx + width]
            w = torch.exp((q - x).square_() * inv_r).mul_(spatial)
            num.addcmul_(w, q)
            den.add_(w)
    return (num / den).reshape(shape)


@dataclass(frozen=True)
class DepthFilter:
    """The depth pre-processing of every model input: hole filling, then bilateral smoothing.

    The DGCAN paper applies "the hole-filling filter and bilateral filter" to the depth images
    without giving parameters (its code reads depth maps the authors filtered beforehand); these
    defaults are ours: 1 cm range sigma keeps object edges (several cm) sharp while smoothing the
    sensor's millimetre noise.

    Attributes
    ----------
    fill : {"nearest", "farthest"}
        Hole-filling rule (:func:`fill_depth_holes`).
    sigma_space : float
        Bilateral spatial sigma in pixels of the *original* image; scaled with the image
        (``σ · scale`` at a resized image), so the filter covers the same scene area at any size.
        0 turns the bilateral filter off.
    sigma_range : float
        Bilateral depth sigma, metres.
    """

    fill: Literal["nearest", "farthest"] = "nearest"
    sigma_space: float = 2.0
    sigma_range: float = 0.01

    def __post_init__(self) -> None:
        if self.fill not in ("nearest", "farthest"):
            raise ConfigError(f"DepthFilter.fill must be 'nearest' or 'farthest', got {self.fill!r}")
        if not (math.isfinite(self.sigma_space) and self.sigma_space >= 0):
            raise ConfigError(f"DepthFilter.sigma_space must be ≥ 0 pixels, got {self.sigma_space!r}")
        if not (math.isfinite(self.sigma_range) and self.sigma_range > 0):
            raise ConfigError(f"DepthFilter.sigma_range must be > 0 metres, got {self.sigma_range!r}")

    def __call__(self, depth_raw: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
        """Filled and smoothed depth (metres, > 0) of a raw depth image of the given scale."""
        filled = fill_depth_holes(depth_raw, method=self.fill)
        sigma = self.sigma_space * float(scale)
        if sigma < 0.25:  # a window that would hold only the centre pixel's weight
            return filled
        return bilateral_filter(filled, sigma_space=sigma, sigma_range=self.sigma_range)


# ----------------------------------------------------------------------------- resizing
def resized_shape(height: int, width: int, scale: float) -> tuple[int, int]:
    """``(round(H · scale), round(W · scale))``, at least 1 × 1."""
    if not (math.isfinite(scale) and scale > 0):
        raise ConfigError(f"image scale must be a positive number, got {scale!r}")
    return max(1, round(height * scale)), max(1, round(width * scale))


def resample_axis_weights(n_out: int, n_in: int, scale: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Taps of a linear resampling of one image axis with ``x_out = scale · x_in``.

    Output sample ``j`` sits at input coordinate ``j / scale``; its weights are a triangle (tent)
    kernel of half-width ``max(1, 1 / scale)`` input pixels around it, renormalised over the input
    pixels that exist — plain linear interpolation when enlarging, an anti-aliasing tent when
    shrinking, the identity at ``scale = 1``.

    Returns
    -------
    index : (n_out, K) int64
        Input indices (clamped into range; their weights are 0 where clamped).
    weight : (n_out, K) float32
        Weights summing to 1 per row.
    """
    support = max(1.0, 1.0 / scale)
    taps = 2 * math.ceil(support) + 1
    centre = torch.arange(n_out, dtype=torch.float64) / scale
    start = torch.floor(centre).long() - math.ceil(support)
    index = start[:, None] + torch.arange(taps)[None, :]
    weight = (1.0 - (index.double() - centre[:, None]).abs() / support).clamp_(min=0.0)
    weight = torch.where((index >= 0) & (index < n_in), weight, torch.zeros((), dtype=torch.float64))
    total = weight.sum(1, keepdim=True)
    if bool((total <= 0).any()):  # a sample beyond the last pixel (enlarging): take the edge pixel
        nearest = centre.round().long().clamp(0, n_in - 1)
        empty = (total <= 0).squeeze(1)
        weight[empty] = 0.0
        weight[empty, 0] = 1.0
        index[empty, 0] = nearest[empty]
        total = weight.sum(1, keepdim=True)
    return index.clamp_(0, n_in - 1), (weight / total).float()


def _resample_matrix(n_out: int, n_in: int, scale: float) -> torch.Tensor:
    index, weight = resample_axis_weights(n_out, n_in, scale)
    return torch.zeros(n_out, n_in).scatter_add_(1, index, weight)


def _resize(x: torch.Tensor, scale: float, size: tuple[int, int] | None) -> torch.Tensor:
    height, width = x.shape[-2:]
    out_h, out_w = size if size is not None else resized_shape(height, width, scale)
    if (out_h, out_w) == (height, width) and scale == 1.0:
        return x.float().clone()
    # two dense matrix products (banded matrices; BLAS beats a gather of the taps by ~3x here)
    rows = _resample_matrix(out_h, height, scale).to(x.device)
    cols = _resample_matrix(out_w, width, scale).to(x.device)
    return rows @ (x.float() @ cols.T)


def resize_image(image: torch.Tensor, scale: float, size: tuple[int, int] | None = None) -> torch.Tensor:
    """Resize ``(…, H, W)`` images by ``scale`` (pixel ``u`` → ``scale · u``) with an anti-aliasing tent.

    Parameters
    ----------
    image : (…, H, W) tensor
    scale : float
        Output pixels per input pixel.
    size : (H', W'), optional
        Output size; default :func:`resized_shape`.
    """
    return _resize(image, float(scale), size)


def resize_depth(
    depth: torch.Tensor, scale: float, size: tuple[int, int] | None = None, *, min_support: float = 0.5
) -> torch.Tensor:
    """Resize a raw depth image with holes: a normalised convolution that ignores the holes.

    ``out = resize(D · m) / resize(m)`` with ``m`` the valid-pixel mask; an output pixel less than
    ``min_support`` of whose resampling weight fell on valid readings stays a hole (0).

    Parameters
    ----------
    depth : (…, H, W) float tensor, metres, 0 = no reading
    scale, size : as :func:`resize_image`
    """
    valid = _valid(depth)
    value = torch.where(valid, depth.float(), torch.zeros((), device=depth.device))
    num = _resize(value, float(scale), size)
    den = _resize(valid.float(), float(scale), size)
    return torch.where(den >= min_support, num / den.clamp(min=1e-6), torch.zeros((), device=depth.device))


# ----------------------------------------------------------------------------- flip and rotation
def hflip_image(image: torch.Tensor) -> torch.Tensor:
    """Mirror ``(…, H, W)`` images left–right (column ``u`` ↔ ``W − 1 − u``)."""
    return torch.flip(image, dims=(-1,))


def flip_grasps(grasps: torch.Tensor, width: int) -> torch.Tensor:
    """Grasp labels of a left–right mirrored image ``width`` pixels wide: ``u → W − 1 − u``, ``θ → −θ``."""
    _check_grasps(grasps)
    out = grasps.clone()
    out[:, COL_U] = (width - 1) - grasps[:, COL_U]
    out[:, COL_THETA] = canonical_angle(-grasps[:, COL_THETA])
    return out


def _rotation_grid(height: int, width: int, angle: float, device: torch.device) -> torch.Tensor:
    """Sampling grid of a rotation by ``angle`` about the image centre, for ``grid_sample`` with
    ``align_corners=True`` (normalised −1/+1 = the centres of the first/last pixels)."""
    cu, cv = (width - 1) / 2.0, (height - 1) / 2.0
    v, u = torch.meshgrid(
        torch.arange(height, dtype=torch.float32, device=device),
        torch.arange(width, dtype=torch.float32, device=device),
        indexing="ij",
    )
    c, s = math.cos(angle), math.sin(angle)
    # source = c + R(-angle) (p' - c)
    du, dv = u - cu, v - cv
    su = c * du + s * dv + cu
    sv = -s * du + c * dv + cv
    gx = su * (2.0 / max(width - 1, 1)) - 1.0
    gy = sv * (2.0 / max(height - 1, 1)) - 1.0
    return torch.stack([gx, gy], dim=-1)[None]


def rotate_image(image: torch.Tensor, angle: float) -> torch.Tensor:
    """Rotate ``(C, H, W)`` images by ``angle`` radians (from +u toward +v) about the image centre;
    bilinear, zeros outside the source image."""
    if image.ndim != 3:
        raise GraspArrayError(f"rotate_image wants a (C, H, W) tensor, got {tuple(image.shape)}")
    height, width = image.shape[-2:]
    grid = _rotation_grid(height, width, float(angle), image.device)
    out = F.grid_sample(image[None].float(), grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return out[0]


def rotate_depth(depth: torch.Tensor, angle: float, *, min_support: float = 0.5) -> torch.Tensor:
    """Rotate a raw depth image like :func:`rotate_image`, ignoring holes (a normalised
    convolution, see :func:`resize_depth`); pixels from outside the image are holes (0)."""
    d2, had_channel = _as_depth_2d(depth)
    valid = _valid(d2)
    value = torch.where(valid, d2.float(), torch.zeros((), device=d2.device))
    both = rotate_image(torch.stack([value, valid.float()]), angle)
    out = torch.where(both[1] >= min_support, both[0] / both[1].clamp(min=1e-6), torch.zeros((), device=d2.device))
    return out[None] if had_channel else out


def rotate_grasps(
    grasps: torch.Tensor, angle: float, height: int, width: int, *, drop_outside: bool = True
) -> torch.Tensor:
    """Grasp labels of an image rotated by :func:`rotate_image`: centres turn about the image centre,
    ``θ → θ + angle``; ``d``, ``w``, ``h`` and the score are kept.

    Parameters
    ----------
    grasps : (N, 7) float tensor
    angle : float
        Radians, from +u toward +v.
    height, width : int
        Image size, pixels.
    drop_outside : bool
        Remove grasps whose centre leaves the image (``u ∉ [−0.5, W − 0.5)`` or the same for ``v``).
    """
    _check_grasps(grasps)
    cu, cv = (width - 1) / 2.0, (height - 1) / 2.0
    c, s = math.cos(angle), math.sin(angle)
    du, dv = grasps[:, COL_U] - cu, grasps[:, COL_V] - cv
    out = grasps.clone()
    out[:, COL_U] = c * du - s * dv + cu
    out[:, COL_V] = s * du + c * dv + cv
    out[:, COL_THETA] = canonical_angle(grasps[:, COL_THETA] + angle)
    if drop_outside:
        u, v = out[:, COL_U], out[:, COL_V]
        inside = (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
        out = out[inside]
    return out


# ----------------------------------------------------------------------------- augmentation
@dataclass(frozen=True)
class AugmentParams:
    """One draw of the augmentation: mirror first (if ``flip``), then rotate by ``angle`` radians."""

    flip: bool = False
    angle: float = 0.0


@dataclass(frozen=True)
class Augmentation:
    """Random horizontal flip and rotation, as the DGCAN code trains (``RandomFlip`` p = 0.5, then
    ``RandomRotateGraspNet`` over (−180°, 180°) applied with probability 0.5).

    Attributes
    ----------
    hflip_prob : float
        Probability of a left–right mirror.
    rotate_prob : float
        Probability of a rotation.
    max_rotation_deg : float
        Rotations are uniform in ``[−max, max]`` degrees.
    drop_outside : bool
        Drop the labels whose centre a rotation moves out of the image (DGCAN keeps them; they can
        match no anchor inside the image anyway).
    """

    hflip_prob: float = 0.5
    rotate_prob: float = 0.5
    max_rotation_deg: float = 180.0
    drop_outside: bool = True

    def __post_init__(self) -> None:
        for name in ("hflip_prob", "rotate_prob"):
            p = getattr(self, name)
            if not (isinstance(p, (int, float)) and 0.0 <= p <= 1.0):
                raise ConfigError(f"Augmentation.{name} must be a probability in [0, 1], got {p!r}")
        if not (math.isfinite(self.max_rotation_deg) and 0.0 <= self.max_rotation_deg <= 180.0):
            raise ConfigError(f"Augmentation.max_rotation_deg must be in [0, 180], got {self.max_rotation_deg!r}")

    def sample(self, rng: np.random.Generator) -> AugmentParams:
        """Draw one augmentation (three draws from ``rng``, always, so streams stay aligned)."""
        flip_u, rot_u, angle_u = rng.random(3)
        angle = math.radians(self.max_rotation_deg) * (2.0 * float(angle_u) - 1.0)
        return AugmentParams(flip=bool(flip_u < self.hflip_prob), angle=angle if rot_u < self.rotate_prob else 0.0)


def apply_augmentation(
    params: AugmentParams,
    rgb: torch.Tensor,
    depth_raw: torch.Tensor,
    grasps: torch.Tensor,
    *,
    drop_outside: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Apply one :class:`AugmentParams` to an image, its raw depth and its labels consistently.

    Parameters
    ----------
    rgb : (3, H, W) float tensor (before normalisation: rotated-in corners become black)
    depth_raw : (1, H, W) or (H, W) float tensor, metres, 0 = hole (rotated-in corners become holes)
    grasps : (N, 7) float tensor in the image's pixels

    Returns
    -------
    rgb, depth_raw, grasps
        Transformed; the grasps may be fewer (``drop_outside``).
    """
    height, width = rgb.shape[-2:]
    if tuple(depth_raw.shape[-2:]) != (height, width):
        raise GraspArrayError(f"rgb is {width}x{height} but depth is {depth_raw.shape[-1]}x{depth_raw.shape[-2]}")
    if params.flip:
        rgb, depth_raw, grasps = hflip_image(rgb), hflip_image(depth_raw), flip_grasps(grasps, width)
    if params.angle != 0.0:
        rgb = rotate_image(rgb, params.angle)
        depth_raw = rotate_depth(depth_raw, params.angle)
        grasps = rotate_grasps(grasps, params.angle, height, width, drop_outside=drop_outside)
    return rgb, depth_raw, grasps


def augment_filled_depth(
    params: AugmentParams, depth: torch.Tensor, *, fill: Literal["nearest", "farthest"] = "nearest"
) -> torch.Tensor:
    """Apply one :class:`AugmentParams` to a filled (hole-free) depth image as
    :func:`apply_augmentation` does to the raw one: the corners a rotation brings in are filled
    again by ``fill`` (:func:`fill_depth_holes`), so the result has no hole; not smoothed again.

    This lets the expensive filtering run once per view, before the augmentation (the view cache
    of :class:`model_zoo.data.ShardDataset`).
    """
    if params.flip:
        depth = hflip_image(depth)
    if params.angle != 0.0:
        depth = fill_depth_holes(rotate_depth(depth, params.angle), method=fill)
    return depth
