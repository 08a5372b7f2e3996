"""The GraspNet-1Billion dataset layout: read it exactly as graspnetAPI does, and write it.

This module is the only place in the toolkit that knows GraspNet's paths and file formats; every
other part works on the arrays and types it returns. The layout is documented, file by file, in
``docs/dataset-layout.md``.

Memory: dense grasp labels are large (object 018 alone holds ~50M grasp slots), so they are read
one object at a time and never cached all together; :meth:`GraspNetDataset.view_grasps` streams
them per object.
"""

from __future__ import annotations

import logging
import os
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.cache import ArrayCache, default_cache
from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.errors import SourceDataError
from graspnet_planar.geometry.rotations import matrix_to_quaternion, quaternion_to_matrix, rigid_inverse
from graspnet_planar.geometry.views import GRASP_GRID_SHAPE, fibonacci_views, viewpoint_rotations
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.contacts import label_score

__all__ = [
    "CAMERAS",
    "NUM_VIEWS",
    "SPLITS",
    "GraspLabels",
    "GraspNetDataset",
    "GraspNetWriter",
    "ObjectModel",
    "ViewAnnotation",
    "label_grasps",
    "scene_ids",
]

log = logging.getLogger(__name__)

#: The two cameras of GraspNet-1Billion, by their folder names.
CAMERAS = ("realsense", "kinect")
#: Views (annotation ids) per scene and camera.
NUM_VIEWS = 256
#: graspnetAPI's splits, as scene-id ranges.
SPLITS: dict[str, range] = {
    "all": range(0, 190),
    "train": range(0, 100),
    "test": range(100, 190),
    "test_seen": range(100, 130),
    "test_similar": range(130, 160),
    "test_novel": range(160, 190),
}
#: graspnetAPI's ``loadGrasp`` default friction threshold (keep labels with 0 < μ ≤ 0.4).
DEFAULT_FRICTION_THRESHOLD = 0.4


def scene_ids(split: str) -> list[int]:
    """Scene ids of a named split (``train``, ``test_seen``, ...; see :data:`SPLITS`)."""
    try:
        return list(SPLITS[split])
    except KeyError:
        raise SourceDataError(f"unknown split {split!r}; expected one of {sorted(SPLITS)}") from None


# ----------------------------------------------------------------------------- value types
@dataclass(frozen=True, eq=False)
class ViewAnnotation:
    """The objects of one view: ids and poses in that view's camera frame (from the XML).

    Attributes
    ----------
    object_ids : (k,) int64
        In the order of the XML (the order collision labels use).
    poses : (k, 4, 4) float64
        Object frame → camera frame of the view.
    """

    object_ids: npt.NDArray[np.int64]
    poses: npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """An object's model files.

    Attributes
    ----------
    vertices : (v, 3) float64
        ``textured.obj`` vertices, object frame, metres.
    faces : (f, 3) int64
        ``textured.obj`` triangles (0-based).
    points : (m, 3) float64
        ``nontextured.ply`` vertices (graspnetAPI reads this file as a point cloud).
    """

    object_id: int
    vertices: npt.NDArray[np.float64]
    faces: npt.NDArray[np.int64]
    points: npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class GraspLabels:
    """One object's dense grasp labels (``grasp_label/XXX_labels.npz``).

    Attributes
    ----------
    points : (n, 3) float32
        Grasp points, object frame, metres.
    offsets : (n, 300, 12, 4, 3) float32
        ``(in-plane angle [rad], depth [m], width [m])`` of each slot.
    scores : (n, 300, 12, 4) float32
        μ, the smallest friction coefficient in force closure; −1 (or ≤ 0) = fails.
    collision : (n, 300, 12, 4) bool
        The grasp collides with the object itself.
    """

    points: npt.NDArray[np.float32]
    offsets: npt.NDArray[np.float32]
    scores: npt.NDArray[np.float32]
    collision: npt.NDArray[np.bool_]

    def __post_init__(self) -> None:
        n = self.points.shape[0]
        grid = (n, *GRASP_GRID_SHAPE)
        problems = []
        if self.points.shape != (n, 3):
            problems.append(f"points {self.points.shape} (expected (n, 3))")
        if self.offsets.shape != (*grid, 3):
            problems.append(f"offsets {self.offsets.shape} (expected {(*grid, 3)})")
        if self.scores.shape != grid:
            problems.append(f"scores {self.scores.shape} (expected {grid})")
        if self.collision.shape != grid:
            problems.append(f"collision {self.collision.shape} (expected {grid})")
        if problems:
            raise SourceDataError("grasp labels have wrong shapes: " + "; ".join(problems))


