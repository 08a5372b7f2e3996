"""GraspNet-Planar shards: one MCAP file per scene and camera, plus a ``manifest.json`` written last.

A shard holds, per view, the RGB and depth PNG files as they are on disk, the intrinsics, the
camera pose, the objects and their poses, and the planar grasp labels as raw little-endian arrays;
schema 2 (written today) wraps the PNGs in ``foxglove.CompressedImage`` messages and adds the
calibration, the transforms, the rectangles and the grippers as ``foxglove.*`` protobuf messages
(:mod:`graspnet_planar.shards.foxglove`), so Foxglove shows a shard. ``docs/shards.md`` specifies
both layouts well enough to decode them with the ``mcap`` library, numpy and
``mcap-protobuf-support``. Writes are atomic (temp file, fsync, rename). The dependencies (extra
``shards``) are imported only when a shard is written or read.

>>> with ShardWriter(out / shard_name(100, "realsense"), scene=100, camera="realsense",
...                  metadata={"config_hash": h}) as w:       # doctest: +SKIP
...     for view in views:
...         w.write_view(view)
>>> with ShardReader(out / "scene_0100_realsense.mcap") as r:  # doctest: +SKIP
...     v = r.read_view(42)                                     # decompresses one chunk
"""

from graspnet_planar.shards.manifest import MANIFEST_NAME, read_manifest, verify_shards, write_manifest
from graspnet_planar.shards.shard import RECORD_SIZE_LIMIT, ShardReader, ShardSummary, ShardWriter, sha256_file
from graspnet_planar.shards.view import READABLE_SCHEMA_VERSIONS, SCHEMA_VERSION, ShardView, shard_name

__all__ = [
    "MANIFEST_NAME",
    "READABLE_SCHEMA_VERSIONS",
    "RECORD_SIZE_LIMIT",
    "SCHEMA_VERSION",
    "ShardReader",
    "ShardSummary",
    "ShardView",
    "ShardWriter",
    "read_manifest",
    "sha256_file",
    "shard_name",
    "verify_shards",
    "write_manifest",
]
