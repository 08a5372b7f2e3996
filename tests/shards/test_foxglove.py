"""Shard schema 2: every channel decodes with the standard Foxglove protobuf schemas (read with
``mcap-protobuf-support``'s decoder and the schemas embedded in the file, no project code on the
reading side), frame ids, image/annotation agreement, gripper boxes, and schema 1 still reads."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from graspnet_planar import CameraIntrinsics, PlanarGrasps
from graspnet_planar.errors import GraspnetPlanarError
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.shards import (
    ShardReader,
    ShardSummary,
    ShardView,
    ShardWriter,
    read_manifest,
    shard_name,
    verify_shards,
    write_manifest,
)

SCENE, CAMERA = 3, "kinect"
K = CameraIntrinsics(55.5, 56.25, 31.7, 23.2, 64, 48, 1000.0, "kinect")
GOLDEN = Path(__file__).parent / "data" / "schema1"
SECOND = 10**9
#: what docs/shards.md promises, typed here rather than read from the package
FOXGLOVE_TYPES = {
    "/rgb": "foxglove.CompressedImage",
    "/depth": "foxglove.CompressedImage",
    "/camera_calibration": "foxglove.CameraCalibration",
    "/tf": "foxglove.FrameTransforms",
    "/grasps/annotations": "foxglove.ImageAnnotations",
    "/grasps/grippers": "foxglove.SceneUpdate",
}
ARRAYS = ("/camera_pose", "/objects/ids", "/objects/poses", "/grasps/float", "/grasps/int")


def png_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def rotation(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.linalg.det(q)  # proper rotation


def rigid(rng: np.random.Generator) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rotation(rng), rng.normal(size=3)
    return t


def make_view(rng: np.random.Generator, view: int, n: int, k: int) -> ShardView:
    mu = rng.choice([0.2, 0.4, 1.2, -1.0], n)
    score = 1.1 - mu
    if n >= 2:
        score[:2] = [1.0, 0.0]  # the ends of the colour scale: red and blue
    grasps = PlanarGrasps(
        u=rng.uniform(12, 52, n),
        v=rng.uniform(12, 36, n),
        d=rng.uniform(0.3, 0.9, n),
        w=rng.uniform(3, 20, n),
        h=rng.uniform(2, 8, n),
        theta=rng.uniform(-np.pi / 2, np.pi / 2, n),
        score=score,
        friction_coefficient=mu,
        object_id=rng.integers(0, 88, n),
        source_index=rng.integers(0, 10**6, n),
    )
    return ShardView(
        scene=SCENE,
        camera=CAMERA,
        view=view,
        rgb_png=png_bytes(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)),
        depth_png=png_bytes(rng.integers(0, 3000, (48, 64), dtype=np.uint16)),
        intrinsics=K,
        camera_pose=rigid(rng),
        object_ids=rng.choice(88, k, replace=False),
        object_poses=np.array([rigid(rng) for _ in range(k)]).reshape(k, 4, 4),
        grasps=grasps,
    )


@pytest.fixture
def views(rng: np.random.Generator) -> list[ShardView]:
    return [make_view(rng, 2, 9, 3), make_view(rng, 5, 0, 0), make_view(rng, 7, 4, 1)]


def write(out: Path, views: list[ShardView], schema_version: int | None = None) -> ShardSummary:
    with ShardWriter(
        out / shard_name(SCENE, CAMERA),
        scene=SCENE,
        camera=CAMERA,
        metadata={"config_hash": "h"},
        schema_version=schema_version,
    ) as writer:
        for view in views:
            writer.write_view(view)
    assert writer.summary is not None
    return writer.summary


# ----------------------------------------------------------------------------- independent geometry
def quaternion_matrix(q: Any) -> np.ndarray:
    """Rotation matrix of a foxglove.Quaternion (x, y, z, w), the textbook formula."""
    x, y, z, w = q.x, q.y, q.z, q.w
    assert abs(x * x + y * y + z * z + w * w - 1) < 1e-9
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def label_corners(u: float, v: float, w: float, h: float, theta: float) -> np.ndarray:
    """(4, 2) rectangle corners in project pixels: jaw opening w along (cos θ, sin θ), finger size h across."""
    along = np.array([np.cos(theta), np.sin(theta)]) * w / 2
    across = np.array([-np.sin(theta), np.cos(theta)]) * h / 2
    c = np.array([u, v])
    return np.array([c - along - across, c + along - across, c + along + across, c - along + across])


def label_pixels(u: float, v: float, w: float, h: float, theta: float, shape: tuple[int, int]) -> np.ndarray:
    """Pixels whose centre (project coordinates: pixel (i, j) is centred at (i, j)) is inside the label."""
    jj, ii = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    du, dv = ii - u, jj - v
    along = du * np.cos(theta) + dv * np.sin(theta)
    across = -du * np.sin(theta) + dv * np.cos(theta)
    return (np.abs(along) <= w / 2) & (np.abs(across) <= h / 2)


def polygon_pixels(points: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Pixels whose centre is inside a convex polygon given in Foxglove image coordinates, where
    pixel (i, j) covers [i, i + 1) × [j, j + 1) and so is centred at (i + 0.5, j + 0.5)."""
    jj, ii = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    px, py = ii + 0.5, jj + 0.5
    signs = []
    for a, b in zip(points, np.roll(points, -1, axis=0), strict=True):
        signs.append((b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0]))
    s = np.stack(signs)
    return np.all(s >= 0, axis=0) | np.all(s <= 0, axis=0)