# ----------------------------------------------------------------------------- paths
def _scene_dir(root: Path, scene: int) -> Path:
    return root / "scenes" / f"scene_{scene:04d}"


def _camera_dir(root: Path, scene: int, camera: str) -> Path:
    if camera not in CAMERAS:
        raise SourceDataError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
    return _scene_dir(root, scene) / camera


def _model_dir(root: Path, object_id: int) -> Path:
    return root / "models" / f"{object_id:03d}"


# ----------------------------------------------------------------------------- file formats
def _read_png(path: Path, what: str) -> npt.NDArray[Any]:
    from PIL import Image

    try:
        with Image.open(path) as img:
            img.load()
            return np.asarray(img)
    except FileNotFoundError:
        raise SourceDataError(f"{path}: {what} image is missing") from None
    except OSError as exc:
        raise SourceDataError(f"{path}: cannot read {what} image ({exc})") from exc


def _write_png(path: Path, array: npt.NDArray[Any]) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    if array.dtype == np.uint16:
        Image.fromarray(array).save(tmp, format="PNG")  # mode I;16
    else:
        Image.fromarray(array).save(tmp, format="PNG")
    os.replace(tmp, path)


def _load_npy(path: Path, what: str) -> npt.NDArray[Any]:
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise SourceDataError(f"{path}: {what} is missing") from None
    except (OSError, ValueError) as exc:
        raise SourceDataError(f"{path}: cannot read {what} ({exc})") from exc


