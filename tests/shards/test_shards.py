"""MCAP shards: round trips, random access, the documented layout, atomic writes, corrupt files,
the manifest and verify."""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from graspnet_planar import CameraIntrinsics, PlanarGrasps, SourceDataError, __version__
from graspnet_planar.errors import ConfigError, GeometryError, GraspnetPlanarError
from graspnet_planar.shards import (
    SCHEMA_VERSION,
    ShardReader,
    ShardSummary,
    ShardView,
    ShardWriter,
    read_manifest,
    sha256_file,
    shard_name,
    verify_shards,
    write_manifest,
)

SCENE, CAMERA = 7, "realsense"
VIEWS = {0: (5, 2), 3: (0, 0), 8: (17, 3), 12: (1, 1)}  # view id -> (grasps, objects); view 3 has none
CONFIG = {"views": {"max_tilt_deg": 15.0}, "seed": 1}
CONFIG_HASH = "0123abcd"
INTRINSICS = CameraIntrinsics(55.5, 56.25, 31.7, 23.2, 64, 48, 1000.0, "realsense")


def png_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def random_grasps(rng: np.random.Generator, n: int) -> PlanarGrasps:
    mu = rng.choice([0.2, 0.4, 1.2, -1.0, np.nan], n)
    return PlanarGrasps(
        u=rng.uniform(0, 64, n),
        v=rng.uniform(0, 48, n),
        d=rng.uniform(0.3, 1.0, n),
        w=rng.uniform(1, 30, n),
        h=rng.uniform(1, 8, n),
        theta=rng.uniform(-np.pi / 2, np.pi / 2, n),
        score=np.where(np.isnan(mu), 0.0, 1.1 - mu),
        friction_coefficient=mu,
        object_id=rng.integers(0, 88, n),
        source_index=rng.integers(0, 10**6, n),
    )


def make_view(rng: np.random.Generator, view: int, n: int, k: int, scene: int = SCENE) -> ShardView:
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, rng.normal(size=3)
    return ShardView(
        scene=scene,
        camera=CAMERA,
        view=view,
        rgb_png=png_bytes(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)),
        depth_png=png_bytes(rng.integers(0, 3000, (48, 64), dtype=np.uint16)),
        intrinsics=INTRINSICS,
        camera_pose=pose,
        object_ids=rng.choice(88, k, replace=False),
        object_poses=np.tile(pose, (k, 1, 1)) + rng.normal(scale=1e-3, size=(k, 4, 4)),
        grasps=random_grasps(rng, n),
    )


def write_shard(
    out: Path, views: list[ShardView], scene: int = SCENE, schema_version: int | None = None, **metadata: str
) -> ShardSummary:
    with ShardWriter(
        out / shard_name(scene, CAMERA),
        scene=scene,
        camera=CAMERA,
        metadata={"config_hash": CONFIG_HASH, **metadata},
        schema_version=schema_version,
    ) as writer:
        for view in views:
            writer.write_view(view)
    assert writer.summary is not None
    return writer.summary


@pytest.fixture
def views(rng: np.random.Generator) -> list[ShardView]:
    return [make_view(rng, view, n, k) for view, (n, k) in VIEWS.items()]


@pytest.fixture
def shard(tmp_path: Path, views: list[ShardView]) -> ShardSummary:
    return write_shard(tmp_path, views, note="synthetic")


def assert_same_view(got: ShardView, want: ShardView) -> None:
    assert (got.scene, got.camera, got.view) == (want.scene, want.camera, want.view)
    assert got.rgb_png == want.rgb_png and got.depth_png == want.depth_png
    assert got.intrinsics == want.intrinsics
    for name in ("camera_pose", "object_ids", "object_poses"):
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
    assert len(got.grasps) == len(want.grasps)
    for name, value in want.grasps.fields().items():
        assert got.grasps.fields()[name].dtype == value.dtype
        np.testing.assert_array_equal(got.grasps.fields()[name], value, err_msg=name)  # NaN == NaN here


