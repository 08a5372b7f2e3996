"""The depth-sensor noise model of the synthetic renderer (:class:`SensorNoise`).

The steps, their order and the presets are documented in :mod:`graspnet_planar.synth.render`'s
module docstring ("Sensor noise model"); this module holds the parameters and their application to
a clean ray-cast view. Every random draw comes from the caller's generator, always over the whole
image and in the same order, so the same inputs and generator state give the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.errors import ConfigError

if TYPE_CHECKING:
    from graspnet_planar.synth.render import _Scene

__all__ = ["SensorNoise"]

_NO_RETURN_DEPTH = 1e3  # metres; stands in for "no hit" in neighbourhood depth ranges


@dataclass(frozen=True)
class SensorNoise:
    """Parameters of the depth-sensor noise model (see the module docstring for the steps).

    Every length is in metres. The presets are plausible, uncalibrated choices.

    Attributes
    ----------
    axial_sigma_constant, axial_sigma_linear, axial_sigma_quadratic : float
        ``σ(z) = a0 + a1·z + a2·z²`` of the axial (depth) noise; m, m/m, m/m².
    axial_noise_correlation_px : float
        Gaussian correlation length of the axial noise, pixels (0 = independent pixels).
    lateral_sigma_px : float
        Standard deviation of the per-pixel ray jitter, pixels.
    edge_jump_threshold : float
        Depth range over a 3×3 neighbourhood above which a pixel is on a discontinuity, m.
    edge_band_px : int
        Half-width of the band around discontinuities where edge effects happen, pixels (0 = none).
    edge_hole_probability : float
        Probability that a band pixel has no reading.
    flying_pixel_probability : float
        Probability that a band pixel (not a hole) takes a depth mixed between its neighbours'.
    stereo_baseline : float
        Offset of the second imager along camera +x, m (0 = no stereo occlusion).
    grazing_cosine_threshold : float
        No reading where ``|normal · unit ray|`` is below this.
    dropout_probability : float
        Probability that any pixel has no reading.
    min_range, max_range : float
        Depths outside ``[min_range, max_range]`` have no reading, m.
    rgb_noise_std : float
        Gaussian noise added to the colour image, 8-bit levels.
    name : str
        Label of the preset, not used in computations.
    """

    axial_sigma_constant: float
    axial_sigma_linear: float
    axial_sigma_quadratic: float
    axial_noise_correlation_px: float = 0.0
    lateral_sigma_px: float = 0.0
    edge_jump_threshold: float = 0.01
    edge_band_px: int = 1
    edge_hole_probability: float = 0.0
    flying_pixel_probability: float = 0.0
    stereo_baseline: float = 0.0
    grazing_cosine_threshold: float = 0.0
    dropout_probability: float = 0.0
    min_range: float = 0.0
    max_range: float = np.inf
    rgb_noise_std: float = 0.0
    name: str = "custom"

    def __post_init__(self) -> None:
        nonnegative = (
            "axial_sigma_constant",
            "axial_sigma_linear",
            "axial_sigma_quadratic",
            "axial_noise_correlation_px",
            "lateral_sigma_px",
            "edge_jump_threshold",
            "stereo_baseline",
            "min_range",
            "rgb_noise_std",
        )
        for key in nonnegative:
            value = float(getattr(self, key))
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"SensorNoise.{key} must be finite and >= 0, got {value!r}")
        for key in (
            "edge_hole_probability",
            "flying_pixel_probability",
            "dropout_probability",
            "grazing_cosine_threshold",
        ):
            value = float(getattr(self, key))
            if not 0 <= value <= 1:
                raise ConfigError(f"SensorNoise.{key} must be in [0, 1], got {value!r}")
        if self.edge_hole_probability + self.flying_pixel_probability > 1:
            raise ConfigError("SensorNoise: edge_hole_probability + flying_pixel_probability must be <= 1")
        if int(self.edge_band_px) != self.edge_band_px or self.edge_band_px < 0:
            raise ConfigError(f"SensorNoise.edge_band_px must be an integer >= 0, got {self.edge_band_px!r}")
        if not float(self.max_range) > float(self.min_range):
            raise ConfigError(f"SensorNoise: max_range ({self.max_range}) must exceed min_range ({self.min_range})")

    @classmethod
    def realsense(cls) -> SensorNoise:
        """Active-stereo camera (GraspNet's RealSense D435): σ ∝ z², stereo shadows, ragged edges."""
        return cls(
            axial_sigma_constant=0.3e-3,
            axial_sigma_linear=0.0,
            axial_sigma_quadratic=2.5e-3,
            axial_noise_correlation_px=1.0,
            lateral_sigma_px=0.3,
            edge_jump_threshold=0.01,
            edge_band_px=2,
            edge_hole_probability=0.7,
            flying_pixel_probability=0.0,
            stereo_baseline=0.05,
            grazing_cosine_threshold=0.2,
            dropout_probability=0.003,
            min_range=0.2,
            max_range=6.0,
            rgb_noise_std=2.0,
            name="realsense",
        )

    @classmethod
    def kinect(cls) -> SensorNoise:
        """Time-of-flight camera (GraspNet's Azure Kinect): small, slowly growing σ, flying pixels."""
        return cls(
            axial_sigma_constant=0.8e-3,
            axial_sigma_linear=0.7e-3,
            axial_sigma_quadratic=0.0,
            axial_noise_correlation_px=0.0,
            lateral_sigma_px=0.2,
            edge_jump_threshold=0.01,
            edge_band_px=1,
            edge_hole_probability=0.25,
            flying_pixel_probability=0.5,
            stereo_baseline=0.0,
            grazing_cosine_threshold=0.1,
            dropout_probability=0.001,
            min_range=0.25,
            max_range=3.0,
            rgb_noise_std=1.5,
            name="kinect",
        )

    @classmethod
    def preset(cls, camera: str) -> SensorNoise:
        """The preset of ``"realsense"`` or ``"kinect"`` (the names of :meth:`CameraIntrinsics.preset`)."""
        presets = {"realsense": cls.realsense, "kinect": cls.kinect}
        try:
            return presets[camera]()
        except KeyError:
            raise ConfigError(f"unknown camera {camera!r}; expected one of {sorted(presets)}") from None

    def axial_sigma(self, depth: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Standard deviation of the axial noise at camera-frame depth ``depth``.

        Parameters
        ----------
        depth : (...) float
            Camera-frame z, metres.

        Returns
        -------
        (...) float64
            σ(z), metres.
        """
        z = np.asarray(depth, dtype=np.float64)
        return self.axial_sigma_constant + self.axial_sigma_linear * z + self.axial_sigma_quadratic * z * z


def _separable_gaussian_unit_noise(white: npt.NDArray[Any], sigma_px: float) -> npt.NDArray[Any]:
    """Blur unit white noise by a Gaussian of ``sigma_px`` pixels and rescale to unit variance."""
    from scipy.ndimage import correlate1d

    radius = max(1, int(np.ceil(3.0 * sigma_px)))
    offsets = np.arange(-radius, radius + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (offsets / sigma_px) ** 2)
    kernel /= kernel.sum()
    blurred = correlate1d(correlate1d(white, kernel, axis=0, mode="reflect"), kernel, axis=1, mode="reflect")
    # the 2-D kernel is the outer product, so its squared norm is (Σ k²)² and the std is Σ k²
    return blurred / float(np.sum(kernel * kernel))


def _row_norms(vectors: npt.NDArray[Any]) -> npt.NDArray[Any]:
    """Euclidean norms of the rows of an (n, 3) array (faster than ``np.linalg.norm(axis=1)``)."""
    return np.sqrt(np.einsum("ij,ij->i", vectors, vectors))


def _quantise(z: npt.NDArray[Any], valid: npt.NDArray[np.bool_], depth_scale: float) -> npt.NDArray[np.uint16]:
    units = np.zeros(z.shape, dtype=np.float64)
    np.multiply(z, depth_scale, out=units, where=valid)
    units = np.rint(units)
    ok = valid & (units >= 1) & (units <= np.iinfo(np.uint16).max)
    return np.where(ok, units, 0).astype(np.uint16)


def _stereo_occluded(depth: npt.NDArray[Any], focal_baseline: float) -> npt.NDArray[np.bool_]:
    """Pixels that a second imager at ``(b, 0, 0)`` cannot see, by disparity ordering along rows.

    A surface point seen at column ``u`` with depth ``z`` appears in the second (rectified) image at
    ``u₂ = u − fx·b/z``. It is hidden there when a point further right in the same row lands at or
    left of it (``min over u' > u of u₂(u') < u₂(u) − 0.25``): that point is nearer and covers it.
    This is the image-space form of the shadow-ray test (exact for occluders the first camera
    sees; surfaces it does not see cannot occlude here).

    Parameters
    ----------
    depth : (H, W) float
        Camera-frame z, metres; ``inf`` where nothing is hit (never occludes).
    focal_baseline : float
        ``fx · b``, pixel·metres.

    Returns
    -------
    (H, W) bool
    """
    width = depth.shape[1]
    with np.errstate(divide="ignore"):
        disparity = np.where(np.isfinite(depth) & (depth > 0), focal_baseline / depth, 0.0)
    column = np.arange(width, dtype=np.float64)
    second = column - disparity  # u₂ per pixel
    # suffix minimum over columns strictly to the right
    right_min = np.minimum.accumulate(second[:, ::-1], axis=1)[:, ::-1]
    right_min = np.concatenate([right_min[:, 1:], np.full((depth.shape[0], 1), np.inf)], axis=1)
    return right_min < second - 0.25


def _apply_noise(
    scene: _Scene,
    primary: dict[str, Any],
    directions: npt.NDArray[np.float32],
    camera: CameraIntrinsics,
    noise: SensorNoise,
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.uint16], npt.NDArray[np.float32]]:
    """Noisy uint16 depth (H, W) and additive RGB noise (H·W, 3), drawing from ``rng`` in a fixed order."""
    from scipy.ndimage import maximum_filter, minimum_filter

    height, width = int(camera.height), int(camera.width)
    shape = (height, width)

    # 1. lateral noise: every pixel reports the ray of a pixel displaced by a rounded Gaussian offset
    if noise.lateral_sigma_px > 0:
        jitter = noise.lateral_sigma_px * rng.standard_normal((2, height, width), dtype=np.float32)
        rows = np.clip(np.rint(np.arange(height, dtype=np.float32)[:, None] + jitter[1]), 0, height - 1)
        cols = np.clip(np.rint(np.arange(width, dtype=np.float32)[None, :] + jitter[0]), 0, width - 1)
        source = (rows.astype(np.int64) * width + cols.astype(np.int64)).reshape(-1)
        hit = primary["hit"][source]
        z = primary["z"][source].reshape(shape)
        face = primary["face"][source]
        directions = directions[source]
    else:
        hit = primary["hit"]
        z = primary["z"].reshape(shape)
        face = primary["face"]
    axial_white = rng.standard_normal(shape, dtype=np.float32)
    edge_draw = rng.random(shape, dtype=np.float32)
    mix_draw = rng.random(shape, dtype=np.float32)
    dropout_draw = rng.random(shape, dtype=np.float32)
    rgb_noise = np.float32(noise.rgb_noise_std) * rng.standard_normal((height * width, 3), dtype=np.float32)

    valid = hit.reshape(shape).copy()
    geometric_depth = np.where(valid, z, np.inf)  # the displaced, noise-free depth

    # 2. the discontinuity band: holes and flying pixels
    if noise.edge_band_px > 0:
        filled = np.where(valid, z, np.float32(_NO_RETURN_DEPTH))
        jump = maximum_filter(filled, size=3, mode="nearest") - minimum_filter(filled, size=3, mode="nearest")
        band = jump > noise.edge_jump_threshold
        if noise.edge_band_px > 1:
            band = maximum_filter(band, size=2 * noise.edge_band_px - 1, mode="constant", cval=False)
        band &= valid
        holes = band & (edge_draw < noise.edge_hole_probability)
        flying = band & ~holes & (edge_draw < noise.edge_hole_probability + noise.flying_pixel_probability)
        if np.any(flying):
            window = 2 * noise.edge_band_px + 1
            z_max = maximum_filter(filled, size=window, mode="nearest")
            z_min = minimum_filter(filled, size=window, mode="nearest")
            no_return = flying & (z_max >= _NO_RETURN_DEPTH)
            mixed = flying & ~no_return
            z = np.where(mixed, z_min + mix_draw * (z_max - z_min), z)
            holes |= no_return
        valid &= ~holes

    # 3. axial noise
    if noise.axial_noise_correlation_px > 0:
        unit = _separable_gaussian_unit_noise(axial_white, noise.axial_noise_correlation_px)
    else:
        unit = axial_white
    finite = np.isfinite(z)
    z_finite = np.where(finite, z, np.float32(0.0))
    sigma = (
        np.float32(noise.axial_sigma_constant)
        + np.float32(noise.axial_sigma_linear) * z_finite
        + np.float32(noise.axial_sigma_quadratic) * z_finite * z_finite
    )
    z = np.where(finite, z + sigma * unit, z)

    # 4. holes: stereo occlusion, grazing angles, range, dropout
    if noise.stereo_baseline > 0:
        valid &= ~_stereo_occluded(geometric_depth, camera.fx * noise.stereo_baseline)
    if noise.grazing_cosine_threshold > 0:
        flat_valid = valid.reshape(-1)
        index = np.flatnonzero(flat_valid)
        d = directions[index]
        cosine = np.abs(np.einsum("ij,ij->i", scene.face_normals[face[index]], d)) / _row_norms(d)
        flat_valid[index[cosine < noise.grazing_cosine_threshold]] = False
        valid = flat_valid.reshape(shape)
    with np.errstate(invalid="ignore"):
        valid &= (z >= noise.min_range) & (z <= noise.max_range)
    valid &= dropout_draw >= noise.dropout_probability

    # 5. quantisation
    return _quantise(z, valid, camera.depth_scale), rgb_noise