def _save_npy(path: Path, array: npt.NDArray[Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npy")
    np.save(tmp, array)
    os.replace(tmp, path)


def _save_npz(path: Path, arrays: dict[str, npt.NDArray[Any]]) -> None:
    """Compressed ``.npz`` with fixed zip timestamps, so equal arrays give equal bytes."""
    import io

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for name, array in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue())
    os.replace(tmp, path)


def _save_mat(path: Path, arrays: dict[str, npt.NDArray[Any]]) -> None:
    """MATLAB 5 ``.mat`` (scipy) with a fixed header text instead of scipy's creation time."""
    import io

    import scipy.io

    buf = io.BytesIO()
    scipy.io.savemat(buf, arrays)
    data = bytearray(buf.getvalue())
    header = b"MATLAB 5.0 MAT-file, written by graspnet-planar"
    data[:116] = header.ljust(116, b" ")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(bytes(data))
    os.replace(tmp, path)


def read_annotation_xml(path: Path) -> ViewAnnotation:
    """Parse a GraspNet annotation XML the way graspnetAPI's ``xmlReader`` does: each ``<obj>``'s
    children by position (id, name, path, ``x y z`` metres, quaternion ``w x y z``)."""
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise SourceDataError(f"{path}: annotation file is missing") from None
    except ET.ParseError as exc:
        raise SourceDataError(f"{path}: malformed XML ({exc})") from exc
    ids, poses = [], []
    for k, obj in enumerate(root):
        try:
            object_id = int(obj[0].text or "")
            translation = [float(t) for t in (obj[3].text or "").split()]
            quaternion = [float(t) for t in (obj[4].text or "").split()]
        except (IndexError, ValueError) as exc:
            raise SourceDataError(f"{path}: object {k} is malformed ({exc})") from exc
        if len(translation) != 3 or len(quaternion) != 4:
            raise SourceDataError(f"{path}: object {k} needs 3 position and 4 quaternion values")
        pose = np.eye(4)
        pose[:3, :3] = quaternion_to_matrix(quaternion)
        pose[:3, 3] = translation
        ids.append(object_id)
        poses.append(pose)
    return ViewAnnotation(np.asarray(ids, dtype=np.int64), np.asarray(poses).reshape(-1, 4, 4))


def write_annotation_xml(path: Path, object_ids: Sequence[int], poses: npt.NDArray[np.float64]) -> None:
    """Write an annotation XML in graspnetAPI's layout, with full float precision (graspnetAPI's
    writer rounds to 4 decimals; its reader takes any precision)."""
    top = ET.Element("scene")
    for object_id, pose in zip(object_ids, poses, strict=True):
        obj = ET.SubElement(top, "obj")
        ET.SubElement(obj, "obj_id").text = str(int(object_id))
        ET.SubElement(obj, "obj_name").text = f"{int(object_id):03d}.ply"
        ET.SubElement(obj, "obj_path").text = f"models/{int(object_id):03d}/nontextured.ply"
        ET.SubElement(obj, "pos_in_world").text = " ".join(repr(float(v)) for v in pose[:3, 3])
        ET.SubElement(obj, "ori_in_world").text = " ".join(repr(float(v)) for v in matrix_to_quaternion(pose[:3, :3]))
    ET.indent(top, space="    ")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    ET.ElementTree(top).write(tmp, encoding="unicode", xml_declaration=True)
    os.replace(tmp, path)


def _read_obj(path: Path) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    vertices, faces = [], []
    try:
        with open(path, encoding="utf-8") as fh:
            for number, line in enumerate(fh, 1):
                parts = line.split()
                if not parts:
                    continue
                try:
                    if parts[0] == "v":
                        vertices.append([float(p) for p in parts[1:4]])
                    elif parts[0] == "f":
                        idx = [int(p.split("/")[0]) for p in parts[1:]]
                        for j in range(1, len(idx) - 1):  # fan-triangulate polygons
                            faces.append([idx[0], idx[j], idx[j + 1]])
                except ValueError as exc:
                    raise SourceDataError(f"{path}:{number}: malformed OBJ line ({exc})") from exc
    except FileNotFoundError:
        raise SourceDataError(f"{path}: model mesh is missing") from None
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    f = np.where(f < 0, f + len(v), f - 1)  # OBJ indices are 1-based; negative = relative
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise SourceDataError(f"{path}: face index out of range for {len(v)} vertices")
    return v, f


def _write_obj(path: Path, vertices: npt.NDArray[np.float64], faces: npt.NDArray[np.int64]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(f"# {len(vertices)} vertices, {len(faces)} triangles, metres\n")
        fh.writelines(f"v {x!r} {y!r} {z!r}\n" for x, y, z in vertices.tolist())
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces.tolist())
    os.replace(tmp, path)


def _read_ply_points(path: Path) -> npt.NDArray[np.float64]:
    """Vertex positions of a PLY file (ascii or binary), as open3d's ``read_point_cloud`` sees them."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SourceDataError(f"{path}: model point cloud is missing") from None
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise SourceDataError(f"{path}: not a PLY file")
    header = data[:end].decode("ascii", "replace").splitlines()
    body = data[data.index(b"\n", end) + 1 :]
    fmt = next((h.split()[1] for h in header if h.startswith("format")), "")
    types = {"float": "f4", "float32": "f4", "double": "f8", "float64": "f8", "uchar": "u1", "uint8": "u1",
             "char": "i1", "int8": "i1", "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
             "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4"}  # fmt: skip
    count, props, in_vertex = 0, [], False
    for h in header:
        words = h.split()
        if words[:2] == ["element", "vertex"]:
            count, in_vertex = int(words[2]), True
        elif words[:1] == ["element"]:
            in_vertex = False
        elif words[:1] == ["property"] and in_vertex:
            if words[1] == "list":
                raise SourceDataError(f"{path}: list properties in the vertex element are not supported")
            props.append((words[2], types[words[1]]))
    names = [p[0] for p in props]
    if not {"x", "y", "z"} <= set(names):
        raise SourceDataError(f"{path}: PLY vertices have no x, y, z")
    try:
        if fmt == "ascii":
            rows = np.loadtxt(body.decode("ascii").splitlines()[:count], ndmin=2)
            cols = [rows[:, names.index(c)] for c in "xyz"]
        else:
            order = "<" if fmt == "binary_little_endian" else ">"
            dtype = np.dtype([(n, order + t) for n, t in props])
            arr = np.frombuffer(body, dtype=dtype, count=count)
            cols = [arr[c] for c in "xyz"]
    except (ValueError, IndexError) as exc:
        raise SourceDataError(f"{path}: truncated or malformed PLY vertex data ({exc})") from exc
    return np.stack(cols, axis=1).astype(np.float64)


def _write_ply(path: Path, vertices: npt.NDArray[np.float64], faces: npt.NDArray[np.int64]) -> None:
    """Binary little-endian PLY with double vertices and int triangle lists."""
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment graspnet-planar synthetic model, metres\n"
        f"element vertex {len(vertices)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    face_rec = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face_rec["n"] = 3
    face_rec["i"] = faces
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(np.ascontiguousarray(vertices, dtype="<f8").tobytes())
        fh.write(face_rec.tobytes())
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- labels -> grasps
def label_grasps(
    labels: GraspLabels,
    object_pose: npt.NDArray[np.float64],
    object_id: int,
    *,
    friction_threshold: float = DEFAULT_FRICTION_THRESHOLD,
    scene_collision: npt.NDArray[np.bool_] | None = None,
    gripper: GripperSpec | None = None,
) -> Grasps6D:
    """The positive grasps of one object's dense labels, in the frame ``object_pose`` maps to.

    Equivalent to one object of graspnetAPI's ``loadGrasp(format='6d')``: keep slots with
    ``0 < μ ≤ friction_threshold`` and not in scene collision (the object self-collision array is
    *not* used, as in graspnetAPI); grasp point = the label point; rotation =
    ``R_obj · viewpoint(−view, angle)``; score = ``label_score(μ)``; height = the gripper's finger height.
    ``source_index`` is the flat index of the slot in the ``(n, 300, 12, 4)`` grid.

    Parameters
    ----------
    labels : GraspLabels
    object_pose : (4, 4) float
        Object frame → target frame (e.g. a view's camera frame).
    object_id : int
    friction_threshold : float
    scene_collision : (n, 300, 12, 4) bool, optional
        The scene's collision labels for this object.
    """
    mu = labels.scores
    mask = (mu <= friction_threshold) & (mu > 0)
    if scene_collision is not None:
        if scene_collision.shape != mu.shape:
            raise SourceDataError(
                f"object {object_id}: collision labels {scene_collision.shape} do not match grasp labels {mu.shape}"
            )
        mask &= ~scene_collision
    flat = np.flatnonzero(mask)
    point_idx, view_idx, _, _ = np.unravel_index(flat, mu.shape)
    offsets = labels.offsets.reshape(-1, 3)[flat]
    views = fibonacci_views(GRASP_GRID_SHAPE[0])
    local = viewpoint_rotations(-views[view_idx], offsets[:, 0])
    pose = np.asarray(object_pose, dtype=np.float64)
    rotation = np.einsum("ij,njk->nik", pose[:3, :3], local)
    translation = labels.points[point_idx].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    mu_kept = mu.reshape(-1)[flat].astype(np.float64)
    return Grasps6D(
        rotation=rotation,
        translation=translation,
        width=offsets[:, 2],
        depth=offsets[:, 1],
        height=np.full(len(flat), (gripper or GripperSpec()).finger_height),
        score=label_score(mu_kept),
        friction_coefficient=mu_kept,
        object_id=np.full(len(flat), object_id),
        source_index=flat,
        rotation_tolerance=1e-4,  # labels are float32: a little looser than predictions
    )


# ----------------------------------------------------------------------------- reader
@dataclass
class GraspNetDataset:
    """Read access to a GraspNet-1Billion tree (the real one, or one written by ``synth``).

    Parameters
    ----------
    root : path
        The folder holding ``scenes/``, ``models/``, ``grasp_label/``, ``collision_label/``.
    cache : ArrayCache or None, optional
        Where parsed ``textured.sdf`` grids are kept between runs (:mod:`graspnet_planar.cache`).
        Default: :func:`~graspnet_planar.cache.default_cache` (``$GRASPNET_PLANAR_CACHE_DIR`` or the
        user cache folder); ``None``: parse the text every time.
    """

    root: Path
    cache: ArrayCache | None = field(default_factory=default_cache)
    _annotation_cache: dict[tuple[int, str, int], ViewAnnotation] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        if not (self.root / "scenes").is_dir():
            raise SourceDataError(f"{self.root}: not a GraspNet tree (no scenes/ folder)")

    # ------------------------------------------------------------------ inventory
    def scene_ids(self) -> list[int]:
        """Scene ids present on disk, sorted."""
        out = []
        for p in (self.root / "scenes").iterdir():
            if p.is_dir() and p.name.startswith("scene_") and p.name[6:].isascii() and p.name[6:].isdigit():
                out.append(int(p.name[6:]))
        return sorted(out)

    def view_ids(self, scene: int, camera: str) -> list[int]:
        """Annotation ids with an XML file for this scene and camera, sorted."""
        folder = _camera_dir(self.root, scene, camera) / "annotations"
        if not folder.is_dir():
            raise SourceDataError(f"{folder}: annotations folder is missing (scene {scene}, camera {camera})")
        return sorted(int(p.stem) for p in folder.glob("*.xml") if p.stem.isascii() and p.stem.isdigit())

    def object_ids(self, scene: int) -> list[int]:
        """``object_id_list.txt``: the scene's object ids (0-based), in file order."""
        path = _scene_dir(self.root, scene) / "object_id_list.txt"
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise SourceDataError(f"{path}: object list is missing (scene {scene})") from None
        try:
            return [int(line) for line in text.split()]
        except ValueError as exc:
            raise SourceDataError(f"{path}: not a list of integer object ids ({exc})") from exc

    # ------------------------------------------------------------------ cameras
    def intrinsics(self, scene: int, camera: str) -> CameraIntrinsics:
        """``camK.npy`` of the scene and camera (falls back to the preset if the file is absent)."""
        path = _camera_dir(self.root, scene, camera) / "camK.npy"
        if not path.exists():
            log.warning("%s missing: using the %s preset intrinsics", path, camera)
            return CameraIntrinsics.preset(camera)
        k = CameraIntrinsics.from_camk(path, name=camera)
        return k

    def camera_poses(self, scene: int, camera: str) -> npt.NDArray[np.float64]:
        """``camera_poses.npy``: (256, 4, 4) pose of the camera at each view w.r.t. view 0."""
        path = _camera_dir(self.root, scene, camera) / "camera_poses.npy"
        poses = _load_npy(path, "camera poses")
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise SourceDataError(f"{path}: camera poses must have shape (views, 4, 4), got {poses.shape}")
        return poses.astype(np.float64)

    def scoring_files(self, scene: int, camera: str, object_ids: Sequence[int]) -> list[Path]:
        """The files a scene's scoring ground truth is read from: the camera's annotation XMLs,
        ``camera_poses.npy``, ``cam0_wrt_table.npy`` and each object's model files (for cache keys)."""
        folder = _camera_dir(self.root, scene, camera)
        files = sorted((folder / "annotations").glob("*.xml"))
        files += [folder / "camera_poses.npy", folder / "cam0_wrt_table.npy"]
        for object_id in object_ids:
            model = _model_dir(self.root, int(object_id))
            files += [model / "nontextured.ply", model / "textured.obj", model / "textured.sdf"]
        return files

    def cam0_wrt_table(self, scene: int, camera: str) -> npt.NDArray[np.float64]:
        """``cam0_wrt_table.npy``: (4, 4) pose of the view-0 camera in the table frame."""
        path = _camera_dir(self.root, scene, camera) / "cam0_wrt_table.npy"
        pose = _load_npy(path, "table pose")
        if pose.shape != (4, 4):
            raise SourceDataError(f"{path}: must be 4x4, got {pose.shape}")
        return pose.astype(np.float64)

    def table_pose(self, scene: int, camera: str, view: int) -> npt.NDArray[np.float64]:
        """Table frame → camera frame of a view: ``inv(cam0_wrt_table · camera_poses[view])``."""
        poses = self.camera_poses(scene, camera)
        if not 0 <= view < len(poses):
            raise SourceDataError(f"scene {scene} {camera}: view {view} out of range [0, {len(poses)})")
        return rigid_inverse(self.cam0_wrt_table(scene, camera) @ poses[view])

    # ------------------------------------------------------------------ images
    def _image_path(self, scene: int, camera: str, view: int, kind: str, ext: str = "png") -> Path:
        return _camera_dir(self.root, scene, camera) / kind / f"{view:04d}.{ext}"

    def image_bytes(self, scene: int, camera: str, view: int, kind: str) -> bytes:
        """The encoded file of a view's ``rgb``, ``depth`` or ``label`` image, as stored."""
        if kind not in ("rgb", "depth", "label"):
            raise SourceDataError(f"unknown image kind {kind!r}; expected rgb, depth or label")
        path = self._image_path(scene, camera, view, kind)
        try:
            return path.read_bytes()
        except FileNotFoundError:
            raise SourceDataError(f"{path}: {kind} image is missing") from None

    def camera_to_table(self, scene: int, camera: str) -> npt.NDArray[np.float64]:
        """(views, 4, 4) camera → table pose of every view: ``cam0_wrt_table · camera_poses[i]``."""
        return self.cam0_wrt_table(scene, camera)[None] @ self.camera_poses(scene, camera)

    def rgb(self, scene: int, camera: str, view: int) -> npt.NDArray[np.uint8]:
        """(H, W, 3) uint8 RGB image."""
        img = _read_png(self._image_path(scene, camera, view, "rgb"), "RGB")
        if img.ndim != 3 or img.shape[2] < 3:
            raise SourceDataError(f"{self._image_path(scene, camera, view, 'rgb')}: not an RGB image ({img.shape})")
        return np.ascontiguousarray(img[:, :, :3])

    def depth(self, scene: int, camera: str, view: int) -> npt.NDArray[np.uint16]:
        """(H, W) uint16 depth in the camera's depth units (millimetres); 0 = no reading."""
        path = self._image_path(scene, camera, view, "depth")
        img = _read_png(path, "depth")
        if img.ndim != 2 or not np.issubdtype(img.dtype, np.integer):
            raise SourceDataError(f"{path}: depth must be a 16-bit single-channel PNG, got {img.shape} {img.dtype}")
        return img.astype(np.uint16)

    def label(self, scene: int, camera: str, view: int) -> npt.NDArray[np.uint8]:
        """(H, W) segmentation: 0 = background, ``object_id + 1`` for objects."""
        path = self._image_path(scene, camera, view, "label")
        img = _read_png(path, "label")
        if img.ndim != 2:
            raise SourceDataError(f"{path}: label must be single-channel, got {img.shape}")
        return img

    def meta(self, scene: int, camera: str, view: int) -> dict[str, npt.NDArray[Any]]:
        """``meta/NNNN.mat``: ``poses`` (3, 4, k), ``cls_indexes`` (1, k) 1-based ids,
        ``intrinsic_matrix`` (3, 3), ``factor_depth`` (1, 1)."""
        import scipy.io

        path = self._image_path(scene, camera, view, "meta", "mat")
        try:
            data = scipy.io.loadmat(path)
        except FileNotFoundError:
            raise SourceDataError(f"{path}: meta file is missing") from None
        except (ValueError, OSError) as exc:
            raise SourceDataError(f"{path}: cannot read meta file ({exc})") from exc
        return {k: v for k, v in data.items() if not k.startswith("__")}

    def annotation(self, scene: int, camera: str, view: int) -> ViewAnnotation:
        """Object ids and poses (object → camera of this view) from ``annotations/NNNN.xml``."""
        key = (scene, camera, view)
        if key not in self._annotation_cache:
            self._annotation_cache[key] = read_annotation_xml(
                self._image_path(scene, camera, view, "annotations", "xml")
            )
        return self._annotation_cache[key]

    # ------------------------------------------------------------------ models
    def model(self, object_id: int) -> ObjectModel:
        """``textured.obj`` mesh and ``nontextured.ply`` points of an object."""
        folder = _model_dir(self.root, object_id)
        vertices, faces = _read_obj(folder / "textured.obj")
        return ObjectModel(object_id, vertices, faces, _read_ply_points(folder / "nontextured.ply"))

    def model_sdf(self, object_id: int) -> Any:
        """``textured.sdf`` as a :class:`~graspnet_planar.scoring.sdf.SignedDistanceField`."""
        from graspnet_planar.scoring.sdf import SignedDistanceField

        return SignedDistanceField.read(_model_dir(self.root, object_id) / "textured.sdf", cache=self.cache)

    # ------------------------------------------------------------------ labels
    def grasp_labels(self, object_id: int) -> GraspLabels:
        """One object's dense labels (``grasp_label/XXX_labels.npz``), loaded on demand."""
        path = self.root / "grasp_label" / f"{object_id:03d}_labels.npz"
        try:
            with np.load(path, allow_pickle=False) as npz:
                missing = {"points", "offsets", "scores", "collision"} - set(npz.files)
                if missing:
                    raise SourceDataError(f"{path}: missing arrays {sorted(missing)}")
                labels = GraspLabels(
                    points=npz["points"].astype(np.float32),
                    offsets=npz["offsets"].astype(np.float32, copy=False),
                    scores=npz["scores"].astype(np.float32, copy=False),
                    collision=npz["collision"].astype(bool, copy=False),
                )
        except FileNotFoundError:
            raise SourceDataError(f"{path}: grasp labels of object {object_id} are missing") from None
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise SourceDataError(f"{path}: cannot read grasp labels ({exc})") from exc
        except SourceDataError as exc:
            raise SourceDataError(f"{path}: {exc}") from exc
        return labels

    def collision_labels(self, scene: int) -> Iterator[npt.NDArray[np.bool_]]:
        """The scene's collision masks (``arr_0 … arr_{k−1}``, one per object in XML order), one at a time."""
        path = self.root / "collision_label" / f"scene_{scene:04d}" / "collision_labels.npz"
        try:
            with np.load(path, allow_pickle=False) as npz:
                names = sorted((n for n in npz.files if n.startswith("arr_")), key=lambda n: int(n[4:]))
                for name in names:
                    yield npz[name].astype(bool, copy=False)
        except FileNotFoundError:
            raise SourceDataError(f"{path}: collision labels of scene {scene} are missing") from None
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise SourceDataError(f"{path}: cannot read collision labels ({exc})") from exc

    def view_grasps(
        self,
        scene: int,
        camera: str,
        view: int,
        *,
        friction_threshold: float = DEFAULT_FRICTION_THRESHOLD,
        objects: Sequence[int] | None = None,
    ) -> Iterator[Grasps6D]:
        """A view's positive 6-DoF labels in its camera frame, one object at a time.

        Equivalent to graspnetAPI's ``loadGrasp(scene, view, '6d', camera, fric_coef_thresh=…)``
        split per object (concatenate for the whole view). Objects are read in the XML's order;
        collision label ``i`` belongs to the XML's object ``i``.

        Parameters
        ----------
        objects : sequence of int, optional
            Only these object ids.
        """
        ann = self.annotation(scene, camera, view)
        collisions = self.collision_labels(scene)
        for i, (object_id, pose) in enumerate(zip(ann.object_ids.tolist(), ann.poses, strict=True)):
            try:
                scene_collision = next(collisions)
            except StopIteration:
                raise SourceDataError(
                    f"scene {scene}: collision_labels.npz has {i} arrays, but view {view} ({camera}) lists "
                    f"{len(ann.object_ids)} objects"
                ) from None
            if objects is not None and object_id not in objects:
                continue
            labels = self.grasp_labels(object_id)
            try:
                yield label_grasps(
                    labels, pose, object_id, friction_threshold=friction_threshold, scene_collision=scene_collision
                )
            except SourceDataError as exc:
                raise SourceDataError(f"scene {scene}, {camera} view {view}: {exc}") from exc


# ----------------------------------------------------------------------------- writer
@dataclass
class GraspNetWriter:
    """Writes the GraspNet-1Billion layout, file by file (each file written to a temporary name
    and renamed, so an interrupted write never leaves a complete-looking broken file).

    Parameters
    ----------
    root : path
        Created if missing.
    """

    root: Path

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        (self.root / "scenes").mkdir(parents=True, exist_ok=True)

    def object_list(self, scene: int, object_ids: Sequence[int]) -> None:
        """``scenes/scene_XXXX/object_id_list.txt``."""
        path = _scene_dir(self.root, scene) / "object_id_list.txt"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(f"{int(i)}\n" for i in object_ids))

    def camera(
        self,
        scene: int,
        camera: str,
        intrinsics: CameraIntrinsics,
        camera_poses: npt.NDArray[np.float64],
        cam0_wrt_table: npt.NDArray[np.float64],
    ) -> None:
        """``camK.npy``, ``camera_poses.npy`` (views, 4, 4) and ``cam0_wrt_table.npy``."""
        folder = _camera_dir(self.root, scene, camera)
        _save_npy(folder / "camK.npy", intrinsics.matrix)
        _save_npy(folder / "camera_poses.npy", np.asarray(camera_poses, dtype=np.float64))
        _save_npy(folder / "cam0_wrt_table.npy", np.asarray(cam0_wrt_table, dtype=np.float64))

    def rs_wrt_kn(self, scene: int, poses: npt.NDArray[np.float64]) -> None:
        """``rs_wrt_kn.npy``: (views, 4, 4) RealSense pose w.r.t. the Kinect at each view."""
        _save_npy(_scene_dir(self.root, scene) / "rs_wrt_kn.npy", np.asarray(poses, dtype=np.float64))

    def view(
        self,
        scene: int,
        camera: str,
        view: int,
        *,
        rgb: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.uint16],
        label: npt.NDArray[np.uint8],
        object_ids: Sequence[int],
        poses: npt.NDArray[np.float64],
        intrinsics: CameraIntrinsics,
    ) -> None:
        """One view: RGB, depth, label PNGs, the meta ``.mat`` and the annotation XML.

        ``poses`` are object → camera of this view, (k, 4, 4), in the order of ``object_ids``.
        """
        folder = _camera_dir(self.root, scene, camera)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise SourceDataError(f"scene {scene} {camera} view {view}: rgb must be (H, W, 3) uint8")
        if depth.dtype != np.uint16 or depth.ndim != 2:
            raise SourceDataError(f"scene {scene} {camera} view {view}: depth must be (H, W) uint16")
        _write_png(folder / "rgb" / f"{view:04d}.png", rgb)
        _write_png(folder / "depth" / f"{view:04d}.png", depth)
        _write_png(folder / "label" / f"{view:04d}.png", label.astype(np.uint8))
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        _save_mat(
            folder / "meta" / f"{view:04d}.mat",
            {
                "poses": np.transpose(poses[:, :3, :4], (1, 2, 0)).astype(np.float32),
                "cls_indexes": (np.asarray(object_ids, dtype=np.int64) + 1).reshape(1, -1),
                "intrinsic_matrix": intrinsics.matrix,
                "factor_depth": np.array([[intrinsics.depth_scale]]),
            },
        )
        write_annotation_xml(folder / "annotations" / f"{view:04d}.xml", object_ids, poses)

    def model(
        self,
        object_id: int,
        vertices: npt.NDArray[np.float64],
        faces: npt.NDArray[np.int64],
        sdf: Any,
        *,
        cloud_mesh: tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]] | None = None,
    ) -> None:
        """``models/XXX/{textured.obj, nontextured.ply, textured.sdf}``.

        ``textured.obj`` holds the mesh (``vertices``, ``faces``). graspnetAPI reads
        ``nontextured.ply``'s vertices as the model point cloud (voxelised to 8 mm), so give
        ``cloud_mesh``: the same surface densely tessellated (a vertex every few mm). Without it
        the PLY holds the OBJ's mesh.
        """
        folder = _model_dir(self.root, object_id)
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        _write_obj(folder / "textured.obj", v, f)
        pv, pf = (v, f) if cloud_mesh is None else cloud_mesh
        _write_ply(folder / "nontextured.ply", np.asarray(pv, dtype=np.float64), np.asarray(pf, dtype=np.int64))
        sdf.write(folder / "textured.sdf")

    def grasp_labels(self, object_id: int, labels: GraspLabels) -> None:
        """``grasp_label/XXX_labels.npz`` (compressed)."""
        _save_npz(
            self.root / "grasp_label" / f"{object_id:03d}_labels.npz",
            {
                "points": labels.points,
                "offsets": labels.offsets,
                "scores": labels.scores,
                "collision": labels.collision,
            },
        )

    def collision_labels(self, scene: int, masks: Sequence[npt.NDArray[np.bool_]]) -> None:
        """``collision_label/scene_XXXX/collision_labels.npz`` with ``arr_i`` per object (XML order)."""
        _save_npz(
            self.root / "collision_label" / f"scene_{scene:04d}" / "collision_labels.npz",
            {f"arr_{i}": np.asarray(m, dtype=bool) for i, m in enumerate(masks)},
        )
