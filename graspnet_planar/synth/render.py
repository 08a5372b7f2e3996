"""RGB-D rendering of meshes on a table by ray casting, with a documented depth-sensor noise model.

:func:`render_view` casts one ray per pixel (through the pixel centre, ``(u, v) = (col, row)``,
``docs/conventions.md``) into one open3d ``RaycastingScene`` that holds every posed object and the
table top, and returns a :class:`RenderedView`: a shaded sRGB image, a uint16 depth image in the
camera's ``depth_scale`` units (0 = no reading), a uint8 label image (0 = table and background,
``object_id + 1`` = object) and the noise-free z-depth in metres. Depth is the camera-frame **z** of
the first hit, not the length of the ray.

Shading
-------
Lambert diffuse plus a constant ambient term and a mild Blinn-Phong highlight, one directional
light given in the **table** frame (so every view of one scene is lit the same way), with hard
shadows from one shadow ray per pixel. Object normals are interpolated per corner over faces that
meet at less than 30° (flat faces stay flat, curved scans look smooth). Object colours are sRGB
in [0, 1], converted to linear light for shading and back to sRGB for the uint8 image. The table
top is a procedural wood-plank texture in table coordinates, deterministic in
``table_texture_seed``. Pixels that hit nothing are a dark grey.

Sensor noise model (:mod:`graspnet_planar.synth.noise`)
--------------------------------------------------------
With ``noise=None`` the depth image is the clean z-depth rounded to depth units. Otherwise the
steps below run in this order; every random draw comes from the ``rng`` argument, always over the
whole image and always in the same order, so the same inputs and generator state give the same
bytes. The constants of the two presets are plausible choices made to mimic the qualitative
behaviour of each sensor type; **they are not calibrated** against GraspNet-1Billion's cameras.

1. Lateral noise. Every pixel reports the clean ray-cast reading (depth, face) of the pixel at
   ``(u + δu, v + δv)`` rounded to the nearest pixel, δ ~ N(0, ``lateral_sigma_px``²) per axis
   (clipped to the image): silhouettes become ragged by about a pixel, flat regions do not change.
   The label image and ``clean_depth`` are never displaced.
2. Depth-discontinuity band. A pixel is on a discontinuity when the depth range (max − min) over
   its 3×3 neighbourhood exceeds ``edge_jump_threshold`` (a neighbour that hits nothing counts as
   an infinite jump); the band is that set dilated by ``edge_band_px − 1`` pixels (about
   ``2·edge_band_px`` pixels across a silhouette). In the band, a pixel loses its reading with
   probability ``edge_hole_probability``, or else, with probability ``flying_pixel_probability``,
   becomes a *mixed* ("flying") pixel whose depth is ``z_min + α·(z_max − z_min)``, α ~ U(0, 1),
   over its ``(2·edge_band_px + 1)``-pixel square window (a hole if that window sees no return).
3. Axial noise: ``z ← z + σ(z)·ε`` with
   ``σ(z) = axial_sigma_constant + axial_sigma_linear·z + axial_sigma_quadratic·z²`` and ε unit
   Gaussian noise, white or, with ``axial_noise_correlation_px > 0``, blurred by a Gaussian of
   that many pixels and rescaled back to unit variance (block-matching stereo makes neighbouring
   pixels err together).
4. Holes:
   *stereo occlusion* — with ``stereo_baseline = b > 0`` a surface point must also be visible from
   a second, rectified imager at ``(b, 0, 0)`` in the camera frame, else no reading. The test is
   done in image space by disparity ordering along each row (a point at column ``u`` and depth
   ``z`` lands at ``u − fx·b/z`` in the second image and is hidden when a point to its right lands
   at or left of it), on the displaced noise-free depth. This leaves a hole about
   ``fx·b·(1/z_near − 1/z_far)`` pixels wide on the −u (left) side of every object, the side the
   second imager cannot see (7 px for a 5 cm step at 0.55/0.6 m with the RealSense intrinsics);
   *grazing angle* — ``|n · r̂| < grazing_cosine_threshold`` for the face normal ``n`` and the unit
   ray ``r̂``;
   *range* — ``z`` outside ``[min_range, max_range]``;
   *dropout* — any pixel with probability ``dropout_probability``.
5. Quantisation: ``rint(z · depth_scale)`` as uint16; values outside ``[1, 65535]`` become 0.
6. RGB noise: Gaussian, ``rgb_noise_std`` 8-bit levels per channel, before rounding to uint8.

========================== ====================== ===================== =========================
parameter                  ``realsense()``        ``kinect()``          effect
========================== ====================== ===================== =========================
σ(z) = a0 + a1·z + a2·z²   0.3 mm + 2.5 mm/m²·z²  0.8 mm + 0.7 mm/m·z   σ(0.6 m) ≈ 1.2 / 1.2 mm,
                                                                        σ(1 m) = 2.8 / 1.5 mm
axial_noise_correlation_px 1.0                    0.0 (white)
lateral_sigma_px           0.3                    0.2
edge_jump_threshold        0.01 m                 0.01 m
edge_band_px               2                      1
edge_hole_probability      0.7                    0.25
flying_pixel_probability   0.0                    0.5
stereo_baseline            0.05 m                 0.0 (no stereo shadow)
grazing_cosine_threshold   0.2 (≈ 78.5°)          0.1 (≈ 84°)
dropout_probability        0.003                  0.001
min_range, max_range       0.2 m, 6.0 m           0.25 m, 3.0 m
rgb_noise_std              2.0 levels             1.5 levels
========================== ====================== ===================== =========================

Why these shapes: an active stereo camera (the RealSense D435 of GraspNet) triangulates, so its
depth error grows with the square of depth (``σ_z ≈ z²·σ_disparity/(f·b)``; ``a2`` corresponds
to a disparity error of about 0.12 px at f ≈ 927 px, b = 5 cm), it has occlusion holes beside
near objects, and block matching blurs and breaks edges. A time-of-flight camera (the Azure
Kinect) measures phase, so its error is roughly constant with a slow growth in depth and
smaller at range, it has no stereo shadow, and a pixel that straddles an edge averages two
returns into a depth between them (flying pixels).

open3d is imported inside :func:`render_view` (and scipy inside the noise steps); importing this
module needs only numpy.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.errors import ConfigError, GeometryError
from graspnet_planar.geometry.rotations import ROTATION_TOLERANCE, check_pose
from graspnet_planar.synth.noise import SensorNoise, _apply_noise, _quantise, _row_norms

__all__ = ["RenderObject", "RenderedView", "SensorNoise", "render_view", "wood_texture"]

logger = logging.getLogger(__name__)

#: Largest object id whose label ``object_id + 1`` fits in a uint8 label image.
MAX_OBJECT_ID = 254
#: Faces meeting at less than this angle share interpolated shading normals.
SMOOTH_SHADING_CREASE_ANGLE = np.deg2rad(30.0)


_AMBIENT = 0.28
_DIFFUSE = 0.85
_SPECULAR_OBJECT = 0.12
_SPECULAR_TABLE = 0.04
_SHININESS = 40.0
_BACKGROUND_SRGB = (0.07, 0.07, 0.08)
_SHADOW_OFFSET = 2e-4  # metres along the normal before a shadow ray starts
_MAX_CORNER_PAIRS = 20_000_000  # above this, a mesh is flat-shaded (pathological vertex valence)


# ------------------------------------------------------------------------------------------ inputs
def _check_pose(pose: npt.ArrayLike, what: str) -> npt.NDArray[np.float64]:
    return check_pose(pose, what, tolerance=ROTATION_TOLERANCE)


@dataclass(frozen=True, eq=False)
class RenderObject:
    """One triangle mesh placed in the camera frame.

    Attributes
    ----------
    vertices : (v, 3) float64
        Vertex positions in the object frame, metres.
    faces : (f, 3) int64
        Vertex indices of each triangle (any winding; shading faces the camera).
    pose : (4, 4) float64
        Rigid transform object → camera (OpenCV camera frame, metres).
    object_id : int
        Object id in ``[0, 254]``; the label image holds ``object_id + 1`` on this object.
    color : (3,) float64
        Base colour, sRGB in ``[0, 1]``.
    """

    vertices: npt.NDArray[np.float64]
    faces: npt.NDArray[np.int64]
    pose: npt.NDArray[np.float64]
    object_id: int
    color: npt.NDArray[np.float64] = field(default_factory=lambda: np.array([0.6, 0.6, 0.6]))

    def __post_init__(self) -> None:
        vertices = np.asarray(self.vertices, dtype=np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise GeometryError(f"object {self.object_id}: vertices must be (v, 3), got shape {vertices.shape}")
        if not np.all(np.isfinite(vertices)):
            raise GeometryError(f"object {self.object_id}: vertices hold NaN or infinity")
        faces_in = np.asarray(self.faces)
        if (
            faces_in.ndim != 2
            or faces_in.shape[1] != 3
            or not (faces_in.size == 0 or np.issubdtype(faces_in.dtype, np.integer))
        ):
            raise GeometryError(
                f"object {self.object_id}: faces must be (f, 3) integers, got {faces_in.dtype} {faces_in.shape}"
            )
        faces = faces_in.astype(np.int64)
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise GeometryError(f"object {self.object_id}: face indices outside [0, {len(vertices)})")
        if not (isinstance(self.object_id, int | np.integer) and 0 <= int(self.object_id) <= MAX_OBJECT_ID):
            raise GeometryError(f"object_id must be an integer in [0, {MAX_OBJECT_ID}], got {self.object_id!r}")
        color = np.asarray(self.color, dtype=np.float64)
        if color.shape != (3,) or not np.all((color >= 0) & (color <= 1)):
            raise GeometryError(f"object {self.object_id}: color must be 3 sRGB values in [0, 1], got {color}")
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)
        object.__setattr__(self, "pose", _check_pose(self.pose, f"object {self.object_id}: pose"))
        object.__setattr__(self, "object_id", int(self.object_id))
        object.__setattr__(self, "color", color)


@dataclass(frozen=True, eq=False)
class RenderedView:
    """One rendered RGB-D frame.

    Attributes
    ----------
    rgb : (H, W, 3) uint8
        sRGB colour image.
    depth : (H, W) uint16
        Camera-frame z in the camera's ``depth_scale`` units per metre (GraspNet: millimetres);
        0 = no reading. Noisy when rendered with a :class:`SensorNoise`.
    label : (H, W) uint8
        0 for the table and the background, ``object_id + 1`` on each object (noise-free).
    clean_depth : (H, W) float32
        Noise-free camera-frame z of the first hit, metres; ``inf`` where the ray hits nothing.
    """

    rgb: npt.NDArray[np.uint8]
    depth: npt.NDArray[np.uint16]
    label: npt.NDArray[np.uint8]
    clean_depth: npt.NDArray[np.float32]


# ---------------------------------------------------------------------------------------- helpers
def _srgb_to_linear(c: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _linear_to_srgb(c: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)


_SRGB_LUT_SIZE = 1 << 14
_SRGB_LUT = (_linear_to_srgb(np.linspace(0.0, 1.0, _SRGB_LUT_SIZE)) * 255.0).astype(np.float32)


def _encode_srgb255(linear: npt.NDArray[Any]) -> npt.NDArray[np.float32]:
    """Linear [0, 1] → sRGB 0..255 (float32) through a 16384-entry table (error < 0.3 levels)."""
    index = np.rint(np.clip(linear, 0.0, 1.0) * (_SRGB_LUT_SIZE - 1)).astype(np.int32)
    return _SRGB_LUT.take(index)


def _face_normals(vertices: npt.NDArray[np.float64], faces: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """(f, 3) unit face normals (right-hand winding); degenerate faces get (0, 0, 1)."""
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    n = np.cross(v1 - v0, v2 - v0)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    out = np.tile([0.0, 0.0, 1.0], (len(faces), 1))
    good = length[:, 0] > 0
    out[good] = n[good] / length[good]
    return out


def _corner_normals(
    vertices: npt.NDArray[np.float64], faces: npt.NDArray[np.int64], face_normals: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """(f, 3, 3) unit shading normals per face corner.

    The normal at corner ``k`` of face ``i`` is the corner-angle-weighted mean of the normals of
    the faces around that vertex whose normal is within :data:`SMOOTH_SHADING_CREASE_ANGLE` of
    face ``i``'s (face ``i`` itself included), so flat faces keep their own normal and curved
    surfaces shade smoothly.
    """
    n_faces = len(faces)
    flat = np.repeat(face_normals[:, None, :], 3, axis=1)
    if n_faces == 0:
        return flat
    corner_vertex = faces.reshape(-1)
    corner_face = np.repeat(np.arange(n_faces), 3)
    # interior angle of each corner
    p = vertices[faces]  # (f, 3, 3)
    e1 = np.roll(p, -1, axis=1) - p
    e2 = np.roll(p, 1, axis=1) - p
    l1 = np.linalg.norm(e1, axis=2)
    l2 = np.linalg.norm(e2, axis=2)
    denom = l1 * l2
    cos_angle = np.divide(np.einsum("fkc,fkc->fk", e1, e2), denom, out=np.ones_like(denom), where=denom > 0)
    corner_angle = np.arccos(np.clip(cos_angle, -1.0, 1.0)).reshape(-1)

    order = np.argsort(corner_vertex, kind="stable")
    sorted_vertex = corner_vertex[order]
    starts = np.flatnonzero(np.r_[True, sorted_vertex[1:] != sorted_vertex[:-1]])
    sizes = np.diff(np.r_[starts, len(sorted_vertex)])
    group_of_sorted = np.repeat(np.arange(len(starts)), sizes)
    partner_count = sizes[group_of_sorted]  # for each sorted corner, the corners sharing its vertex
    total = int(partner_count.sum())
    if total > _MAX_CORNER_PAIRS:
        logger.debug("flat shading a mesh with %d corner pairs", total)
        return flat
    rows = np.repeat(np.arange(len(order)), partner_count)  # sorted corner index
    first = np.repeat(np.cumsum(partner_count) - partner_count, partner_count)
    cols = starts[group_of_sorted[rows]] + (np.arange(total) - first)
    corner_a = order[rows]
    corner_b = order[cols]
    na = face_normals[corner_face[corner_a]]
    nb = face_normals[corner_face[corner_b]]
    keep = np.einsum("ij,ij->i", na, nb) >= np.cos(SMOOTH_SHADING_CREASE_ANGLE)
    corner_a, corner_b, nb = corner_a[keep], corner_b[keep], nb[keep]
    weight = corner_angle[corner_b]
    n_corners = 3 * n_faces
    summed = np.stack([np.bincount(corner_a, weights=weight * nb[:, k], minlength=n_corners) for k in range(3)], axis=1)
    length = np.linalg.norm(summed, axis=1, keepdims=True)
    result = flat.reshape(-1, 3).copy()
    good = length[:, 0] > 1e-12
    result[good] = summed[good] / length[good]
    return result.reshape(n_faces, 3, 3)


def _value_noise(lattice: npt.NDArray[np.float32], x: npt.NDArray[Any], y: npt.NDArray[Any]) -> Any:
    """Smooth periodic value noise in [0, 1] (float32) at lattice coordinates ``(x, y)``.

    ``lattice`` is a square grid whose side is a power of two; the noise repeats with that period.
    """
    n = lattice.shape[0]
    flat = lattice.ravel()
    xf = np.floor(x)
    yf = np.floor(y)
    tx = (x - xf).astype(np.float32)
    ty = (y - yf).astype(np.float32)
    tx = tx * tx * (3.0 - 2.0 * tx)
    ty = ty * ty * (3.0 - 2.0 * ty)
    i0 = xf.astype(np.int64) & (n - 1)
    j0 = yf.astype(np.int64) & (n - 1)
    i1 = ((i0 + 1) & (n - 1)) * n
    j1 = (j0 + 1) & (n - 1)
    i0 *= n
    a00 = flat.take(i0 + j0)
    a10 = flat.take(i1 + j0)
    a01 = flat.take(i0 + j1)
    a11 = flat.take(i1 + j1)
    a = a00 + tx * (a10 - a00)
    b = a01 + tx * (a11 - a01)
    return a + ty * (b - a)


def _value_noise_1d(lattice: npt.NDArray[np.float32], x: npt.NDArray[Any]) -> Any:
    """Smooth periodic 1-D value noise in [0, 1] (float32); ``len(lattice)`` is a power of two."""
    n = len(lattice)
    xf = np.floor(x)
    t = (x - xf).astype(np.float32)
    t = t * t * (3.0 - 2.0 * t)
    i0 = xf.astype(np.int64) & (n - 1)
    a = lattice.take(i0)
    return a + t * (lattice.take((i0 + 1) & (n - 1)) - a)


def wood_texture(points: npt.ArrayLike, seed: int) -> npt.NDArray[np.float32]:
    """Procedural wood-plank albedo at table-frame points.

    Planks 12 cm wide run along table x; each has its own tint and grain offset; the grain is a
    ring pattern warped by low-frequency value noise, with fine streaks along the plank, broad
    blotches and dark gaps between planks. Deterministic in ``seed``; float32 arithmetic.

    Parameters
    ----------
    points : (n, 2) or (n, 3) float
        Table-frame points (only x and y are used), metres.
    seed : int
        Texture seed.

    Returns
    -------
    (n, 3) float32
        Albedo in linear RGB, [0, 1].
    """
    xy = np.asarray(points)
    x = xy[:, 0].astype(np.float32)
    y = xy[:, 1].astype(np.float32)
    rng = np.random.default_rng(seed)
    lattices = rng.random((3, 64, 64), dtype=np.float32)
    plank_params = rng.random((256, 3), dtype=np.float32)
    plank_width = np.float32(0.12)
    plank_float = np.floor(y / plank_width)
    plank = plank_float.astype(np.int64)
    params = plank_params[plank & 255]
    across = y - plank_float * plank_width  # metres from the plank's lower edge
    along = x + params[:, 0] * np.float32(3.0)  # each plank shows a different stretch of the tree
    warp = _value_noise(lattices[0], along * np.float32(3.0), across * np.float32(3.0) + plank_float * np.float32(5.0))
    ring_frequency = np.float32(45.0) + np.float32(20.0) * params[:, 1]
    rings = np.sin(np.float32(2 * np.pi) * (across * ring_frequency + np.float32(5.0) * warp + np.float32(0.8) * along))
    grain = (np.float32(0.5) + np.float32(0.5) * rings) ** 3
    streaks = _value_noise_1d(lattices[1].ravel(), across * np.float32(260.0) + np.float32(2.0) * warp)
    blotches = _value_noise(lattices[2], along * np.float32(2.0), across * np.float32(8.0) + plank_float)
    mix = np.clip(
        np.float32(0.45) * grain + np.float32(0.45) * streaks + np.float32(0.25) * (blotches - np.float32(0.5)), 0, 1
    )
    light = _srgb_to_linear(np.array([0.74, 0.55, 0.36])).astype(np.float32)
    dark = _srgb_to_linear(np.array([0.45, 0.29, 0.16])).astype(np.float32)
    albedo = light + mix[:, None] * (dark - light)
    albedo *= (np.float32(0.85) + np.float32(0.3) * params[:, 2])[:, None]
    gap = np.minimum(across, plank_width - across) < np.float32(0.0012)
    albedo[gap] *= np.float32(0.35)
    return np.clip(albedo, 0.0, 1.0)


class _Scene:
    """The posed triangles of one render, in one RaycastingScene, with per-face shading data."""

    def __init__(
        self, objects: Sequence[RenderObject], table_pose: npt.NDArray[np.float64], table_size: tuple[float, float]
    ) -> None:
        import open3d as o3d

        self.o3d: Any = o3d  # open3d's stubs do not accept numpy arrays; keep it untyped
        self.scene: Any = o3d.t.geometry.RaycastingScene()
        face_normals: list[npt.NDArray[np.float64]] = []
        corner_normals: list[npt.NDArray[np.float64]] = []
        labels: list[int] = []
        colors: list[npt.NDArray[np.float64]] = []
        offsets: list[int] = []
        n_total = 0

        def add(
            vertices_cam: npt.NDArray[np.float64],
            faces: npt.NDArray[np.int64],
            normals: npt.NDArray[np.float64],
            corners: npt.NDArray[np.float64],
            label: int,
            color: npt.NDArray[np.float64],
        ) -> None:
            nonlocal n_total
            geometry_id = self.scene.add_triangles(
                np.ascontiguousarray(vertices_cam, dtype=np.float32), np.ascontiguousarray(faces, dtype=np.uint32)
            )
            if geometry_id != len(offsets):
                raise GeometryError(f"open3d returned geometry id {geometry_id}, expected {len(offsets)}")
            offsets.append(n_total)
            n_total += len(faces)
            face_normals.append(normals)
            corner_normals.append(corners)
            labels.append(label)
            colors.append(color)

        sx, sy = table_size
        table_vertices = np.array(
            [[-sx / 2, -sy / 2, 0.0], [sx / 2, -sy / 2, 0.0], [sx / 2, sy / 2, 0.0], [-sx / 2, sy / 2, 0.0]]
        )
        table_faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
        rotation = table_pose[:3, :3]
        table_cam = table_vertices @ rotation.T + table_pose[:3, 3]
        table_normal = np.tile(rotation[:, 2], (2, 1))
        add(table_cam, table_faces, table_normal, np.repeat(table_normal[:, None, :], 3, axis=1), 0, np.zeros(3))
        self.table_geometry = 0
        for obj in objects:
            if len(obj.faces) == 0:
                continue
            rotation = obj.pose[:3, :3]
            normals_obj = _face_normals(obj.vertices, obj.faces)
            corners_obj = _corner_normals(obj.vertices, obj.faces, normals_obj)
            add(
                obj.vertices @ rotation.T + obj.pose[:3, 3],
                obj.faces,
                normals_obj @ rotation.T,
                corners_obj @ rotation.T,
                obj.object_id + 1,
                _srgb_to_linear(obj.color),
            )
        self.face_offset = np.asarray(offsets, dtype=np.int64)
        self.face_normals = np.concatenate(face_normals).astype(np.float32)
        self.corner_normals = np.concatenate(corner_normals).astype(np.float32)
        self.geometry_label = np.asarray(labels, dtype=np.uint8)
        self.geometry_color = np.asarray(colors, dtype=np.float32)

    def cast(self, directions: npt.NDArray[np.float32]) -> dict[str, npt.NDArray[Any]]:
        """Cast rays from the camera centre; returns hit mask, z, global face index, uvs, geometry."""
        rays = np.zeros((len(directions), 6), dtype=np.float32)
        rays[:, 3:] = directions
        result = self.scene.cast_rays(self.o3d.core.Tensor(rays))
        t_hit = result["t_hit"].numpy()
        geometry = result["geometry_ids"].numpy()
        hit = np.isfinite(t_hit) & (geometry != self.o3d.t.geometry.RaycastingScene.INVALID_ID)
        face = np.zeros(len(directions), dtype=np.int64)
        face[hit] = self.face_offset[geometry[hit].astype(np.int64)] + result["primitive_ids"].numpy()[hit]
        geometry_index = np.where(hit, geometry, 0).astype(np.int64)
        return {
            "hit": hit,
            # directions have z = 1, so the ray parameter is the camera-frame z
            "z": np.where(hit, t_hit, np.inf).astype(np.float32),
            "face": face,
            "uv": result["primitive_uvs"].numpy(),
            "geometry": geometry_index,
        }

    def occluded(self, origins: npt.NDArray[Any], directions: npt.NDArray[Any], tfar: float) -> npt.NDArray[np.bool_]:
        """Whether anything lies on each segment ``origin + t·direction``, ``0 < t < tfar``."""
        if len(origins) == 0:
            return np.zeros(0, dtype=bool)
        rays = np.empty((len(origins), 6), dtype=np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        return self.scene.test_occlusions(self.o3d.core.Tensor(rays), tnear=0.0, tfar=tfar).numpy().astype(bool)


def _pixel_directions(camera: CameraIntrinsics, du: Any = 0.0, dv: Any = 0.0) -> npt.NDArray[np.float32]:
    """(H·W, 3) float32 ray directions with z = 1 through pixel centres (row-major), optionally jittered.

    ``du`` and ``dv`` are scalars or (H, W) offsets in pixels.
    """
    rows, cols = np.meshgrid(
        np.arange(camera.height, dtype=np.float64), np.arange(camera.width, dtype=np.float64), indexing="ij"
    )
    directions = np.empty((camera.height * camera.width, 3), dtype=np.float32)
    directions[:, 0] = ((cols + du).reshape(-1) - camera.cx) / camera.fx
    directions[:, 1] = ((rows + dv).reshape(-1) - camera.cy) / camera.fy
    directions[:, 2] = 1.0
    return directions


# ----------------------------------------------------------------------------------------- render
def render_view(
    objects: Sequence[RenderObject],
    table_pose: npt.ArrayLike,
    camera: CameraIntrinsics,
    *,
    noise: SensorNoise | None = None,
    rng: np.random.Generator | None = None,
    table_size: tuple[float, float] = (1.0, 1.0),
    table_texture_seed: int = 0,
    light_direction: npt.ArrayLike = (0.35, -0.45, 1.0),
    shadows: bool = True,
) -> RenderedView:
    """Render objects on a table as a GraspNet-style RGB-D frame.

    Parameters
    ----------
    objects : sequence of RenderObject
        Meshes posed in the camera frame.
    table_pose : (4, 4) float
        Rigid transform table → camera; the table top is the table-frame plane z = 0, normal +z.
    camera : CameraIntrinsics
        Image size, intrinsics and depth units.
    noise : SensorNoise or None
        Depth-sensor model; ``None`` renders the clean depth rounded to depth units (and no RGB noise).
    rng : numpy.random.Generator or None
        Source of every random draw; required when ``noise`` is given.
    table_size : (2,) float
        Table-top extent along table x and y, metres, centred at the table origin.
    table_texture_seed : int
        Seed of the procedural wood texture (independent of ``rng``).
    light_direction : (3,) float
        Direction from the scene towards the light, **table frame** (+z = straight above the table).
    shadows : bool
        Cast hard shadows (one extra ray per pixel).

    Returns
    -------
    RenderedView
        ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) uint16, ``label`` (H, W) uint8,
        ``clean_depth`` (H, W) float32 metres.

    Raises
    ------
    GeometryError
        A pose that is not a rigid 4×4 transform, or a non-positive table size.
    ConfigError
        ``noise`` without ``rng``, or a zero light direction.
    """
    started = time.perf_counter()
    table_pose = _check_pose(table_pose, "table_pose")
    sx, sy = (float(s) for s in table_size)
    if not (np.isfinite(sx) and np.isfinite(sy) and sx > 0 and sy > 0):
        raise GeometryError(f"table_size must be two positive lengths, got {table_size!r}")
    noise_rng: np.random.Generator | None = None
    if noise is not None:
        if not isinstance(rng, np.random.Generator):
            raise ConfigError("render_view: a numpy.random.Generator `rng` is required when `noise` is given")
        noise_rng = rng
    light_table = np.asarray(light_direction, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(light_table)) and np.linalg.norm(light_table) > 0):
        raise ConfigError(f"light_direction must be a finite non-zero 3-vector, got {light_direction!r}")
    light = table_pose[:3, :3] @ (light_table / np.linalg.norm(light_table))

    height, width = int(camera.height), int(camera.width)
    scene = _Scene(objects, table_pose, (sx, sy))
    directions = _pixel_directions(camera)
    primary = scene.cast(directions)
    hit = primary["hit"]
    clean_depth = primary["z"].reshape(height, width)
    label = np.where(hit, scene.geometry_label[primary["geometry"]], 0).astype(np.uint8).reshape(height, width)

    rgb = _shade(scene, primary, directions, light, table_pose, table_texture_seed, shadows)

    if noise is None or noise_rng is None:
        depth = _quantise(clean_depth, np.isfinite(clean_depth), camera.depth_scale)
    else:
        depth, rgb_noise = _apply_noise(scene, primary, directions, camera, noise, noise_rng)
        rgb = rgb + rgb_noise
    rgb8 = np.clip(np.rint(rgb), 0, 255).astype(np.uint8).reshape(height, width, 3)
    logger.debug(
        "rendered %dx%d view of %d objects in %.3f s", width, height, len(objects), time.perf_counter() - started
    )
    return RenderedView(rgb=rgb8, depth=depth, label=label, clean_depth=clean_depth)


def _shade(
    scene: _Scene,
    primary: dict[str, Any],
    directions: npt.NDArray[np.float32],
    light: npt.NDArray[np.float64],
    table_pose: npt.NDArray[np.float64],
    texture_seed: int,
    shadows: bool,
) -> npt.NDArray[np.float32]:
    """(H·W, 3) sRGB colour in 0..255 (float32, not yet rounded).

    Table pixels (most of the image) take a short path: one normal, the wood albedo. Object
    pixels interpolate corner normals with the hit's barycentric coordinates.
    """
    out = np.empty((len(directions), 3), dtype=np.float32)
    out[:] = np.asarray(_BACKGROUND_SRGB, dtype=np.float32) * 255.0
    hit = primary["hit"]
    light32 = light.astype(np.float32)
    is_table = hit & (primary["geometry"] == scene.table_geometry)
    index = np.flatnonzero(is_table)
    if len(index):
        d = directions[index]
        points = d * primary["z"][index][:, None]
        # every camera ray meets the plane from the camera's side: one facing normal for all pixels
        normal = scene.face_normals[0]
        if float(normal @ table_pose[:3, 3]) > 0:
            normal = -normal
        rotation = table_pose[:3, :3].astype(np.float32)
        # camera → table: Rᵀ(p − t), as einsum (numpy's matmul of (n, 3) by (3, 3) is much slower)
        albedo = wood_texture(np.einsum("ij,jk->ik", points - table_pose[:3, 3].astype(np.float32), rotation),
                              texture_seed)  # fmt: skip
        n_dot_l = np.float32(normal @ light32)
        lit = np.full(len(index), n_dot_l > 0)
        if shadows and n_dot_l > 0:
            origins = points + np.float32(_SHADOW_OFFSET) * normal
            lit &= ~scene.occluded(origins, np.broadcast_to(light32, origins.shape), np.inf)
        inverse_length = 1.0 / _row_norms(d)
        n_dot_v = -(d @ normal) * inverse_length
        l_dot_v = -(d @ light32) * inverse_length
        n_dot_h = (n_dot_l + n_dot_v) / np.sqrt(np.maximum(2.0 + 2.0 * l_dot_v, 1e-12))
        diffuse = np.where(lit, n_dot_l, np.float32(0.0))
        out[index] = _finish(albedo, diffuse, lit, n_dot_h, _SPECULAR_TABLE)
    index = np.flatnonzero(hit & ~is_table)
    if len(index):
        d = directions[index]
        points = d * primary["z"][index][:, None]
        face = primary["face"][index]
        uv = primary["uv"][index]
        corners = scene.corner_normals[face]  # (n, 3, 3)
        normal = (
            corners[:, 0] * (1.0 - uv[:, 0] - uv[:, 1])[:, None]
            + corners[:, 1] * uv[:, 0:1]
            + corners[:, 2] * uv[:, 1:2]
        )
        face_normal = scene.face_normals[face]
        length = _row_norms(normal)[:, None]
        normal = np.where(length > 1e-6, normal / np.maximum(length, 1e-6), face_normal)
        sign = np.where(np.einsum("ij,ij->i", face_normal, d) > 0, np.float32(-1.0), np.float32(1.0))[:, None]
        normal = normal * sign
        face_normal = face_normal * sign
        n_dot_l = normal @ light32
        lit = (n_dot_l > 0) & (face_normal @ light32 > 0)
        if shadows and np.any(lit):
            lit_index = np.flatnonzero(lit)
            origins = points[lit_index] + np.float32(_SHADOW_OFFSET) * face_normal[lit_index]
            lit[lit_index[scene.occluded(origins, np.broadcast_to(light32, origins.shape), np.inf)]] = False
        half = light32 - d / _row_norms(d)[:, None]
        half /= _row_norms(half)[:, None]
        n_dot_h = np.einsum("ij,ij->i", normal, half)
        diffuse = np.where(lit, n_dot_l, np.float32(0.0))
        albedo = scene.geometry_color[primary["geometry"][index]]
        out[index] = _finish(albedo, diffuse, lit, n_dot_h, _SPECULAR_OBJECT)
    return out


def _finish(
    albedo: npt.NDArray[np.float32],
    diffuse: npt.NDArray[np.float32],
    lit: npt.NDArray[np.bool_],
    n_dot_h: npt.NDArray[np.float32],
    specular_strength: float,
) -> npt.NDArray[np.float32]:
    """Ambient + Lambert + Blinn-Phong in linear light, encoded as sRGB 0..255."""
    specular = np.where(lit, np.maximum(n_dot_h, np.float32(0.0)) ** np.float32(_SHININESS), np.float32(0.0))
    linear = albedo * (np.float32(_AMBIENT) + np.float32(_DIFFUSE) * diffuse)[:, None]
    linear += (np.float32(specular_strength) * specular)[:, None]
    return _encode_srgb255(linear)