# ----------------------------------------------------------------------------- round trips
def test_round_trip_of_several_views(shard: ShardSummary, views: list[ShardView]) -> None:
    assert shard.path.name == "scene_0007_realsense.mcap"
    assert (shard.views, shard.grasps, shard.view_ids) == (4, 23, (0, 3, 8, 12))
    assert shard.bytes == shard.path.stat().st_size and shard.sha256 == sha256_file(shard.path)
    with ShardReader(shard.path) as reader:
        assert reader.view_ids() == [0, 3, 8, 12] and len(reader) == 4
        meta = reader.metadata
        assert meta["schema_version"] == str(SCHEMA_VERSION) and meta["package_version"] == __version__
        assert (meta["scene"], meta["camera"], meta["note"]) == ("7", CAMERA, "synthetic")
        assert meta["config_hash"] == CONFIG_HASH
        got = list(reader)
    assert [v.view for v in got] == [0, 3, 8, 12]
    for g, w in zip(got, views, strict=True):
        assert_same_view(g, w)
    empty = got[1]
    assert len(empty.grasps) == 0 and empty.grasps.u.shape == (0,) and empty.object_poses.shape == (0, 4, 4)
    rgb = Image.open(io.BytesIO(views[0].rgb_png))
    np.testing.assert_array_equal(got[0].rgb(), np.asarray(rgb))
    assert got[0].depth().dtype == np.uint16 and got[0].depth().shape == (48, 64)


def test_random_access_decompresses_only_that_view(
    shard: ShardSummary, views: list[ShardView], monkeypatch: pytest.MonkeyPatch
) -> None:
    import mcap.reader

    chunks: list[int] = []
    original = mcap.reader.breakup_chunk

    def counting(chunk, validate_crc=False):  # type: ignore[no-untyped-def]
        chunks.append(chunk.message_start_time)
        return original(chunk, validate_crc=validate_crc)

    monkeypatch.setattr(mcap.reader, "breakup_chunk", counting)
    with ShardReader(shard.path) as reader:
        for k in (8, 0, 12, 3):
            chunks.clear()
            assert_same_view(reader.read_view(k), views[list(VIEWS).index(k)])
            assert chunks == [k * 10**9]  # schema 2: view k is logged at k seconds
        with pytest.raises(SourceDataError, match=r"scene_0007_realsense\.mcap: view 5: no such view"):
            reader.read_view(5)


def test_a_shard_with_no_views(tmp_path: Path) -> None:
    summary = write_shard(tmp_path, [])
    assert (summary.views, summary.grasps) == (0, 0)
    with ShardReader(summary.path) as reader:
        assert reader.view_ids() == [] and list(reader) == []