# ----------------------------------------------------------------------------- reading side: mcap + mcap_protobuf
def decode_shard(path: Path) -> tuple[dict[str, dict[str, str]], dict[int, dict[str, Any]], dict[str, str]]:
    """{record: metadata}, {view: {topic: decoded}}, {topic: schema name} with mcap, numpy and mcap_protobuf."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    factory = DecoderFactory()
    out: dict[int, dict[str, Any]] = {}
    schemas: dict[str, str] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages():
            view, rest = divmod(message.log_time, SECOND)
            assert rest == 0 and message.publish_time == message.log_time and message.sequence == view
            if channel.message_encoding == "protobuf":
                assert schema is not None and schema.encoding == "protobuf"
                decoder = factory.decoder_for(channel.message_encoding, schema)
                assert decoder is not None
                value: Any = decoder(message.data)
                schemas[channel.topic] = schema.name
                assert type(value).DESCRIPTOR.full_name == schema.name
            elif channel.message_encoding == "x-ndarray":
                md = channel.metadata
                value = np.frombuffer(message.data, md["dtype"]).reshape(json.loads(md["shape"]))
            else:
                assert channel.message_encoding == "json"
                value = json.loads(message.data)
            assert channel.topic not in out.setdefault(view, {})
            out[view][channel.topic] = value
    return meta, out, schemas


def test_every_channel_decodes_with_the_foxglove_schemas(tmp_path: Path, views: list[ShardView]) -> None:
    shard = write(tmp_path, views)
    meta, decoded, schemas = decode_shard(shard.path)
    assert meta["graspnet_planar.shard"]["schema_version"] == "2"
    assert schemas == FOXGLOVE_TYPES
    assert sorted(decoded) == [2, 5, 7]
    spec = GripperSpec()
    for want in views:
        msgs = decoded[want.view]
        assert sorted(msgs) == sorted(["/camera_info", *ARRAYS, *FOXGLOVE_TYPES])
        stamp = (want.view, 0)

        # images: the PNG files themselves, in the camera frame
        for topic, png in (("/rgb", want.rgb_png), ("/depth", want.depth_png)):
            image = msgs[topic]
            assert (image.format, image.frame_id, image.data == png) == ("png", "camera", True)
            assert (image.timestamp.seconds, image.timestamp.nanos) == stamp

        # calibration
        cal = msgs["/camera_calibration"]
        assert (cal.frame_id, cal.width, cal.height, cal.distortion_model) == ("camera", 64, 48, "plumb_bob")
        assert list(cal.K) == [K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1] and list(cal.D) == [0] * 5
        assert list(cal.P) == [K.fx, 0, K.cx, 0, 0, K.fy, K.cy, 0, 0, 0, 1, 0]
        assert (cal.timestamp.seconds, cal.timestamp.nanos) == stamp

        # transforms: table -> camera, camera -> object_<id>
        tf = msgs["/tf"].transforms
        frames = [(t.parent_frame_id, t.child_frame_id) for t in tf]
        assert frames == [("table", "camera")] + [("camera", f"object_{i}") for i in want.object_ids]
        for t, pose in zip(tf, [want.camera_pose, *want.object_poses], strict=True):
            np.testing.assert_allclose([t.translation.x, t.translation.y, t.translation.z], pose[:3, 3], atol=1e-12)
            np.testing.assert_allclose(quaternion_matrix(t.rotation), pose[:3, :3], atol=1e-9)
            assert t.timestamp.seconds == want.view

        # the exact arrays are still there, raw
        g = want.grasps
        np.testing.assert_array_equal(msgs["/grasps/float"][:, 0], g.u)
        np.testing.assert_array_equal(msgs["/objects/poses"], want.object_poses)

        # annotations: outline loop then jaws per grasp, in label order, corner + 0.5
        ann = msgs["/grasps/annotations"]
        assert (ann.timestamp.seconds, ann.timestamp.nanos) == stamp
        assert len(ann.points) == 2 * len(g) and len(ann.texts) == 0
        for i in range(len(g)):
            outline, jaws = ann.points[2 * i], ann.points[2 * i + 1]
            assert (outline.type, jaws.type) == (2, 4)  # LINE_LOOP, LINE_LIST
            corners = label_corners(g.u[i], g.v[i], g.w[i], g.h[i], g.theta[i])
            got = np.array([[p.x, p.y] for p in outline.points])
            np.testing.assert_allclose(got - 0.5, corners, atol=1e-9)
            got_jaws = np.array([[p.x, p.y] for p in jaws.points]) - 0.5
            np.testing.assert_allclose(got_jaws, corners[[1, 2, 3, 0]], atol=1e-9)
            assert outline.outline_color == jaws.outline_color and outline.thickness < jaws.thickness
        if len(g) >= 2:  # score 1 is red, score 0 blue (graspnet_planar.visualize.score_colors)
            c1, c0 = ann.points[0].outline_color, ann.points[2].outline_color
            assert (c1.r, c1.g, c1.b, c1.a) == (1, 0, 0, 1) and (c0.r, c0.g, c0.b, c0.a) == (0, 0, 1, 1)

        # grippers: one entity per grasp, fingers and palm of GripperSpec() placed by the 6-DoF grasp
        update = msgs["/grasps/grippers"]
        assert [d.type for d in update.deletions] == [1]  # ALL: the previous view's grippers go away
        assert [e.id for e in update.entities] == [f"grasp_{i}" for i in range(len(g))]
        for i, entity in enumerate(update.entities):
            assert entity.frame_id == "camera" and entity.timestamp.seconds == want.view
            assert len(entity.cubes) == 3
            fingertip = np.array([(g.u[i] - K.cx) * g.d[i] / K.fx, (g.v[i] - K.cy) * g.d[i] / K.fy, g.d[i]])
            approach, closing = np.array([0, 0, 1.0]), np.array([np.cos(g.theta[i]), np.sin(g.theta[i]), 0])
            grasp_point = fingertip - spec.grasp_depth * approach
            width = g.w[i] * g.d[i] / K.fx
            finger_x = (spec.grasp_depth - spec.finger_base) / 2  # along the approach, from the grasp point
            side = width / 2 + spec.finger_thickness / 2
            finger_size = [spec.grasp_depth + spec.finger_base, spec.finger_thickness, spec.finger_height]
            want_cubes = [
                (grasp_point + finger_x * approach - side * closing, finger_size),
                (grasp_point + finger_x * approach + side * closing, finger_size),
                (
                    grasp_point - (spec.finger_base + spec.palm_thickness / 2) * approach,
                    [spec.palm_thickness, width + 2 * spec.finger_thickness, spec.finger_height],
                ),
            ]
            for cube, (centre, size) in zip(entity.cubes, want_cubes, strict=True):
                p = cube.pose.position
                np.testing.assert_allclose([p.x, p.y, p.z], centre, atol=1e-12)
                np.testing.assert_allclose([cube.size.x, cube.size.y, cube.size.z], size, atol=1e-12)
                r = quaternion_matrix(cube.pose.orientation)
                np.testing.assert_allclose(r[:, 0], approach, atol=1e-9)  # the box's x = approach
                np.testing.assert_allclose(r[:, 1], closing, atol=1e-9)  # its y = closing axis
                assert cube.color == entity.cubes[0].color


def test_annotation_rectangles_land_on_the_label_pixels(tmp_path: Path, rng: np.random.Generator) -> None:
    """Rasterising the annotation polygon the way an image viewer does (pixel (i, j) centred at
    (i + ½, j + ½)) gives the pixels of the label rectangle (pixel (i, j) centred at (i, j))."""
    view = make_view(rng, 0, 60, 1)
    shard = write(tmp_path, [view])
    _, decoded, _ = decode_shard(shard.path)
    ann = decoded[0]["/grasps/annotations"]
    g = view.grasps
    shifted_differs = 0
    for i in range(len(g)):
        points = np.array([[p.x, p.y] for p in ann.points[2 * i].points])
        want = label_pixels(g.u[i], g.v[i], g.w[i], g.h[i], g.theta[i], (48, 64))
        assert want.sum() > 0
        np.testing.assert_array_equal(polygon_pixels(points, (48, 64)), want, err_msg=f"grasp {i}")
        # the half-pixel matters: the same points read with the project's origin miss pixels
        shifted_differs += int(np.any(polygon_pixels(points - 0.5, (48, 64)) != polygon_pixels(points, (48, 64))))
    assert shifted_differs > len(g) // 2


def test_schema_2_round_trips_and_stores_each_png_once(tmp_path: Path, views: list[ShardView]) -> None:
    from mcap.reader import make_reader

    shard = write(tmp_path, views)
    assert shard.schema_version == 2
    with ShardReader(shard.path) as reader:
        assert reader.schema_version == 2 and reader.view_ids() == [2, 5, 7]
        got = [reader.read_view(k) for k in (7, 2, 5)]
    by_id = {v.view: v for v in views}
    for g in got:
        w = by_id[g.view]
        assert (g.rgb_png, g.depth_png, g.intrinsics) == (w.rgb_png, w.depth_png, w.intrinsics)
        for name in ("camera_pose", "object_ids", "object_poses"):
            np.testing.assert_array_equal(getattr(g, name), getattr(w, name))
        assert g.grasps == w.grasps
    with open(shard.path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            view = by_id[message.log_time // SECOND]
            assert (view.rgb_png in message.data) == (channel.topic == "/rgb")
            assert (view.depth_png in message.data) == (channel.topic == "/depth")
            if channel.topic in ("/rgb", "/depth"):
                assert len(message.data) - len(view.rgb_png if channel.topic == "/rgb" else view.depth_png) < 40


def test_a_view_without_grasps_or_objects_has_empty_drawings(tmp_path: Path, views: list[ShardView]) -> None:
    _, decoded, _ = decode_shard(write(tmp_path, views).path)
    empty = decoded[5]
    assert len(empty["/grasps/annotations"].points) == 0
    assert len(empty["/grasps/grippers"].entities) == 0 and len(empty["/grasps/grippers"].deletions) == 1
    assert [t.child_frame_id for t in empty["/tf"].transforms] == ["camera"]


# ----------------------------------------------------------------------------- the fast wire encoding
def reference_annotations(grasps: PlanarGrasps, view: int, colors: np.ndarray, texts: list[str] | None) -> Any:
    """The same message built field by field with the protobuf library (the slow obvious way)."""
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.Point2_pb2 import Point2
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
    from google.protobuf.timestamp_pb2 import Timestamp

    msg = ImageAnnotations(timestamp=Timestamp(seconds=view))
    for i in range(len(grasps)):
        c = label_corners(grasps.u[i], grasps.v[i], grasps.w[i], grasps.h[i], grasps.theta[i]) + 0.5
        r, g, b = (colors[i] / 255.0).tolist()
        color = Color(r=r, g=g, b=b, a=1.0)
        pts = [Point2(x=x, y=y) for x, y in c.tolist()]
        msg.points.add(type=PointsAnnotation.LINE_LOOP, points=pts, outline_color=color, thickness=1.0)
        msg.points.add(
            type=PointsAnnotation.LINE_LIST, points=[pts[1], pts[2], pts[3], pts[0]], outline_color=color, thickness=3.0
        )
        if texts is not None:
            msg.texts.add(
                position=Point2(x=grasps.u[i] + 0.5, y=grasps.v[i] + 0.5),
                text=texts[i],
                font_size=12.0,
                text_color=color,
            )
    return msg


def test_wire_encoded_annotations_equal_the_library_built_message(rng: np.random.Generator) -> None:
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

    from graspnet_planar.shards.foxglove import rectangle_annotations

    view = make_view(rng, 11, 25, 0)
    colors = rng.integers(0, 256, (25, 3)).astype(np.uint8)
    for texts in (None, [f"#{i}" for i in range(25)]):
        fast = ImageAnnotations.FromString(rectangle_annotations(view.grasps, 11, colors, texts))
        want = reference_annotations(view.grasps, 11, colors, texts)
        assert len(fast.points) == 50
        for a, b in zip(fast.points, want.points, strict=True):  # corners agree to rounding, the rest exactly
            assert (a.type, a.thickness, a.outline_color) == (b.type, b.thickness, b.outline_color)
            np.testing.assert_allclose([[p.x, p.y] for p in a.points], [[p.x, p.y] for p in b.points], atol=1e-9)
        assert list(fast.texts) == list(want.texts) and fast.timestamp == want.timestamp


def test_wire_encoded_scene_update_equals_the_library_built_message(rng: np.random.Generator) -> None:
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
    from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from google.protobuf.timestamp_pb2 import Timestamp

    from graspnet_planar.geometry.rotations import matrix_to_quaternion
    from graspnet_planar.grasps import Grasps6D
    from graspnet_planar.shards.foxglove import gripper_scene_update

    n = 12
    spec = GripperSpec.graspnet_baseline_detector()  # a non-default gripper goes through too
    grasps = Grasps6D(
        rotation=np.stack([rotation(rng) for _ in range(n)]),
        translation=rng.normal(size=(n, 3)),
        width=rng.uniform(0.01, 0.1, n),
        height=np.full(n, 0.02),
        depth=rng.uniform(0.01, 0.04, n),
    )
    colors = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    metadata = [{"verdict": "colliding", "score": f"{i / 10:.1f}"} for i in range(n)]
    fast = SceneUpdate.FromString(
        gripper_scene_update(grasps, 4, colors, gripper=spec, prefix="sub", metadata=metadata, alpha=0.5)
    )
    stamp = Timestamp(seconds=4)
    want = SceneUpdate(deletions=[SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletion.ALL)])
    boxes = spec.boxes(grasps.width, grasps.depth)
    for i in range(n):
        w, x, y, z = matrix_to_quaternion(grasps.rotation[i])
        r, g, b = (colors[i] / 255.0).tolist()
        entity = want.entities.add(
            timestamp=stamp,
            frame_id="camera",
            id=f"sub_{i}",
            metadata=[KeyValuePair(key=k, value=v) for k, v in metadata[i].items()],
        )
        for part in ("left_finger", "right_finger", "palm"):
            c = grasps.rotation[i] @ boxes[part].center[i] + grasps.translation[i]
            s = 2 * boxes[part].half_extent[i]
            entity.cubes.append(
                CubePrimitive(
                    pose=Pose(position=Vector3(x=c[0], y=c[1], z=c[2]), orientation=Quaternion(x=x, y=y, z=z, w=w)),
                    size=Vector3(x=s[0], y=s[1], z=s[2]),
                    color=Color(r=r, g=g, b=b, a=0.5),
                )
            )
    assert fast.deletions == want.deletions and len(fast.entities) == n
    for a, b in zip(fast.entities, want.entities, strict=True):
        assert (a.id, a.frame_id, a.timestamp, list(a.metadata)) == (b.id, b.frame_id, b.timestamp, list(b.metadata))
        for ca, cb in zip(a.cubes, b.cubes, strict=True):
            assert (ca.size, ca.color) == (cb.size, cb.color)
            pa, pb = ca.pose.position, cb.pose.position
            np.testing.assert_allclose([pa.x, pa.y, pa.z], [pb.x, pb.y, pb.z], atol=1e-12)
            qa, qb = ca.pose.orientation, cb.pose.orientation
            dot = qa.x * qb.x + qa.y * qb.y + qa.z * qb.z + qa.w * qb.w
            assert abs(abs(dot) - 1) < 1e-12  # the same rotation (q and -q)


def test_quaternions_are_in_foxglove_order() -> None:
    """(x, y, z, w); the routine itself is tested against a reference loop in tests/test_geometry.py."""
    from graspnet_planar.shards.foxglove import quaternions_xyzw

    rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # 90° about z
    np.testing.assert_allclose(quaternions_xyzw(rz[None]), [[0, 0, np.sqrt(0.5), np.sqrt(0.5)]], atol=1e-15)


# ----------------------------------------------------------------------------- schema 1 still reads
def test_the_golden_schema_1_shard_still_reads(tmp_path: Path) -> None:
    """tests/shards/data/schema1 was written by the schema-1 writer (see make_schema1_fixture.py)."""
    import hashlib

    expected = json.loads((GOLDEN / "expected.json").read_text())
    with ShardReader(GOLDEN / "scene_0007_realsense.mcap") as reader:
        assert reader.schema_version == 1 and reader.metadata["schema_version"] == "1"
        assert reader.view_ids() == [4, 9]
        views = list(reader)
        assert reader.read_view(9).view == 9
    for view in views:
        want = expected[str(view.view)]
        assert hashlib.sha256(view.rgb_png).hexdigest() == want["rgb_sha256"]
        assert hashlib.sha256(view.depth_png).hexdigest() == want["depth_sha256"]
        assert view.rgb().shape == (48, 64, 3) and view.depth().dtype == np.uint16
        assert view.camera_pose.tolist() == want["camera_pose"]
        assert view.object_ids.tolist() == want["object_ids"]
        assert view.object_poses.tolist() == want["object_poses"]
        for name, values in want["grasps"].items():
            np.testing.assert_array_equal(view.grasps.fields()[name], np.array(values, dtype=float), err_msg=name)
    assert len(views[0].grasps) == 5 and len(views[1].grasps) == 0
    folder = tmp_path / "golden"
    shutil.copytree(GOLDEN, folder, ignore=shutil.ignore_patterns("expected.json"))
    assert read_manifest(folder)["schema_version"] == 1
    assert verify_shards(folder) == []


def test_the_schema_1_writer_path_and_the_manifest_versions(tmp_path: Path, views: list[ShardView]) -> None:
    old, new = tmp_path / "old", tmp_path / "new"
    old.mkdir(), new.mkdir()
    s1, s2 = write(old, views, schema_version=1), write(new, views)
    assert (s1.schema_version, s2.schema_version) == (1, 2)
    with ShardReader(s1.path) as r1, ShardReader(s2.path) as r2:
        assert (r1.schema_version, r2.schema_version) == (1, 2)
        for a, b in zip(r1, r2, strict=True):
            assert (a.view, a.rgb_png, a.depth_png, a.grasps) == (b.view, b.rgb_png, b.depth_png, b.grasps)
    write_manifest(old, config={}, config_hash="h", shards=[s1])
    write_manifest(new, config={}, config_hash="h", shards=[s2])
    assert read_manifest(old)["schema_version"] == 1 and read_manifest(new)["schema_version"] == 2
    assert verify_shards(old) == [] and verify_shards(new) == []
    with pytest.raises(GraspnetPlanarError, match="mix schema versions"):
        write_manifest(new, config={}, config_hash="h", shards=[s2, ShardSummary(**{**s1.__dict__, "scene": 4})])
    # a manifest that claims another version than its shards is reported
    manifest = json.loads((new / "manifest.json").read_text())
    manifest["schema_version"] = 1
    (new / "manifest.json").write_text(json.dumps(manifest))
    problems = verify_shards(new)
    assert len(problems) == 1 and "schema_version='2', the manifest says 1" in problems[0]
    with pytest.raises(GraspnetPlanarError, match="schema version must be one of"):
        ShardWriter(tmp_path / "x.mcap", scene=1, camera=CAMERA, metadata={"config_hash": "h"}, schema_version=3)


# ----------------------------------------------------------------------------- graspnet-planar show --mcap
def test_show_writes_a_foxglove_file_of_one_view(tmp_path: Path, views: list[ShardView]) -> None:
    from click.testing import CliRunner
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from graspnet_planar.cli import main

    write(tmp_path, views)
    out = tmp_path / "view7.mcap"
    args = ["show", str(tmp_path), "--scene", str(SCENE), "--view", "7"]
    res = CliRunner().invoke(main, [*args, "--mcap", str(out)])
    assert res.exit_code == 0, res.output
    assert "view7.mcap" in res.output and not (tmp_path / "view7.mcap.tmp").exists()
    factory, got, types = DecoderFactory(), {}, {}
    with open(out, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages():
            assert message.log_time == 7 * SECOND and channel.topic not in got
            decoder = factory.decoder_for(channel.message_encoding, schema)
            assert decoder is not None
            got[channel.topic], types[channel.topic] = decoder(message.data), schema.name
    assert meta["graspnet_planar.viewer"] == {"scene": "3", "camera": CAMERA, "view": "7", "what": "shard view"}
    assert types == {**FOXGLOVE_TYPES, "/depth": "foxglove.RawImage"}
    view = views[2]
    depth = got["/depth"]
    assert (depth.encoding, depth.width, depth.height, depth.step, depth.frame_id) == ("16UC1", 64, 48, 128, "camera")
    stored = np.asarray(Image.open(io.BytesIO(view.depth_png)))
    np.testing.assert_array_equal(np.frombuffer(depth.data, "<u2").reshape(48, 64), stored)
    assert got["/rgb"].data == view.rgb_png
    assert len(got["/grasps/annotations"].points) == 2 * len(view.grasps) == 8
    assert [e.id for e in got["/grasps/grippers"].entities] == [f"grasp_{i}" for i in range(4)]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2 and "--mcap" in res.output


def test_a_view_draws_its_best_labels_up_to_the_limit(tmp_path: Path, rng: np.random.Generator) -> None:
    """max_drawn_grasps: the best-scored rows (ties: lower row first), drawn in row order as grasp_<row>;
    the arrays keep every label."""
    from mcap.reader import make_reader

    view = make_view(rng, 1, 30, 1)
    scores = np.round(rng.uniform(0, 1, 30), 1)  # many ties
    view = ShardView(
        **{**{k: getattr(view, k) for k in view.__dataclass_fields__}, "grasps": view.grasps.replace(score=scores)}
    )
    want = sorted(sorted(range(30), key=lambda r: (-scores[r], r))[:7])  # the slow obvious way
    for limit, rows in ((7, want), (None, list(range(30))), (0, [])):
        out = tmp_path / str(limit)
        out.mkdir()
        with ShardWriter(out / shard_name(SCENE, CAMERA), scene=SCENE, camera=CAMERA, metadata={"config_hash": "h"},
                         max_drawn_grasps=limit) as writer:  # fmt: skip
            writer.write_view(view)
        _, decoded, _ = decode_shard(out / shard_name(SCENE, CAMERA))
        msgs = decoded[1]
        assert len(msgs["/grasps/float"]) == 30
        assert [e.id for e in msgs["/grasps/grippers"].entities] == [f"grasp_{r}" for r in rows]
        ann = msgs["/grasps/annotations"].points
        assert len(ann) == 2 * len(rows)
        g = view.grasps
        for j, r in enumerate(rows):
            got = np.array([[p.x, p.y] for p in ann[2 * j].points]) - 0.5
            np.testing.assert_allclose(got, label_corners(g.u[r], g.v[r], g.w[r], g.h[r], g.theta[r]), atol=1e-9)
        with open(out / shard_name(SCENE, CAMERA), "rb") as f:
            channels = make_reader(f).get_summary().channels.values()  # type: ignore[union-attr]
            drawn = {c.topic: c.metadata.get("drawn_grasps") for c in channels if c.topic.startswith("/grasps/")}
        expected = "all" if limit is None else str(limit)
        assert drawn == {"/grasps/float": None, "/grasps/int": None, "/grasps/annotations": expected,
                         "/grasps/grippers": expected}  # fmt: skip
