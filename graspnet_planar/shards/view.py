"""One view of a shard (:class:`ShardView`) and the byte layout of its messages (schema versions 1 and 2).

Everything a reader without this package needs is in ``docs/shards.md``; the constants here are the
single source of that layout: topics, message encodings, channel metadata and array dtypes.
"""

from __future__ import annotations

import io
import json
import re
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.errors import GeometryError, GraspnetPlanarError, SourceDataError
from graspnet_planar.grasps import PlanarGrasps

__all__ = ["READABLE_SCHEMA_VERSIONS", "SCHEMA_VERSION", "ShardView", "shard_name"]

#: Version of the shard layout the writer writes; readers refuse versions they do not know.
SCHEMA_VERSION = 2
#: Versions :class:`~graspnet_planar.shards.ShardReader` reads.
READABLE_SCHEMA_VERSIONS = (1, 2)

PNG_ENCODING = "x-png"  # schema 1: message data = one complete PNG file
ARRAY_ENCODING = "x-ndarray"  # message data = raw C-order array bytes, dtype/shape in channel metadata
CAMERA_INFO_ENCODING = "json"
PROTOBUF_ENCODING = "protobuf"  # schema 2: foxglove.* protobuf messages, schema = FileDescriptorSet

#: (n, 8) float64 grasp columns and (n, 2) int64 grasp columns, in storage order.
GRASP_FLOAT_COLUMNS = ("u", "v", "d", "w", "h", "theta", "score", "friction_coefficient")
GRASP_FLOAT_UNITS = ("px", "px", "m", "px", "px", "rad", "1", "1")
GRASP_INT_COLUMNS = ("object_id", "source_index")

#: topic -> (dtype, shape with -1 for the per-view length, channel metadata beyond dtype/shape)
ARRAY_TOPICS: dict[str, tuple[str, tuple[int, ...], dict[str, str]]] = {
    "/camera_pose": ("<f8", (4, 4), {"frame": "camera -> table", "units": "m"}),
    "/objects/ids": ("<i8", (-1,), {"description": "GraspNet object ids, one per object in the view"}),
    "/objects/poses": ("<f8", (-1, 4, 4), {"frame": "object -> camera", "units": "m"}),
    "/grasps/float": (
        "<f8",
        (-1, len(GRASP_FLOAT_COLUMNS)),
        {"columns": json.dumps(GRASP_FLOAT_COLUMNS), "units": json.dumps(GRASP_FLOAT_UNITS)},
    ),
    "/grasps/int": ("<i8", (-1, len(GRASP_INT_COLUMNS)), {"columns": json.dumps(GRASP_INT_COLUMNS)}),
}
PNG_TOPICS: dict[str, dict[str, str]] = {
    "/rgb": {"format": "png", "description": "RGB image, the PNG file as read from the dataset (8-bit RGB/RGBA)"},
    "/depth": {"format": "png", "description": "depth image, 16-bit grayscale PNG, depth_scale units per metre"},
}
CAMERA_INFO_TOPIC = "/camera_info"
CAMERA_INFO_KEYS = ("fx", "fy", "cx", "cy", "width", "height", "depth_scale", "name")
CAMERA_INFO_SCHEMA = {
    "title": "graspnet_planar.CameraIntrinsics",
    "type": "object",
    "properties": {
        **{k: {"type": "number"} for k in ("fx", "fy", "cx", "cy", "depth_scale")},
        "width": {"type": "integer"},
        "height": {"type": "integer"},
        "name": {"type": "string"},
    },
    "required": list(CAMERA_INFO_KEYS),
}
#: Schema 2: topic -> (foxglove protobuf message type, channel metadata). ``/rgb`` and ``/depth`` carry
#: the same PNG bytes as schema 1's ``x-png`` messages, wrapped in ``foxglove.CompressedImage``; the
#: other four are drawn from the view's arrays (readers that want numbers use the arrays).
FOXGLOVE_TOPICS: dict[str, tuple[str, dict[str, str]]] = {
    "/rgb": ("foxglove.CompressedImage", {"description": PNG_TOPICS["/rgb"]["description"]}),
    "/depth": ("foxglove.CompressedImage", {"description": PNG_TOPICS["/depth"]["description"]}),
    "/camera_calibration": (
        "foxglove.CameraCalibration",
        {"description": "the intrinsics of /camera_info, no distortion"},
    ),
    "/tf": (
        "foxglove.FrameTransforms",
        {"description": "table -> camera (the camera pose) and camera -> object_<id> (the object poses)"},
    ),
    "/grasps/annotations": (
        "foxglove.ImageAnnotations",
        {"description": "per drawn grasp, in row order: outline (LINE_LOOP) and jaws (LINE_LIST), coloured by score"},
    ),
    "/grasps/grippers": (
        "foxglove.SceneUpdate",
        {"description": "per drawn grasp, entity grasp_<row>: GripperSpec() fingers and palm as cubes, by score"},
    ),
}
#: Default number of labels a schema-2 view draws (annotations and grippers): its best-scored ones
#: (:func:`graspnet_planar.shards.foxglove.drawn_rows`). A full-density view holds ~46k labels; drawing
#: them all would add ~8.5 MB and ~0.6 s per view.
DRAWN_GRASPS = 2000
#: Schema 2's channels drawn from the others: written in a view's second chunk, which readers of the
#: values (ShardReader) never decompress; Foxglove reads both.
DRAWN_TOPICS = ("/camera_calibration", "/tf", "/grasps/annotations", "/grasps/grippers")
#: Messages of one view, in the order the writer logs them, per schema version.
TOPICS_BY_VERSION: dict[int, tuple[str, ...]] = {
    1: (CAMERA_INFO_TOPIC, *ARRAY_TOPICS, *PNG_TOPICS),
    2: (CAMERA_INFO_TOPIC, *ARRAY_TOPICS, *FOXGLOVE_TOPICS),
}

