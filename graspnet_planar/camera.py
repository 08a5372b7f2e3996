"""Pinhole camera intrinsics: the one home of focal lengths, principal points and depth units.

Pixel coordinates follow ``docs/conventions.md``: ``u`` to the right, ``v`` down, the origin at the
centre of the top-left pixel. The camera frame is OpenCV's: x right, y down, z forward, metres.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import CameraError

__all__ = ["CameraIntrinsics"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Intrinsics of a pinhole RGB-D camera.

    Attributes
    ----------
    fx, fy : float
        Focal lengths, pixels.
    cx, cy : float
        Principal point, pixels.
    width, height : int
        Image size, pixels.
    depth_scale : float
        Depth-image units per metre (GraspNet: 1000, i.e. uint16 millimetres).
    name : str
        Free-form label (``"realsense"``, ``"kinect"``, ``"camK"``...), not used in computations.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int = 1280
    height: int = 720
    depth_scale: float = 1000.0
    name: str = "custom"

    PRESETS: ClassVar[dict[str, tuple[float, float, float, float]]] = {
        # graspnetAPI utils.get_camera_intrinsic, used by all of its rect <-> 6-DoF conversions
        "realsense": (927.17, 927.37, 651.32, 349.62),
        "kinect": (631.55, 631.21, 638.43, 366.50),
    }

    def __post_init__(self) -> None:
        for key in ("fx", "fy", "depth_scale"):
            value = float(getattr(self, key))
            if not (np.isfinite(value) and value > 0):
                raise CameraError(f"CameraIntrinsics.{key} must be positive and finite, got {value!r}")
        for key in ("cx", "cy"):
            if not np.isfinite(float(getattr(self, key))):
                raise CameraError(f"CameraIntrinsics.{key} must be finite, got {getattr(self, key)!r}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CameraError(f"image size must be positive, got {self.width}x{self.height}")

    # ---------------------------------------------------------------- constructors
    @classmethod
    def preset(cls, camera: str) -> CameraIntrinsics:
        """The GraspNet-1Billion intrinsics of ``"realsense"`` or ``"kinect"`` (1280×720, mm depth)."""
        try:
            fx, fy, cx, cy = cls.PRESETS[camera]
        except KeyError:
            raise CameraError(f"unknown camera {camera!r}; expected one of {sorted(cls.PRESETS)}") from None
        return cls(fx, fy, cx, cy, 1280, 720, 1000.0, camera)

    @classmethod
    def realsense(cls) -> CameraIntrinsics:
        """GraspNet's Intel RealSense D435 intrinsics."""
        return cls.preset("realsense")

    @classmethod
    def kinect(cls) -> CameraIntrinsics:
        """GraspNet's Azure Kinect intrinsics."""
        return cls.preset("kinect")

    @classmethod
    def from_matrix(
        cls,
        matrix: npt.ArrayLike,
        *,
        width: int = 1280,
        height: int = 720,
        depth_scale: float = 1000.0,
        name: str = "camK",
    ) -> CameraIntrinsics:
        """Intrinsics from a 3×3 matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (skew must be 0)."""
        k = np.asarray(matrix, dtype=np.float64)
        if k.shape != (3, 3):
            raise CameraError(f"intrinsic matrix must be 3x3, got shape {k.shape}")
        if not np.all(np.isfinite(k)):
            raise CameraError("intrinsic matrix holds NaN or infinity")
        if abs(k[0, 1]) > 1e-9 or np.any(np.abs(k[2] - (0.0, 0.0, 1.0)) > 1e-9) or abs(k[1, 0]) > 1e-9:
            raise CameraError(f"intrinsic matrix must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got {k.tolist()}")
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), width, height, depth_scale, name)

    @classmethod
    def from_camk(cls, path: str | os.PathLike[str], **kwargs: object) -> CameraIntrinsics:
        """Intrinsics from a GraspNet ``camK.npy`` file (a 3×3 float array)."""
        try:
            k = np.load(os.fspath(path), allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise CameraError(f"{os.fspath(path)}: cannot read camera matrix: {exc}") from exc
        try:
            return cls.from_matrix(k, **kwargs)  # type: ignore[arg-type]
        except CameraError as exc:
            raise CameraError(f"{os.fspath(path)}: {exc}") from exc

    # ---------------------------------------------------------------- geometry
    @property
    def matrix(self) -> npt.NDArray[np.float64]:
        """The 3×3 intrinsic matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Project camera-frame points to pixels.

        Parameters
        ----------
        points : (n, 3) float
            Points in the camera frame, metres, with z > 0.

        Returns
        -------
        (n, 2) float64
            ``(u, v)`` pixel coordinates.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        z = p[:, 2]
        return np.stack([p[:, 0] * self.fx / z + self.cx, p[:, 1] * self.fy / z + self.cy], axis=1)

    def back_project(self, uv: npt.ArrayLike, depth: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Back-project pixels at given camera-frame depths.

        Parameters
        ----------
        uv : (n, 2) float
            Pixel coordinates.
        depth : (n,) float
            Camera-frame z of each point, metres.

        Returns
        -------
        (n, 3) float64
            Points in the camera frame, metres.
        """
        q = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        z = np.asarray(depth, dtype=np.float64).reshape(-1)
        return np.stack([(q[:, 0] - self.cx) * z / self.fx, (q[:, 1] - self.cy) * z / self.fy, z], axis=1)

    def depth_to_metres(self, depth_image: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Convert a raw depth image (e.g. uint16 millimetres) to metres (0 stays 0 = no reading)."""
        return np.asarray(depth_image, dtype=np.float64) / self.depth_scale
