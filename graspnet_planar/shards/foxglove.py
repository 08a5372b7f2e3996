"""Foxglove messages of a view (shard schema 2, and the viewer files of ``show --mcap`` and ``bench score
--explain``): images, calibration, transforms, grasp rectangles as image annotations, grippers as 3-D boxes.

Every builder returns a message of the standard ``foxglove.*`` protobuf schemas
(``foxglove-schemas-protobuf``), so Foxglove's Image and 3D panels draw them and any reader decodes them
with the schemas embedded in the file (``mcap-protobuf-support``'s decoder). Conventions that differ
between the project and Foxglove are converted here and nowhere else:

* **Pixels.** The project's pixel origin is the centre of the top-left pixel; Foxglove's image
  annotations put the origin at that pixel's top-left *corner*. An annotation point is therefore
  ``(u + 0.5, v + 0.5)``: see :data:`ANNOTATION_PIXEL_OFFSET`.
* **Quaternions.** :func:`graspnet_planar.geometry.matrix_to_quaternion` gives ``(w, x, y, z)``;
  ``foxglove.Quaternion`` has fields ``x, y, z, w``.
* **Time.** A view's messages are logged at ``view × VIEW_PERIOD_NS`` (one second apart), and every
  message's ``timestamp`` is that time, so Foxglove's timeline steps through the views and the Image
  panel pairs each image with its annotations.

Frames: ``table`` (root, z up), ``camera`` (OpenCV: x right, y down, z forward — the frame Foxglove's
``CameraCalibration`` assumes), ``object_<id>`` (the mesh frame of GraspNet object ``id``).
The protobuf packages are imported when a builder runs, never at import time.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.errors import GraspnetPlanarError, OutputError
from graspnet_planar.fileio import AtomicFile
from graspnet_planar.grasps import Grasps6D, PlanarGrasps
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.shards.view import DRAWN_GRASPS, ShardView

__all__ = [
    "ANNOTATION_PIXEL_OFFSET",
    "CAMERA_FRAME",
    "DRAWN_GRASPS",
    "GRIPPER_PARTS",
    "TABLE_FRAME",
    "VIEW_PERIOD_NS",
    "FoxgloveFile",
    "camera_calibration",
    "compressed_image",
    "drawn_messages",
    "drawn_rows",
    "frame_transforms",
    "gripper_scene_update",
    "object_frame",
    "raw_depth_image",
    "rectangle_annotations",
    "view_log_time",
    "write_view_file",
]

#: Log time between two consecutive view ids, nanoseconds (one second: Foxglove plays a view per second).
VIEW_PERIOD_NS = 1_000_000_000
#: Added to project pixel coordinates (origin = top-left pixel's centre) to get Foxglove annotation
#: coordinates (origin = top-left pixel's top-left corner).
ANNOTATION_PIXEL_OFFSET = 0.5
TABLE_FRAME = "table"
CAMERA_FRAME = "camera"
#: The boxes of :meth:`GripperSpec.boxes` drawn for a grasp, in this order (one cube each).
GRIPPER_PARTS = ("left_finger", "right_finger", "palm")
#: Stroke widths of the rectangle outlines and of the jaws, pixels.
OUTLINE_THICKNESS = 1.0
JAW_THICKNESS = 3.0


def object_frame(object_id: int) -> str:
    """Frame id of GraspNet object ``object_id``: ``object_<id>``."""
    return f"object_{int(object_id)}"


def view_log_time(view: int) -> int:
    """MCAP log time of view ``view``'s messages, nanoseconds."""
    return int(view) * VIEW_PERIOD_NS


def _timestamp(view: int) -> Any:
    from google.protobuf.timestamp_pb2 import Timestamp

    seconds, nanos = divmod(view_log_time(view), 1_000_000_000)
    return Timestamp(seconds=seconds, nanos=nanos)