_CAMERA_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def shard_name(scene: int, camera: str) -> str:
    """The file name of the shard of one scene and one camera: ``scene_XXXX_<camera>.mcap``."""
    return f"scene_{check_scene(scene):04d}_{check_camera(camera)}.mcap"


def check_scene(scene: object) -> int:
    if isinstance(scene, bool) or not isinstance(scene, (int, np.integer)) or int(scene) < 0:
        raise GraspnetPlanarError(f"scene must be a non-negative int, got {scene!r}")
    return int(scene)


def check_camera(camera: object) -> str:
    if not isinstance(camera, str) or not _CAMERA_NAME.match(camera):
        raise GraspnetPlanarError(f"camera must be a name of letters, digits, '_' and '-', got {camera!r}")
    return camera


def png_header(data: bytes) -> tuple[int, int, int, int]:
    """``(width, height, bit_depth, color_type)`` from a PNG's IHDR chunk, without decoding it."""
    if len(data) < 33 or data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise SourceDataError("not a PNG file (bad signature or no IHDR chunk)")
    width, height, bit_depth, color_type = struct.unpack(">IIBB", data[16:26])
    return width, height, bit_depth, color_type


def _checked_array(array: npt.ArrayLike, dtype: type, shape: tuple[int, ...], what: str) -> npt.NDArray[Any]:
    arr: npt.NDArray[Any] = np.array(array, dtype=dtype, copy=True)
    if arr.size == 0 and shape[0] == -1:
        arr = arr.reshape((0, *shape[1:]))
    if arr.ndim != len(shape) or any(s not in (-1, a) for s, a in zip(shape, arr.shape, strict=True)):
        want = "(" + ", ".join("k" if s == -1 else str(s) for s in shape) + ")"
        raise GeometryError(f"ShardView.{what} must have shape {want}, got {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise GeometryError(f"ShardView.{what} holds NaN or infinity")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ShardView:
    """One RGB-D view of a scene with its planar grasp labels, as a shard stores it.

    Attributes
    ----------
    scene : int
        GraspNet scene id.
    camera : str
        Camera name (``"realsense"``, ``"kinect"``...).
    view : int
        View (annotation) id within the scene, 0..255 for GraspNet.
    rgb_png, depth_png : bytes
        The PNG files exactly as on disk: 8-bit RGB (or RGBA) and 16-bit grayscale depth in
        ``intrinsics.depth_scale`` units per metre (0 = no reading). Both must be
        ``intrinsics.width × intrinsics.height``.
    intrinsics : CameraIntrinsics
        Pinhole intrinsics of this view.
    camera_pose : (4, 4) float64
        Camera → table transform, metres.
    object_ids : (k,) int64
        Objects in the view.
    object_poses : (k, 4, 4) float64
        Object → camera transforms, metres, in the order of ``object_ids``.
    grasps : PlanarGrasps
        The view's planar grasp labels (may be empty).
    """

    scene: int
    camera: str
    view: int
    rgb_png: bytes
    depth_png: bytes
    intrinsics: CameraIntrinsics
    camera_pose: npt.NDArray[np.float64]
    object_ids: npt.NDArray[np.int64]
    object_poses: npt.NDArray[np.float64]
    grasps: PlanarGrasps

    def __post_init__(self) -> None:
        check_scene(self.scene)
        check_camera(self.camera)
        if isinstance(self.view, bool) or not isinstance(self.view, (int, np.integer)) or not 0 <= self.view < 2**32:
            raise GraspnetPlanarError(f"view must be an int in [0, 2**32), got {self.view!r}")
        object.__setattr__(self, "scene", int(self.scene))
        object.__setattr__(self, "view", int(self.view))
        if not isinstance(self.intrinsics, CameraIntrinsics):
            raise GraspnetPlanarError(f"ShardView.intrinsics must be CameraIntrinsics, got {type(self.intrinsics)}")
        if not isinstance(self.grasps, PlanarGrasps):
            raise GraspnetPlanarError(f"ShardView.grasps must be PlanarGrasps, got {type(self.grasps)}")
        size = (int(self.intrinsics.width), int(self.intrinsics.height))
        for name, kinds in (("rgb_png", {(8, 2), (8, 6)}), ("depth_png", {(16, 0)})):
            data = getattr(self, name)
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise GraspnetPlanarError(f"ShardView.{name} must be bytes, got {type(data)}")
            data = bytes(data)
            object.__setattr__(self, name, data)
            try:
                width, height, bit_depth, color_type = png_header(data)
            except SourceDataError as exc:
                raise SourceDataError(f"{self._where()}: {name}: {exc}") from None
            if (bit_depth, color_type) not in kinds:
                want = "8-bit RGB or RGBA" if name == "rgb_png" else "16-bit grayscale"
                raise SourceDataError(
                    f"{self._where()}: {name} must be a {want} PNG, got bit depth {bit_depth}, color type {color_type}"
                )
            if (width, height) != size:
                raise SourceDataError(
                    f"{self._where()}: {name} is {width}x{height} but the intrinsics say {size[0]}x{size[1]}"
                )
        object.__setattr__(self, "camera_pose", _checked_array(self.camera_pose, np.float64, (4, 4), "camera_pose"))
        object.__setattr__(self, "object_ids", _checked_array(self.object_ids, np.int64, (-1,), "object_ids"))
        poses = _checked_array(self.object_poses, np.float64, (-1, 4, 4), "object_poses")
        object.__setattr__(self, "object_poses", poses)
        if poses.shape[0] != self.object_ids.shape[0]:
            raise GeometryError(
                f"{self._where()}: {self.object_ids.shape[0]} object ids but {poses.shape[0]} object poses"
            )

    def _where(self) -> str:
        return f"scene {self.scene} {self.camera} view {self.view}"

    def rgb(self) -> npt.NDArray[np.uint8]:
        """(H, W, 3) uint8 RGB image decoded from :attr:`rgb_png` (an alpha channel is dropped)."""
        return np.ascontiguousarray(self._decode("rgb_png")[..., :3], dtype=np.uint8)

    def depth(self) -> npt.NDArray[np.uint16]:
        """(H, W) uint16 depth image in ``intrinsics.depth_scale`` units per metre; 0 = no reading."""
        return self._decode("depth_png").astype(np.uint16)

    def _decode(self, name: str) -> npt.NDArray[Any]:
        from PIL import Image

        try:
            with Image.open(io.BytesIO(getattr(self, name)), formats=["PNG"]) as img:
                img.load()
                if name == "rgb_png" and img.mode not in ("RGB", "RGBA"):
                    return np.asarray(img.convert("RGB"))
                return np.asarray(img)
        except (OSError, ValueError, SyntaxError) as exc:
            raise SourceDataError(f"{self._where()}: cannot decode {name}: {exc}") from exc


# ----------------------------------------------------------------------------- message codec
def check_schema_version(version: object) -> int:
    if version not in READABLE_SCHEMA_VERSIONS or isinstance(version, bool):
        raise GraspnetPlanarError(f"shard schema version must be one of {READABLE_SCHEMA_VERSIONS}, got {version!r}")
    return int(version)  # type: ignore[call-overload]


def view_log_time(view: int, version: int = SCHEMA_VERSION) -> int:
    """MCAP log time of a view's messages: the view id (schema 1), ``view × 10⁹`` ns (schema 2, one second apart)."""
    from graspnet_planar.shards.foxglove import view_log_time as foxglove_time

    return int(view) if version == 1 else foxglove_time(view)


def topic_encoding(topic: str, version: int = SCHEMA_VERSION) -> str:
    """The message encoding of ``topic`` in a shard of schema ``version``."""
    if topic == CAMERA_INFO_TOPIC:
        return CAMERA_INFO_ENCODING
    if topic in ARRAY_TOPICS:
        return ARRAY_ENCODING
    return PNG_ENCODING if version == 1 else PROTOBUF_ENCODING


def foxglove_class(type_name: str) -> Any:
    """The generated protobuf class of a ``foxglove.*`` message type (``foxglove-schemas-protobuf``)."""
    import importlib

    name = type_name.removeprefix("foxglove.")
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)


