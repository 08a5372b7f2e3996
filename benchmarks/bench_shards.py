"""Shard I/O measurements (docs/shards.md): schema 1 vs schema 2, and the chosen layout vs alternatives.

Run from the repository root: .venv/bin/python benchmarks/bench_shards.py   (VIEWS=16 by default;
SCHEMAS_ONLY=1 stops after the schema 1 / schema 2 comparison)
"""

import base64
import io
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import zstandard
from mcap.reader import SeekingReader
from mcap.writer import CompressionType, Writer
from PIL import Image

from graspnet_planar import CameraIntrinsics, PlanarGrasps
from graspnet_planar.shards import ShardReader, ShardView, ShardWriter, shard_name
from graspnet_planar.shards.view import encode_view


def png(a):
    b = io.BytesIO()
    Image.fromarray(a).save(b, format="PNG")
    return b.getvalue()


def make(rng, rs=3.0, ds=1.0):
    H, W = 720, 1280
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    base = 120 + 60 * np.sin(xx / 97 + rng.uniform(0, 6)) * np.cos(yy / 71 + rng.uniform(0, 6))
    rgb = np.stack(
        [base + rng.uniform(-30, 30), base * 0.8 + rng.uniform(-30, 30), base * 0.6 + rng.uniform(-30, 30)], -1
    )
    for _ in range(12):
        cx, cy, r = rng.uniform(0, W), rng.uniform(0, H), rng.uniform(30, 120)
        m = (xx - cx) ** 2 + (yy - cy) ** 2 < r * r
        rgb[m] = rng.uniform(0, 255, 3)
    rgb = np.clip(rgb + rng.normal(0, rs, rgb.shape), 0, 255).astype(np.uint8)
    depth = 600 + 0.05 * (yy - 360) + 0.02 * (xx - 640)
    for _ in range(12):
        cx, cy, r = rng.uniform(0, W), rng.uniform(0, H), rng.uniform(30, 120)
        m = (xx - cx) ** 2 + (yy - cy) ** 2 < r * r
        depth[m] -= rng.uniform(20, 150)
    depth = np.round(depth + rng.normal(0, ds, depth.shape)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.02] = 0
    return rgb, depth


V = int(os.environ.get("VIEWS", 16))
N = 2000
rng = np.random.default_rng(1)
K = CameraIntrinsics.realsense()


def grasps(n):
    mu = rng.choice([0.2, 0.4, 0.6, 0.8, 1.0, 1.2], n)
    d = rng.uniform(0.45, 0.7, n)
    return PlanarGrasps(
        u=rng.uniform(0, 1280, n),
        v=rng.uniform(0, 720, n),
        d=d,
        w=rng.uniform(0.01, 0.1, n).astype(np.float32) * K.fx / d,
        h=0.02 * K.fx / d,
        theta=rng.uniform(-np.pi / 2, np.pi / 2, n),
        score=1.1 - mu,
        friction_coefficient=mu,
        object_id=rng.integers(0, 10, n),
        source_index=np.sort(rng.choice(200000, n, replace=False)),
    )


t0 = time.perf_counter()
views = []
for i in range(V):
    r, d = make(rng)
    views.append(
        ShardView(
            0, "realsense", i, png(r), png(d), K, np.eye(4), np.arange(10), np.tile(np.eye(4), (10, 1, 1)), grasps(N)
        )
    )
print(
    f"made {V} views in {time.perf_counter() - t0:.1f}s; rgb {np.mean([len(v.rgb_png) for v in views]) / 1e6:.2f} MB, "
    f"depth {np.mean([len(v.depth_png) for v in views]) / 1e6:.2f} MB per view",
    flush=True,
)
raw = np.mean([sum(map(len, encode_view(v).values())) for v in views])
print(f"raw message bytes per view {raw / 1e6:.3f} MB")
tmp = Path(tempfile.mkdtemp())


def best(f, reps=3):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return min(ts)


# ---- schema 1 vs schema 2 (ShardWriter / ShardReader, medians of 5)
def median(f, reps=5):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