def _rgba(colors: npt.ArrayLike, alpha: float = 1.0) -> list[Any]:
    """foxglove.Color messages from (n, 3) uint8 (or (n, 4) uint8 with alpha) colours."""
    from foxglove_schemas_protobuf.Color_pb2 import Color

    c = np.asarray(colors, dtype=np.float64)
    c = (c.reshape(0, 3) if c.size == 0 else c.reshape(-1, c.shape[-1])) / 255.0
    if c.shape[1] == 3:
        c = np.concatenate([c, np.full((len(c), 1), alpha)], axis=1)
    return [Color(r=r, g=g, b=b, a=a) for r, g, b, a in c.tolist()]


def compressed_image(png: bytes, view: int, frame_id: str = CAMERA_FRAME) -> Any:
    """``foxglove.CompressedImage`` of a PNG file (``format = "png"``, ``data`` = the file's bytes)."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    return CompressedImage(timestamp=_timestamp(view), frame_id=frame_id, data=png, format="png")


def raw_depth_image(depth: npt.NDArray[np.uint16], view: int, frame_id: str = CAMERA_FRAME) -> Any:
    """``foxglove.RawImage`` of an (H, W) uint16 depth image (``16UC1``, little-endian rows)."""
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    d = np.ascontiguousarray(depth, dtype="<u2")
    height, width = d.shape
    return RawImage(
        timestamp=_timestamp(view),
        frame_id=frame_id,
        width=width,
        height=height,
        encoding="16UC1",
        step=2 * width,
        data=d.tobytes(),
    )


def camera_calibration(intrinsics: CameraIntrinsics, view: int) -> Any:
    """``foxglove.CameraCalibration`` of a pinhole camera without distortion (``plumb_bob``, D = 0)."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

    k = intrinsics
    fx, fy, cx, cy = float(k.fx), float(k.fy), float(k.cx), float(k.cy)
    return CameraCalibration(
        timestamp=_timestamp(view),
        frame_id=CAMERA_FRAME,
        width=int(k.width),
        height=int(k.height),
        distortion_model="plumb_bob",
        D=[0.0] * 5,
        K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )


def _pose_parts(transforms: npt.NDArray[np.float64]) -> tuple[list[Any], list[Any]]:
    """foxglove Vector3/Point3-compatible translations and Quaternions of (n, 4, 4) rigid transforms."""
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    from graspnet_planar.geometry.rotations import matrix_to_quaternion

    t = np.asarray(transforms, dtype=np.float64).reshape(-1, 4, 4)
    quaternions = matrix_to_quaternion(t[:, :3, :3]).reshape(-1, 4)
    translations = [Vector3(x=x, y=y, z=z) for x, y, z in t[:, :3, 3].tolist()]
    rotations = [Quaternion(x=x, y=y, z=z, w=w) for w, x, y, z in quaternions.tolist()]
    return translations, rotations


def frame_transforms(
    camera_pose: npt.NDArray[np.float64],
    object_ids: npt.NDArray[np.int64],
    object_poses: npt.NDArray[np.float64],
    view: int,
) -> Any:
    """``foxglove.FrameTransforms``: ``table → camera`` (the camera's pose in the table frame) and
    ``camera → object_<id>`` for each object (its pose in the camera frame)."""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    poses = np.concatenate([np.asarray(camera_pose, np.float64)[None], np.asarray(object_poses, np.float64)])
    translations, rotations = _pose_parts(poses.reshape(-1, 4, 4))
    parents = [TABLE_FRAME] + [CAMERA_FRAME] * len(object_ids)
    children = [CAMERA_FRAME] + [object_frame(i) for i in np.asarray(object_ids).tolist()]
    stamp = _timestamp(view)
    return FrameTransforms(
        transforms=[
            FrameTransform(timestamp=stamp, parent_frame_id=p, child_frame_id=c, translation=t, rotation=r)
            for p, c, t, r in zip(parents, children, translations, rotations, strict=True)
        ]
    )