def channel_metadata(topic: str, version: int = SCHEMA_VERSION) -> dict[str, str]:
    """The channel metadata the writer registers for ``topic``."""
    if version == 2 and topic in FOXGLOVE_TOPICS:
        return dict(FOXGLOVE_TOPICS[topic][1])
    if topic in PNG_TOPICS:
        return dict(PNG_TOPICS[topic])
    if topic == CAMERA_INFO_TOPIC:
        return {"description": "pinhole intrinsics, image size and depth units of the view"}
    dtype, shape, extra = ARRAY_TOPICS[topic]
    return {"dtype": dtype, "shape": json.dumps(list(shape)), "order": "C", **extra}


def encode_view(
    view: ShardView, version: int = SCHEMA_VERSION, max_drawn_grasps: int | None = DRAWN_GRASPS
) -> dict[str, bytes]:
    """``{topic: message bytes}`` of one view in schema ``version`` (schema 2 draws the
    ``max_drawn_grasps`` best-scored labels, all if None)."""
    k = view.intrinsics
    info = {
        "fx": float(k.fx),
        "fy": float(k.fy),
        "cx": float(k.cx),
        "cy": float(k.cy),
        "width": int(k.width),
        "height": int(k.height),
        "depth_scale": float(k.depth_scale),
        "name": str(k.name),
    }
    g = view.grasps.fields()
    arrays = {
        "/camera_pose": view.camera_pose,
        "/objects/ids": view.object_ids,
        "/objects/poses": view.object_poses,
        "/grasps/float": np.stack([g[c] for c in GRASP_FLOAT_COLUMNS], axis=1).reshape(-1, len(GRASP_FLOAT_COLUMNS)),
        "/grasps/int": np.stack([g[c] for c in GRASP_INT_COLUMNS], axis=1).reshape(-1, len(GRASP_INT_COLUMNS)),
    }
    out = {CAMERA_INFO_TOPIC: json.dumps(info, allow_nan=False).encode()}
    for topic, arr in arrays.items():
        out[topic] = np.ascontiguousarray(arr, dtype=ARRAY_TOPICS[topic][0]).tobytes()
    if version == 1:
        out["/rgb"] = view.rgb_png
        out["/depth"] = view.depth_png
        return out
    from graspnet_planar.shards import foxglove

    out["/rgb"] = foxglove.compressed_image(view.rgb_png, view.view).SerializeToString()
    out["/depth"] = foxglove.compressed_image(view.depth_png, view.view).SerializeToString()
    out.update(foxglove.drawn_messages(view, max_grasps=max_drawn_grasps))
    return out