def test_decode_with_mcap_and_numpy_only(tmp_path: Path, views: list[ShardView]) -> None:
    """Follows docs/shards.md's schema-1 recipe with nothing but mcap, numpy, json and Pillow (schema 2:
    test_foxglove.py)."""
    from mcap.reader import NonSeekingReader, make_reader

    shard = write_shard(tmp_path, views, schema_version=1)

    decoded: dict[int, dict] = {}
    with open(shard.path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["graspnet_planar.shard"]["format"] == "graspnet-planar-shard"
        assert meta["graspnet_planar.shard"]["schema_version"] == "1"
        assert meta["graspnet_planar.shard"]["config_hash"] == CONFIG_HASH
        assert meta["graspnet_planar.contents"]["grasps"] == "23"
        view_ids = json.loads(meta["graspnet_planar.contents"]["view_ids"])
        summary = reader.get_summary()
        assert summary is not None
        chunk_views = sorted({c.message_start_time for c in summary.chunk_indexes})
        assert view_ids == chunk_views == [0, 3, 8, 12]
        for k in view_ids:
            msgs: dict[str, Any] = {}
            columns: dict[str, list[str]] = {}
            for _schema, channel, message in reader.iter_messages(starting_at=k, ending_before=k + 1):
                assert message.log_time == message.publish_time == message.sequence == k
                md = channel.metadata
                if channel.message_encoding == "x-ndarray":
                    assert md["order"] == "C" and md["dtype"] in ("<f8", "<i8")
                    shape = json.loads(md["shape"])
                    msgs[channel.topic] = np.frombuffer(message.data, md["dtype"]).reshape(shape)
                    if "columns" in md:
                        columns[channel.topic] = json.loads(md["columns"])
                elif channel.message_encoding == "json":
                    msgs[channel.topic] = json.loads(message.data)
                else:
                    assert channel.message_encoding == "x-png"
                    msgs[channel.topic] = message.data
            decoded[k] = {"msgs": msgs, "columns": columns}

    assert sorted(decoded) == sorted(VIEWS)
    with open(shard.path, "rb") as f:  # a pipe: no seeking, the reader goes through the file linearly
        linear = [(c.topic, m.log_time) for _, c, m in NonSeekingReader(f, validate_crcs=True).iter_messages()]
    assert len(linear) == 8 * len(VIEWS) and sorted({t for t, _ in linear}) == sorted(decoded[0]["msgs"])
    for want in views:
        msgs, columns = decoded[want.view]["msgs"], decoded[want.view]["columns"]
        topics = ["/camera_info", "/camera_pose", "/objects/ids", "/objects/poses", "/grasps/float", "/grasps/int"]
        assert sorted(msgs) == sorted([*topics, "/rgb", "/depth"])
        assert columns["/grasps/float"] == ["u", "v", "d", "w", "h", "theta", "score", "friction_coefficient"]
        assert columns["/grasps/int"] == ["object_id", "source_index"]
        grasps = dict(zip(columns["/grasps/float"], msgs["/grasps/float"].T, strict=True))
        grasps.update(zip(columns["/grasps/int"], msgs["/grasps/int"].T, strict=True))
        for name, value in want.grasps.fields().items():
            np.testing.assert_array_equal(grasps[name], value, err_msg=name)
        assert msgs["/grasps/float"].shape == (len(want.grasps), 8)
        info = msgs["/camera_info"]
        k = want.intrinsics
        assert (info["fx"], info["fy"], info["cx"], info["cy"]) == (k.fx, k.fy, k.cx, k.cy)
        assert (info["width"], info["height"], info["depth_scale"]) == (64, 48, 1000.0)
        np.testing.assert_array_equal(msgs["/camera_pose"], want.camera_pose)
        np.testing.assert_array_equal(msgs["/objects/ids"], want.object_ids)
        np.testing.assert_array_equal(msgs["/objects/poses"], want.object_poses)
        assert msgs["/rgb"] == want.rgb_png and msgs["/depth"] == want.depth_png
        rgb = np.asarray(Image.open(io.BytesIO(msgs["/rgb"])).convert("RGB"))
        depth = np.asarray(Image.open(io.BytesIO(msgs["/depth"])))
        assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8
        assert depth.shape == (48, 64) and depth.dtype == np.uint16


def test_importing_shards_does_not_import_mcap() -> None:
    code = "import sys, graspnet_planar.shards; print('mcap' in sys.modules, 'PIL' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


# ----------------------------------------------------------------------------- writer checks
def test_writer_rejects_bad_use(tmp_path: Path, views: list[ShardView], rng: np.random.Generator) -> None:
    path = tmp_path / shard_name(SCENE, CAMERA)
    with pytest.raises(ConfigError, match="config_hash"):
        ShardWriter(path, scene=SCENE, camera=CAMERA, metadata={})
    with pytest.raises(ConfigError, match="reserved"):
        ShardWriter(path, scene=SCENE, camera=CAMERA, metadata={"config_hash": "x", "scene": "1"})
    with pytest.raises(GraspnetPlanarError, match="camera"):
        shard_name(1, "real sense")
    with ShardWriter(path, scene=SCENE, camera=CAMERA, metadata={"config_hash": "x"}) as writer:
        writer.write_view(views[1])
        with pytest.raises(GraspnetPlanarError, match="ascending"):
            writer.write_view(views[0])
        with pytest.raises(GraspnetPlanarError, match="scene 99"):
            writer.write_view(make_view(rng, 20, 1, 1, scene=99))
        writer.write_view(views[2])
    with ShardReader(path) as reader:
        assert reader.view_ids() == [3, 8]


def test_view_checks_its_images_and_arrays(views: list[ShardView], rng: np.random.Generator) -> None:
    v = views[0]
    fields = {name: getattr(v, name) for name in v.__dataclass_fields__}
    with pytest.raises(SourceDataError, match="rgb_png is 32x48"):
        ShardView(**{**fields, "rgb_png": png_bytes(np.zeros((48, 32, 3), np.uint8))})
    with pytest.raises(SourceDataError, match="16-bit grayscale"):
        ShardView(**{**fields, "depth_png": png_bytes(np.zeros((48, 64), np.uint8))})
    with pytest.raises(SourceDataError, match="not a PNG"):
        ShardView(**{**fields, "rgb_png": b"JFIF" * 20})
    with pytest.raises(GeometryError, match="object poses"):
        ShardView(**{**fields, "object_poses": np.tile(np.eye(4), (5, 1, 1))})
    with pytest.raises(GeometryError, match=r"camera_pose must have shape \(4, 4\)"):
        ShardView(**{**fields, "camera_pose": np.eye(3)})


# ----------------------------------------------------------------------------- atomicity
def test_an_exception_inside_the_writer_leaves_nothing(tmp_path: Path, views: list[ShardView]) -> None:
    path = tmp_path / shard_name(SCENE, CAMERA)
    with pytest.raises(RuntimeError, match="boom"):
        with ShardWriter(path, scene=SCENE, camera=CAMERA, metadata={"config_hash": "x"}) as writer:
            writer.write_view(views[0])
            assert writer.tmp_path.exists() and not path.exists()
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_a_killed_write_leaves_only_a_tmp_that_verify_reports(tmp_path: Path, rng: np.random.Generator) -> None:
    done = write_shard(tmp_path, [make_view(rng, 0, 4, 2, scene=1)], scene=1)
    write_manifest(tmp_path, config=CONFIG, config_hash=CONFIG_HASH, shards=[done])
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        import numpy as np
        from test_shards import make_view
        from graspnet_planar.shards import ShardWriter
        w = ShardWriter({str(tmp_path / shard_name(SCENE, CAMERA))!r}, scene={SCENE}, camera="{CAMERA}",
                        metadata={{"config_hash": "x"}})
        w.write_view(make_view(np.random.default_rng(0), 0, 10, 1))
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    tmp = tmp_path / (shard_name(SCENE, CAMERA) + ".tmp")
    assert tmp.exists() and not (tmp_path / shard_name(SCENE, CAMERA)).exists()
    with pytest.raises(SourceDataError, match=r"\.mcap\.tmp"):
        ShardReader(tmp)
    problems = verify_shards(tmp_path)
    assert len(problems) == 1 and "leftover temporary file" in problems[0] and tmp.name in problems[0]


# ----------------------------------------------------------------------------- corrupt files
@pytest.mark.parametrize("keep", [0, 7, 40, 0.5, -1, -30])
def test_a_truncated_shard_raises_source_data_error(shard: ShardSummary, tmp_path: Path, keep: float) -> None:
    data = shard.path.read_bytes()
    cut = tmp_path / "cut" / shard.path.name
    cut.parent.mkdir()
    n = int(len(data) * keep) if isinstance(keep, float) else keep if keep >= 0 else len(data) + keep
    cut.write_bytes(data[:n])
    with pytest.raises(SourceDataError, match=r"cut/scene_0007_realsense\.mcap"):
        with ShardReader(cut) as reader:
            list(reader)


def test_flipped_bytes_in_a_view_name_the_file_and_the_view(shard: ShardSummary, tmp_path: Path) -> None:
    data = bytearray(shard.path.read_bytes())
    with open(shard.path, "rb") as f:
        from mcap.reader import make_reader

        summary = make_reader(f).get_summary()
        assert summary is not None
        chunk = next(c for c in summary.chunk_indexes if c.message_start_time == 8 * 10**9)
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with ShardReader(bad) as reader:
        reader.read_view(0)  # the other views are intact
        with pytest.raises(SourceDataError, match=r"bad\.mcap: view 8: corrupt"):
            reader.read_view(8)


def test_random_corruption_never_escapes_as_another_error(shard: ShardSummary, tmp_path: Path) -> None:
    data = shard.path.read_bytes()
    rng = np.random.default_rng(5)
    bad = tmp_path / "fuzz.mcap"
    failures = 0
    for position in rng.choice(len(data), 150, replace=False):
        corrupt = bytearray(data)
        corrupt[position] ^= int(rng.integers(1, 256))
        bad.write_bytes(bytes(corrupt))
        try:
            with ShardReader(bad) as reader:
                for view in reader:
                    view.rgb(), view.depth()
        except SourceDataError as exc:
            assert "fuzz.mcap" in str(exc) or "view" in str(exc)
            failures += 1
    assert failures > 50  # most flips are caught (the rest hit indexes this reader does not use)


def test_not_a_shard(tmp_path: Path, views: list[ShardView]) -> None:
    png = tmp_path / "image.mcap"
    png.write_bytes(views[0].rgb_png)
    with pytest.raises(SourceDataError, match=r"image\.mcap: corrupt or truncated shard"):
        ShardReader(png)
    with pytest.raises(SourceDataError, match=r"missing\.mcap: shard file is missing"):
        ShardReader(tmp_path / "missing.mcap")
    future = write_shard(tmp_path, views[:1])
    data = future.path.read_bytes()
    field = b"schema_version" + len(str(SCHEMA_VERSION)).to_bytes(4, "little") + str(SCHEMA_VERSION).encode()
    assert data.count(field) == 1  # the MCAP metadata record's key and length-prefixed value
    future.path.write_bytes(data.replace(field, field[:-1] + b"9"))
    with pytest.raises(SourceDataError, match="unknown shard schema version '9'"):
        ShardReader(future.path)


# ----------------------------------------------------------------------------- manifest and verify
@pytest.fixture
def folder(tmp_path: Path, rng: np.random.Generator) -> Path:
    out = tmp_path / "out"
    out.mkdir()
    shards = []
    for scene in (2, 1):
        views = [make_view(rng, view, n, 1, scene=scene) for view, n in ((0, 3), (1, 0))]
        shards.append(write_shard(out, views, scene=scene))
    write_manifest(out, config=CONFIG, config_hash=CONFIG_HASH, shards=shards, extra={"source": "synthetic"})
    return out


def test_manifest_round_trip(folder: Path) -> None:
    manifest = read_manifest(folder)
    assert manifest["schema_version"] == SCHEMA_VERSION and manifest["package_version"] == __version__
    assert manifest["config"] == CONFIG and manifest["config_hash"] == CONFIG_HASH
    assert manifest["extra"] == {"source": "synthetic"} and "utc" in manifest["created"]
    assert manifest["totals"]["views"] == 4 and manifest["totals"]["grasps"] == 6
    assert [e["file"] for e in manifest["shards"]] == ["scene_0001_realsense.mcap", "scene_0002_realsense.mcap"]
    entry = manifest["shards"][0]
    assert entry == {
        "file": "scene_0001_realsense.mcap",
        "scene": 1,
        "camera": CAMERA,
        "views": 2,
        "grasps": 3,
        "sha256": sha256_file(folder / entry["file"]),
        "bytes": (folder / entry["file"]).stat().st_size,
    }
    assert not (folder / "manifest.json.tmp").exists()
    assert verify_shards(folder) == []


def test_verify_catches_a_changed_byte(folder: Path) -> None:
    path = folder / "scene_0002_realsense.mcap"
    data = bytearray(path.read_bytes())
    offset = data.find(b"IDAT") + 40  # inside the first PNG: the MCAP is still valid, the bytes are not
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))
    problems = verify_shards(folder)
    assert any("scene_0002_realsense.mcap: SHA-256" in p for p in problems), problems