# ----------------------------------------------------------------------------- batch wire encoding
# Thousands of grasps per view make thousands of small messages; building them one protobuf object at
# a time costs ~0.3 ms per grasp in Python. The repeated parts (annotations, scene entities) are
# therefore written straight in the protobuf wire format, one numpy row per grasp, with every field
# present (proto3 readers accept explicit zeros), and appended to the serialised rest of the message
# (concatenated protobuf messages merge, repeated fields append). tests/shards/test_foxglove.py checks
# the bytes against messages built field by field with the protobuf library.
_FIXED64, _LEN, _VARINT = 1, 2, 0


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _const(n: int, data: bytes) -> npt.NDArray[np.uint8]:
    """(n, len(data)) uint8 rows all equal to ``data``."""
    return np.broadcast_to(np.frombuffer(data, np.uint8), (n, len(data)))


def _doubles(columns: dict[int, npt.ArrayLike], n: int) -> npt.NDArray[np.uint8]:
    """(n, 9·k) uint8: for each ``field number -> (n,) values``, the tag byte and the little-endian double."""
    dtype = np.dtype([(f"f{i}", [("tag", "u1"), ("value", "<f8")]) for i in range(len(columns))])
    rows = np.empty(n, dtype)
    for i, (field, values) in enumerate(columns.items()):
        rows[f"f{i}"]["tag"] = field << 3 | _FIXED64
        rows[f"f{i}"]["value"] = values
    return rows.view(np.uint8).reshape(n, dtype.itemsize)