print("\nschema 1 vs schema 2 (ShardWriter incl. checks, SHA-256, fsync; ShardReader random read_view; medians of 5):")
ks = list(rng.permutation(V))
by_schema = {}
for version in (1, 2):
    q = tmp / f"v{version}" / shard_name(0, "realsense")
    q.parent.mkdir()

    def write_v(q=q, version=version):
        with ShardWriter(q, scene=0, camera="realsense", metadata={"config_hash": "x"}, schema_version=version) as w:
            for v in views:
                w.write_view(v)

    tw = median(write_v)
    with ShardReader(q) as r:
        tr = median(lambda r=r: [r.read_view(int(k)) for k in ks])
    te = median(lambda version=version: [encode_view(v, version) for v in views])
    channels = {
        t: np.mean([len(encode_view(v, version)[t]) for v in views[:4]]) for t in encode_view(views[0], version)
    }
    by_schema[version] = (q.stat().st_size / V, tw / V, tr / V)
    print(
        f"  schema {version}: {q.stat().st_size / V / 1e6:.3f} MB/view on disk, write {tw / V * 1e3:.1f} ms/view "
        f"(encode_view alone {te / V * 1e3:.1f} ms), read_view {tr / V * 1e3:.1f} ms/view"
    )
    print("    raw message bytes per view: " + ", ".join(f"{t} {b / 1e3:.1f} kB" for t, b in channels.items()))
(b1, w1, r1), (b2, w2, r2) = by_schema[1], by_schema[2]
print(f"  ratios schema 2 / schema 1: bytes {b2 / b1:.3f}, write {w2 / w1:.2f}, read {r2 / r1:.2f}")

# a full-density view (the label pipeline's median: 46,225 labels) drawn with the default limit and in full
dense = ShardView(0, "realsense", 0, views[0].rgb_png, views[0].depth_png, K, np.eye(4), np.arange(10),
                  np.tile(np.eye(4), (10, 1, 1)), grasps(46225))  # fmt: skip
for label, kwargs in (("schema 1", {"schema_version": 1}), ("schema 2, best 2000 drawn", {}),
                      ("schema 2, all drawn", {"max_drawn_grasps": None})):  # fmt: skip
    q = tmp / f"dense_{len(list(tmp.iterdir()))}" / shard_name(0, "realsense")
    q.parent.mkdir()

    def write_dense(q=q, kwargs=kwargs):
        with ShardWriter(q, scene=0, camera="realsense", metadata={"config_hash": "x"}, **kwargs) as w:
            w.write_view(dense)

    tw = median(write_dense, reps=3)
    with ShardReader(q) as r:
        tr = median(lambda r=r: r.read_view(0), reps=3)
    print(
        f"  46,225 labels, {label:26s}: {q.stat().st_size / 1e6:.2f} MB, "
        f"write {tw * 1e3:.0f} ms, read {tr * 1e3:.0f} ms"
    )
if os.environ.get("SCHEMAS_ONLY"):
    raise SystemExit(0)

# ---- the chosen writer/reader
p = tmp / shard_name(0, "realsense")


def write():
    with ShardWriter(p, scene=0, camera="realsense", metadata={"config_hash": "x"}) as w:
        for v in views:
            w.write_view(v)


