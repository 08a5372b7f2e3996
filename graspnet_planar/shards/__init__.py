"""GraspNet-Planar shards: one MCAP file per scene and camera, plus a ``manifest.json`` written last.

A shard holds, per view, the RGB and depth PNG files as they are on disk, the intrinsics, the
camera pose, the objects and their poses, and the planar grasp labels as raw little-endian arrays;
``docs/shards.md`` specifies the layout well enough to decode it with the ``mcap`` library and numpy
alone. Writes are atomic (temp file, fsync, rename). The ``mcap`` dependency (extra ``shards``) is
imported only when a shard is written or read.

>>> with ShardWriter(out / shard_name(100, "realsense"), scene=100, camera="realsense",
...                  metadata={"config_hash": h}) as w:       # doctest: +SKIP
...     for view in views:
...         w.write_view(view)
>>> with ShardReader(out / "scene_0100_realsense.mcap") as r:  # doctest: +SKIP
...     v = r.read_view(42)                                     # decompresses one chunk
"""

from graspnet_planar.shards.manifest import MANIFEST_NAME, read_manifest, verify_shards, write_manifest
from graspnet_planar.shards.shard import RECORD_SIZE_LIMIT, ShardReader, ShardSummary, ShardWriter, sha256_file
from graspnet_planar.shards.view import SCHEMA_VERSION, ShardView, shard_name

__all__ = [
    "MANIFEST_NAME",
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