def _embedded(field: int, payload: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """(n, L + header) uint8: each row of ``payload`` as length-delimited field ``field``."""
    head = _varint(field << 3 | _LEN) + _varint(payload.shape[1])
    return np.concatenate([_const(payload.shape[0], head), payload], axis=1)


def _rgba_columns(colors: npt.ArrayLike, n: int, alpha: float) -> npt.NDArray[np.uint8]:
    """foxglove.Color payloads (r, g, b, a in [0, 1]) of (n, 3) or (n, 4) uint8 colours."""
    c = np.asarray(colors, dtype=np.float64).reshape(n, -1) / 255.0
    a = c[:, 3] if c.shape[1] == 4 else np.full(n, alpha)
    return _doubles({1: c[:, 0], 2: c[:, 1], 3: c[:, 2], 4: a}, n)


def _points_annotation(
    kind: int, points: npt.NDArray[np.float64], color: npt.NDArray[np.uint8], thickness: float
) -> npt.NDArray[np.uint8]:
    """foxglove.PointsAnnotation payloads: (n, k, 2) points, one colour per row, one thickness."""
    n = points.shape[0]
    parts = [_const(n, _varint(2 << 3 | _VARINT) + _varint(kind))]
    parts += [_embedded(3, _doubles({1: points[:, j, 0], 2: points[:, j, 1]}, n)) for j in range(points.shape[1])]
    parts += [_embedded(4, color), _doubles({7: np.full(n, thickness)}, n)]
    return np.concatenate(parts, axis=1)


def quaternions_xyzw(rotation: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Unit quaternions ``(x, y, z, w)`` (Foxglove's order) of rotation matrices.

    :func:`graspnet_planar.geometry.matrix_to_quaternion` (the one quaternion routine), reordered.

    Parameters
    ----------
    rotation : (n, 3, 3) float

    Returns
    -------
    (n, 4) float64
    """
    from graspnet_planar.geometry.rotations import matrix_to_quaternion

    return matrix_to_quaternion(np.asarray(rotation, dtype=np.float64).reshape(-1, 3, 3))[:, [1, 2, 3, 0]]


def rectangle_annotations(
    grasps: PlanarGrasps,
    view: int,
    colors: npt.ArrayLike | None = None,
    texts: list[str] | None = None,
) -> bytes:
    """Serialised ``foxglove.ImageAnnotations`` of planar grasps.

    Per grasp, in label order: its rectangle outline (a ``LINE_LOOP`` of the four
    :meth:`PlanarGrasps.corners`, 1 px), then its two jaws (a ``LINE_LIST`` of the sides 1–2 and 3–0,
    3 px), in Foxglove pixel coordinates (``corner + 0.5``).

    Parameters
    ----------
    grasps : PlanarGrasps
    view : int
    colors : (n, 3) uint8, optional
        Per-grasp colours; default :func:`graspnet_planar.visualize.score_colors` of the scores.
    texts : list of str, optional
        One label per grasp, drawn at its centre (used by the score explanation); empty ones are skipped.
    """
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.Point2_pb2 import Point2
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
    from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation

    from graspnet_planar.visualize import score_colors

    n = len(grasps)
    rgb = score_colors(grasps.score) if colors is None else np.asarray(colors)
    labels: list[Any] = []
    if texts is not None:
        centre = grasps.center + ANNOTATION_PIXEL_OFFSET
        labels = [
            TextAnnotation(position=Point2(x=x, y=y), text=t, font_size=12.0, text_color=c)
            for (x, y), t, c in zip(centre.tolist(), texts, _rgba(rgb), strict=True)
            if t
        ]
    head = ImageAnnotations(timestamp=_timestamp(view), texts=labels).SerializeToString()
    if n == 0:
        return head
    corners = grasps.corners() + ANNOTATION_PIXEL_OFFSET
    color = _rgba_columns(rgb, n, 1.0)
    outline = _points_annotation(PointsAnnotation.LINE_LOOP, corners, color, OUTLINE_THICKNESS)
    jaws = _points_annotation(PointsAnnotation.LINE_LIST, corners[:, [1, 2, 3, 0]], color, JAW_THICKNESS)
    rows = np.concatenate([_embedded(2, outline), _embedded(2, jaws)], axis=1)
    return head + np.ascontiguousarray(rows).tobytes()


def gripper_scene_update(
    grasps: Grasps6D,
    view: int,
    colors: npt.ArrayLike,
    *,
    gripper: GripperSpec | None = None,
    prefix: str = "grasp",
    numbers: npt.ArrayLike | None = None,
    metadata: list[dict[str, str]] | None = None,
    alpha: float = 0.6,
) -> bytes:
    """Serialised ``foxglove.SceneUpdate`` drawing each 6-DoF grasp as the cubes of :data:`GRIPPER_PARTS`.

    The cubes are :meth:`GripperSpec.boxes` (for the grasps' widths and depths) placed by each
    grasp's rotation and translation, in the grasps' frame (``camera``). The update first deletes
    every entity of the previous view, then adds one entity ``<prefix>_<number>`` per grasp (``number``
    = its position, or ``numbers[i]``) holding the three cubes.

    Parameters
    ----------
    grasps : Grasps6D
        In the camera frame.
    view : int
    colors : (n, 3) uint8
        Per-grasp colours (alpha ``alpha``).
    gripper : GripperSpec, optional
        The gripper drawn; default ``GripperSpec()``.
    numbers : (n,) int, optional
        Entity numbers (e.g. label rows); default ``0 … n−1``.
    metadata : list of dict, optional
        Per-grasp key/values, shown when an entity is selected.
    """
    from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    n = len(grasps)
    stamp = _timestamp(view)
    head = SceneUpdate(deletions=[SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletion.ALL)])
    if n == 0:
        return head.SerializeToString()
    spec = GripperSpec() if gripper is None else gripper
    boxes = spec.boxes(grasps.width, grasps.depth)
    q = quaternions_xyzw(grasps.rotation)
    orientation = _embedded(2, _doubles({1: q[:, 0], 2: q[:, 1], 3: q[:, 2], 4: q[:, 3]}, n))
    color = _embedded(3, _rgba_columns(colors, n, alpha))
    cubes = []
    for part in GRIPPER_PARTS:
        centre = np.einsum("nij,nj->ni", grasps.rotation, boxes[part].center) + grasps.translation
        size = 2.0 * boxes[part].half_extent
        position = _embedded(1, _doubles({1: centre[:, 0], 2: centre[:, 1], 3: centre[:, 2]}, n))
        pose = _embedded(1, np.concatenate([position, orientation], axis=1))
        extent = _embedded(2, _doubles({1: size[:, 0], 2: size[:, 1], 3: size[:, 2]}, n))
        cubes.append(_embedded(8, np.concatenate([pose, extent, color], axis=1)))
    cube_rows = np.ascontiguousarray(np.concatenate(cubes, axis=1))
    common = SceneEntity(timestamp=stamp, frame_id=CAMERA_FRAME).SerializeToString()
    ids = range(n) if numbers is None else np.asarray(numbers, dtype=np.int64).reshape(n).tolist()
    entities = []
    for i, number in enumerate(ids):
        extra = b""
        if metadata is not None:
            extra = b"".join(
                b"\x32" + _varint(len(kv)) + kv
                for kv in (KeyValuePair(key=k, value=v).SerializeToString() for k, v in metadata[i].items())
            )
        name = f"{prefix}_{number}".encode()
        body = common + b"\x1a" + _varint(len(name)) + name + extra + cube_rows[i].tobytes()
        entities.append(b"\x12" + _varint(len(body)) + body)
    return head.SerializeToString() + b"".join(entities)


# ----------------------------------------------------------------------------- a view's drawings, viewer files
def drawn_rows(score: npt.ArrayLike, max_grasps: int | None) -> npt.NDArray[np.int64]:
    """The label rows a view draws: all, or the ``max_grasps`` best scores (ties: lower row first), in row order."""
    s = np.asarray(score, dtype=np.float64).reshape(-1)
    if max_grasps is None or len(s) <= max_grasps:
        return np.arange(len(s), dtype=np.int64)
    return np.sort(np.argsort(-s, kind="stable")[:max_grasps]).astype(np.int64)


def drawn_messages(
    view: ShardView, gripper: GripperSpec | None = None, max_grasps: int | None = DRAWN_GRASPS
) -> dict[str, bytes]:
    """Serialised calibration, transforms, rectangle annotations and grippers of a shard view (the
    channels of :data:`graspnet_planar.shards.view.DRAWN_TOPICS`), label colours by score; the
    rectangles and grippers are those of :func:`drawn_rows` (entity ``grasp_<row>``)."""
    from graspnet_planar.conversions import planar_to_grasps6d
    from graspnet_planar.visualize import score_colors

    rows = drawn_rows(view.grasps.score, max_grasps)
    grasps = view.grasps[rows]
    return {
        "/camera_calibration": camera_calibration(view.intrinsics, view.view).SerializeToString(),
        "/tf": frame_transforms(view.camera_pose, view.object_ids, view.object_poses, view.view).SerializeToString(),
        "/grasps/annotations": rectangle_annotations(grasps, view.view),
        "/grasps/grippers": gripper_scene_update(
            planar_to_grasps6d(grasps, view.intrinsics),
            view.view,
            score_colors(grasps.score),
            gripper=gripper,
            numbers=rows,
        ),
    }


class FoxgloveFile:
    """An MCAP file of ``foxglove.*`` (and JSON-schema) messages for looking at, written atomically.

    Not a shard: no shard metadata, one chunk per :meth:`write` batch. Channels are registered on first
    use, with the protobuf schema of their message type (``mcap_protobuf.schema.register_schema``).

    Parameters
    ----------
    path : path-like
        The file; bytes go to ``<path>.tmp`` and are renamed on :meth:`close`.
    metadata : dict of str to str, optional
        A ``graspnet_planar.viewer`` metadata record (what the file shows).
    """

    def __init__(self, path: str | os.PathLike[str], metadata: dict[str, str] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        from graspnet_planar import __version__

        self.path = Path(path)
        self._out = AtomicFile(self.path)
        self.tmp_path = self._out.tmp_path
        self._writer = Writer(self._out.file, chunk_size=32 * 2**20, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"graspnet-planar/{__version__}")
        if metadata:
            self._writer.add_metadata("graspnet_planar.viewer", metadata)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}

    def __enter__(self) -> FoxgloveFile:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _channel(self, topic: str, type_name: str) -> int:
        if topic in self._channels:
            channel, known = self._channels[topic]
            if known != type_name:
                raise GraspnetPlanarError(f"{self.path}: topic {topic} holds {known}, not {type_name}")
            return channel
        if not type_name.startswith("foxglove."):
            raise GraspnetPlanarError(f"{self.path}: {type_name} is not a foxglove.* type (JSON: use write_json)")
        if type_name not in self._schemas:
            from mcap_protobuf.schema import register_schema

            from graspnet_planar.shards.view import foxglove_class

            self._schemas[type_name] = register_schema(self._writer, foxglove_class(type_name))
        channel = self._writer.register_channel(topic, "protobuf", self._schemas[type_name], {})
        self._channels[topic] = (channel, type_name)
        return channel

    def write(self, topic: str, type_name: str, data: bytes | Any, log_time: int) -> None:
        """Log one message: ``data`` is a protobuf message or its serialised bytes of ``type_name``."""
        payload = data if isinstance(data, bytes) else data.SerializeToString()
        channel = self._channel(topic, type_name)
        self._writer.add_message(channel, log_time=log_time, publish_time=log_time, sequence=0, data=payload)

    def write_json(self, topic: str, schema: dict[str, Any], value: dict[str, Any], log_time: int) -> None:
        """Log one JSON message on a ``jsonschema`` channel (registered with ``schema`` on first use)."""
        if topic not in self._channels:
            title = str(schema.get("title", topic))
            schema_id = self._writer.register_schema(title, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = (self._writer.register_channel(topic, "json", schema_id, {}), f"json:{title}")
        channel = self._channels[topic][0]
        data = json.dumps(value, allow_nan=False).encode()
        self._writer.add_message(channel, log_time=log_time, publish_time=log_time, sequence=0, data=data)

    def flush(self) -> None:
        """Close the current chunk."""
        self._writer.flush()

    def close(self) -> Path:
        """Finish, fsync and rename the file into place; returns its path."""
        if self._out.file.closed:
            return self.path
        try:
            self._writer.finish()
            self._out.commit()
        except OSError as exc:
            self.abort()
            raise OutputError(f"{self.tmp_path}: cannot finish ({exc.strerror or exc})") from exc
        return self.path

    def abort(self) -> None:
        """Discard the file."""
        self._out.discard()


def write_view_file(path: str | os.PathLike[str], view: ShardView) -> Path:
    """A Foxglove file of one shard view: ``/rgb`` (CompressedImage), ``/depth`` (RawImage 16UC1, which
    Foxglove colour-maps), and the drawn channels of a schema-2 shard, at log time ``view × 1 s``."""
    t = view_log_time(view.view)
    meta = {"scene": str(view.scene), "camera": view.camera, "view": str(view.view), "what": "shard view"}
    with FoxgloveFile(path, meta) as out:
        out.write("/rgb", "foxglove.CompressedImage", compressed_image(view.rgb_png, view.view), t)
        out.write("/depth", "foxglove.RawImage", raw_depth_image(view.depth(), view.view), t)
        types = {"/camera_calibration": "foxglove.CameraCalibration", "/tf": "foxglove.FrameTransforms"}
        types |= {"/grasps/annotations": "foxglove.ImageAnnotations", "/grasps/grippers": "foxglove.SceneUpdate"}
        for topic, data in drawn_messages(view).items():
            out.write(topic, types[topic], data, t)
    return Path(path)
