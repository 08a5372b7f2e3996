"""Writes the golden schema-1 shard folder ``schema1/`` that ``test_foxglove.py`` reads back.

It was run once with the schema-1 writer (commit 4445f75, before schema 2 existed):

    PYTHONPATH=. python tests/shards/data/make_schema1_fixture.py

and its output is committed; today's writer writes schema 2, so running it again would not make a
schema-1 shard. ``schema1/expected.json`` holds every value of the two views (floats as Python
``repr``, which round-trips exactly) and the SHA-256 of each PNG.
"""

import hashlib
import io
import json
from pathlib import Path

import numpy as np
from PIL import Image

from graspnet_planar import CameraIntrinsics, PlanarGrasps
from graspnet_planar.shards import SCHEMA_VERSION, ShardView, ShardWriter, shard_name, write_manifest

assert SCHEMA_VERSION == 1, "run this with the schema-1 writer (commit 4445f75)"
OUT = Path(__file__).parent / "schema1"
OUT.mkdir(exist_ok=True)
rng = np.random.default_rng(20261217)
K = CameraIntrinsics(55.5, 56.25, 31.7, 23.2, 64, 48, 1000.0, "realsense")


def png(a: np.ndarray) -> bytes:
    b = io.BytesIO()
    Image.fromarray(a).save(b, format="PNG")
    return b.getvalue()


yy, xx = np.mgrid[0:48, 0:64]
views = []
for view, n, k in ((4, 5, 2), (9, 0, 0)):
    rgb = np.stack([xx * 4, yy * 5, (xx + yy) * 2], -1).astype(np.uint8)
    depth = (600 + 3 * xx + 2 * yy + 10 * view).astype(np.uint16)
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation *= np.linalg.det(rotation)
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, rng.normal(size=3)
    mu = rng.choice([0.2, 0.4, 1.2, -1.0], n)
    grasps = PlanarGrasps(
        u=rng.uniform(10, 54, n),
        v=rng.uniform(10, 38, n),
        d=rng.uniform(0.4, 0.8, n),
        w=rng.uniform(4, 20, n),
        h=rng.uniform(2, 6, n),
        theta=rng.uniform(-np.pi / 2, np.pi / 2, n),
        score=1.1 - mu,
        friction_coefficient=mu,
        object_id=rng.integers(0, 88, n),
        source_index=rng.integers(0, 10**6, n),
    )
    views.append(
        ShardView(
            7,
            "realsense",
            view,
            png(rgb),
            png(depth),
            K,
            pose,
            rng.choice(88, k, replace=False),
            np.tile(pose, (k, 1, 1)),
            grasps,
        )
    )
with ShardWriter(
    OUT / shard_name(7, "realsense"), scene=7, camera="realsense", metadata={"config_hash": "golden-schema-1"}
) as w:
    for v in views:
        w.write_view(v)
write_manifest(OUT, config={"fixture": "schema 1"}, config_hash="golden-schema-1", shards=[w.summary])
expected = {
    str(v.view): {
        "rgb_sha256": hashlib.sha256(v.rgb_png).hexdigest(),
        "depth_sha256": hashlib.sha256(v.depth_png).hexdigest(),
        "camera_pose": v.camera_pose.tolist(),
        "object_ids": v.object_ids.tolist(),
        "object_poses": v.object_poses.tolist(),
        "grasps": {name: a.tolist() for name, a in v.grasps.fields().items()},
    }
    for v in views
}
(OUT / "expected.json").write_text(json.dumps(expected, indent=1) + "\n")
print(sorted(p.name for p in OUT.iterdir()), [p.stat().st_size for p in sorted(OUT.iterdir())])