def test_verify_catches_missing_extra_and_miscounted_shards(folder: Path) -> None:
    (folder / "scene_0001_realsense.mcap").unlink()
    shutil.copy(folder / "scene_0002_realsense.mcap", folder / "scene_0003_realsense.mcap")
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["shards"][1]["views"] = 3
    manifest["shards"][1]["grasps"] = 4
    (folder / "manifest.json").write_text(json.dumps(manifest))
    problems = verify_shards(folder)
    assert len(problems) == 4, problems
    assert any("scene_0001_realsense.mcap: shard listed in manifest.json is missing" in p for p in problems)
    assert any("scene_0003_realsense.mcap: shard on disk is not listed" in p for p in problems)
    assert any("scene_0002_realsense.mcap: 2 views in the shard, the manifest says 3" in p for p in problems)
    assert any("scene_0002_realsense.mcap: 3 grasps in the shard, the manifest says 4" in p for p in problems)


def test_verify_catches_a_shard_of_another_config(folder: Path, rng: np.random.Generator) -> None:
    other = ShardWriter(folder / shard_name(2, CAMERA), scene=2, camera=CAMERA, metadata={"config_hash": "other"})
    with other:
        other.write_view(make_view(rng, 0, 3, 1, scene=2))
        other.write_view(make_view(rng, 1, 0, 1, scene=2))
    problems = verify_shards(folder)
    assert any("config_hash='other'" in p for p in problems), problems


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "no manifest"),
        ("{not json", "corrupt manifest"),
        (json.dumps({"format": "graspnet-planar-shards", "schema_version": 3}), "unknown schema version 3"),
        (json.dumps({"format": "something-else"}), "not a GraspNet-Planar shard manifest"),
    ],
)
def test_read_manifest_errors(folder: Path, content: str | None, message: str) -> None:
    if content is None:
        (folder / "manifest.json").unlink()
    else:
        (folder / "manifest.json").write_text(content)
    with pytest.raises(SourceDataError, match=message):
        read_manifest(folder)
    problems = verify_shards(folder)
    assert len(problems) == 1 and message in problems[0] and "manifest.json" in problems[0]


def test_manifest_rejects_an_entry_escaping_the_folder(folder: Path) -> None:
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["shards"][0]["file"] = "../elsewhere.mcap"
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(SourceDataError, match="not a path inside the folder"):
        read_manifest(folder)


def test_write_manifest_checks_its_inputs(folder: Path, tmp_path: Path) -> None:
    manifest = read_manifest(folder)
    summaries = [
        ShardSummary(folder / e["file"], e["scene"], e["camera"], e["views"], e["grasps"], e["sha256"], e["bytes"])
        for e in manifest["shards"]
    ]
    with pytest.raises(GraspnetPlanarError, match="twice"):
        write_manifest(folder, config=CONFIG, config_hash=CONFIG_HASH, shards=summaries + summaries[:1])
    with pytest.raises(GraspnetPlanarError, match="not inside the output folder"):
        write_manifest(tmp_path / "elsewhere", config=CONFIG, config_hash=CONFIG_HASH, shards=summaries)
    with pytest.raises(ConfigError, match="JSON"):
        write_manifest(folder, config={"x": object()}, config_hash=CONFIG_HASH, shards=summaries)
    assert os.listdir(folder).count("manifest.json.tmp") == 0