tw = best(write)
size = p.stat().st_size
with ShardReader(p) as r:
    ks = list(rng.permutation(V))
    tr = best(lambda: [r.read_view(int(k)) for k in ks])
    ti = best(lambda: list(r))
    v = r.read_view(V // 2)
    tdec = best(lambda: (v.rgb(), v.depth()))
print(
    f"\nCHOSEN (zstd, one chunk per view, f8 grasps): {size / V / 1e6:.3f} MB/view, write {tw / V * 1e3:.1f} ms/view, "
    f"random read_view {tr / V * 1e3:.1f} ms/view, sequential iter {ti / V * 1e3:.1f} ms/view; "
    f"PNG decode rgb()+depth() {tdec * 1e3:.1f} ms"
)


# ---- alternatives with the raw mcap writer, same messages
def alt(name, compression, chunk_size, per_view_flush, msgs_of=encode_view):
    q = tmp / f"alt_{name}.mcap"
    encoded = [msgs_of(v) for v in views]

    def w():
        with open(q, "wb") as f:
            wr = Writer(f, chunk_size=chunk_size, compression=compression)
            wr.start()
            ch = {t: wr.register_channel(t, "x", 0, {}) for t in encoded[0]}
            for i, m in enumerate(encoded):
                for t, data in m.items():
                    wr.add_message(ch[t], log_time=i, publish_time=i, sequence=i, data=data)
                if per_view_flush:
                    wr.flush()
            wr.finish()

    tw = best(w)
    with open(q, "rb") as f:
        rd = SeekingReader(f, validate_crcs=True)
        s = rd.get_summary()
        nchunks = np.mean(
            [sum(1 for c in s.chunk_indexes if c.message_start_time <= k <= c.message_end_time) for k in range(V)]
        )
        unc = np.mean(
            [
                sum(c.uncompressed_size for c in s.chunk_indexes if c.message_start_time <= k <= c.message_end_time)
                for k in range(V)
            ]
        )
        tr = best(lambda: [list(rd.iter_messages(starting_at=int(k), ending_before=int(k) + 1)) for k in ks])
    print(
        f"{name:38s} {q.stat().st_size / V / 1e6:7.3f} MB/view  write {tw / V * 1e3:6.1f} ms/view  "
        f"read view {tr / V * 1e3:6.1f} ms  ({nchunks:.1f} chunks, {unc / 1e6:.1f} MB decompressed per view read)"
    )


print("\nalternatives (raw mcap Writer/SeekingReader, same messages; write excludes ShardView checks):")
alt("zstd, chunk per view [chosen]", CompressionType.ZSTD, 32 << 20, True)
alt("no compression, chunk per view", CompressionType.NONE, 32 << 20, True)
alt("lz4, chunk per view", CompressionType.LZ4, 32 << 20, True)
alt("zstd, default 1 MiB chunks", CompressionType.ZSTD, 1 << 20, False)
alt("zstd, 16 MiB chunks (~8 views)", CompressionType.ZSTD, 16 << 20, False)

# ---- grasps-only: precision and layout
print("\ngrasp arrays alone (2000 grasps/view), zstd level 3 per view:")

cols = ("u", "v", "d", "w", "h", "theta", "score", "friction_coefficient")
for label, dt, order in [
    ("(n,8) f8 row-major [chosen]", "<f8", "row"),
    ("(8,n) f8 column-major", "<f8", "col"),
    ("(n,8) f4 row-major", "<f4", "row"),
]:
    sz = 0
    tc = 0
    for v in views:
        f = v.grasps.fields()
        a = np.stack([f[c] for c in cols], 1).astype(dt)
        b = (a if order == "row" else a.T).copy().tobytes() + np.stack([f["object_id"], f["source_index"]], 1).astype(
            "<i8"
        ).tobytes()
        t = time.perf_counter()
        z = zstandard.compress(b)
        tc += time.perf_counter() - t
        sz += len(z)
    print(f"  {label:30s} raw {len(b) / 1e3:6.1f} kB -> zstd {sz / V / 1e3:6.1f} kB/view  ({tc / V * 1e3:.2f} ms)")
f32err = {
    c: max(
        np.abs(np.asarray(v.grasps.fields()[c], np.float32).astype(np.float64) - v.grasps.fields()[c]).max()
        for v in views
    )
    for c in ("u", "v", "d", "theta")
}
print("  float32 max abs error:", {k: f"{x:.2e}" for k, x in f32err.items()})


# ---- Foxglove CompressedImage as JSON (base64 data)
def fox(v):
    m = encode_view(v)
    for t in ("/rgb", "/depth"):
        m[t] = json.dumps(
            {
                "timestamp": {"sec": 0, "nsec": v.view},
                "frame_id": "camera",
                "format": "png",
                "data": base64.b64encode(m[t]).decode(),
            }
        ).encode()
    return m


alt("zstd, chunk per view, JSON+base64 imgs", CompressionType.ZSTD, 32 << 20, True, fox)
m = fox(views[0])
tb = best(lambda: base64.b64decode(json.loads(m["/rgb"])["data"]))
print(
    f"  JSON+base64 decode of one RGB message: {tb * 1e3:.1f} ms; "
    f"message {len(m['/rgb']) / 1e6:.2f} MB vs {len(views[0].rgb_png) / 1e6:.2f} MB raw"
)