def _png_of_compressed_image(topic: str, data: bytes) -> bytes:
    """The PNG bytes of a schema-2 ``foxglove.CompressedImage`` message."""
    from google.protobuf.message import DecodeError

    try:
        message = foxglove_class("foxglove.CompressedImage").FromString(data)
    except DecodeError as exc:
        raise SourceDataError(f"{topic}: not a foxglove.CompressedImage message ({exc})") from exc
    if message.format != "png":
        raise SourceDataError(f"{topic}: image format {message.format!r}, expected 'png'")
    return bytes(message.data)


def _decode_array(topic: str, data: bytes) -> npt.NDArray[Any]:
    dtype, shape, _ = ARRAY_TOPICS[topic]
    row = int(np.prod([s for s in shape if s != -1])) * np.dtype(dtype).itemsize
    if len(data) % row or (-1 not in shape and len(data) != row):
        raise SourceDataError(f"{topic}: {len(data)} bytes is not a whole number of {shape} {dtype} rows")
    return np.frombuffer(data, dtype=dtype).reshape(shape).astype(dtype[1:], copy=False)


def decode_view(
    scene: int, camera: str, view: int, messages: dict[str, bytes], version: int = SCHEMA_VERSION
) -> ShardView:
    """The :class:`ShardView` of one view's ``{topic: message bytes}`` (inverse of :func:`encode_view`).

    Schema 2's drawn channels (:data:`DRAWN_TOPICS`) are not needed: the view's values come from
    ``/camera_info``, the arrays and the PNG bytes (the reader checks that the drawn channels exist)."""
    missing = [t for t in TOPICS_BY_VERSION[version] if t not in messages and t not in DRAWN_TOPICS]
    if missing:
        raise SourceDataError(f"view {view} lacks the message(s) {missing}")
    try:
        info = json.loads(messages[CAMERA_INFO_TOPIC])
        if not isinstance(info, dict) or set(CAMERA_INFO_KEYS) - set(info):
            raise SourceDataError(f"{CAMERA_INFO_TOPIC}: expected a JSON object with keys {list(CAMERA_INFO_KEYS)}")
        intrinsics = CameraIntrinsics(**{key: info[key] for key in CAMERA_INFO_KEYS})
        arrays = {topic: _decode_array(topic, messages[topic]) for topic in ARRAY_TOPICS}
        floats, ints = arrays["/grasps/float"], arrays["/grasps/int"]
        if floats.shape[0] != ints.shape[0]:
            raise SourceDataError(f"/grasps/float has {floats.shape[0]} rows but /grasps/int has {ints.shape[0]}")
        columns = dict(zip(GRASP_FLOAT_COLUMNS, floats.T, strict=True))
        columns.update(zip(GRASP_INT_COLUMNS, ints.T, strict=True))
        images = {t: messages[t] for t in PNG_TOPICS}
        if version == 2:
            images = {t: _png_of_compressed_image(t, data) for t, data in images.items()}
        return ShardView(
            scene=scene,
            camera=camera,
            view=view,
            rgb_png=images["/rgb"],
            depth_png=images["/depth"],
            intrinsics=intrinsics,
            camera_pose=arrays["/camera_pose"],
            object_ids=arrays["/objects/ids"],
            object_poses=arrays["/objects/poses"],
            grasps=PlanarGrasps(**columns),
        )
    except SourceDataError as exc:
        raise SourceDataError(f"view {view}: {exc}") from exc
    except (GraspnetPlanarError, ValueError, TypeError) as exc:
        raise SourceDataError(f"view {view}: malformed view: {type(exc).__name__}: {exc}") from exc
