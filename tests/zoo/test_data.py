"""ShardDataset over the tiny shards: selection, samples against the shard contents, batching, workers."""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest
import torch

from graspnet_planar.errors import ConfigError, SourceDataError
from graspnet_planar.geometry.views import camera_tilt_deg
from graspnet_planar.shards import ShardReader, read_manifest
from model_zoo.api import Batch
from model_zoo.data import ShardDataset, collate_views, make_loader
from model_zoo.transforms import Augmentation, denormalize_rgb

SCALE = 0.125  # 1280×720 → 160×90


def _shard_views(root):
    out = {}
    for entry in read_manifest(root)["shards"]:
        with ShardReader(root / entry["file"]) as reader:
            for view in reader:
                out[(view.scene, view.camera, view.view)] = view
    return out


def test_selection_follows_the_manifest_and_filters(tiny_shards):
    views = _shard_views(tiny_shards)
    with ShardDataset(tiny_shards) as ds:
        assert len(ds) == len(views) == sum(e["views"] for e in read_manifest(tiny_shards)["shards"])
        assert [(k.scene, k.camera, k.view) for k in ds.views] == sorted(views)
    with ShardDataset(tiny_shards, cameras=["kinect"], scenes=[1]) as ds:
        assert {(k.scene, k.camera) for k in ds.views} == {(1, "kinect")}
    with ShardDataset(tiny_shards, split="train", cameras="realsense") as ds:
        assert {k.camera for k in ds.views} == {"realsense"} and {k.scene for k in ds.views} == {0, 1}
    with pytest.raises(ConfigError, match="no view passes"):
        ShardDataset(tiny_shards, split="test_seen")
    with pytest.raises(ConfigError, match="camera"):
        ShardDataset(tiny_shards, cameras=["zed"])
    with pytest.raises(ConfigError, match="unknown split"):
        ShardDataset(tiny_shards, split="seen")
    with pytest.raises(ConfigError, match="scene ids"):
        ShardDataset(tiny_shards, scenes=[-1])


def test_tilt_filter_matches_the_camera_poses(tiny_shards):
    views = _shard_views(tiny_shards)
    tilts = {key: float(camera_tilt_deg(v.camera_pose)[0]) for key, v in views.items()}
    threshold = float(np.median(list(tilts.values())))
    with ShardDataset(tiny_shards, max_tilt_deg=threshold) as ds:
        kept = {(k.scene, k.camera, k.view) for k in ds.views}
    assert kept == {key for key, t in tilts.items() if t < threshold} and 0 < len(kept) < len(views)
    with pytest.raises(ConfigError, match="max_tilt_deg"):
        ShardDataset(tiny_shards, max_tilt_deg=-1.0)


def test_a_sample_is_the_shard_view_resized(tiny_shards):
    views = _shard_views(tiny_shards)
    with ShardDataset(tiny_shards, scale=SCALE) as ds:
        sample = ds[0]
        key = ds.views[0]
    view = views[(key.scene, key.camera, key.view)]
    assert sample.rgb.shape == (3, 90, 160) and sample.depth.shape == sample.depth_raw.shape == (1, 90, 160)
    assert sample.rgb.dtype == sample.depth.dtype == sample.grasps.dtype == torch.float32
    meta = sample.meta
    assert (meta.scene, meta.camera, meta.view, meta.scale) == (key.scene, key.camera, key.view, SCALE)
    k = view.intrinsics
    assert meta.intrinsics == k
    # labels: the force-closure grasps, (u, v, w, h) scaled, (d, θ, score) as stored
    g = view.grasps.fields()
    keep = g["friction_coefficient"] > 0
    expected = np.stack([g[c][keep] for c in ("u", "v", "d", "w", "h", "theta", "score")], axis=1)
    expected[:, [0, 1, 3, 4]] *= SCALE
    np.testing.assert_allclose(sample.grasps.numpy(), expected, rtol=1e-6, atol=1e-5)
    # images: pixel j of the sample sits at original pixel 8j (u_batch = scale · u): it is close to the
    # 9×9 mean around 8j, and farther from the 8×8 block mean starting at 8j (half a block off)
    rgb = denormalize_rgb(sample.rgb).permute(1, 2, 0).numpy()[1:-1, 1:-1]
    padded = np.pad(view.rgb().astype(np.float64), ((4, 4), (4, 4), (0, 0)), mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, (9, 9), axis=(0, 1))
    centred = windows[8:-8:8, 8:-8:8].mean(axis=(-2, -1))[: rgb.shape[0], : rgb.shape[1]]
    blocks = view.rgb().astype(np.float64).reshape(90, 8, 160, 8, 3).mean(axis=(1, 3))[1:-1, 1:-1]
    assert np.median(np.abs(rgb - centred)) < 0.5 * np.median(np.abs(rgb - blocks))
    raw = view.depth().astype(np.float64) / k.depth_scale
    centre = raw[::8, ::8]
    measured = (centre > 0) & (sample.depth_raw[0].numpy() > 0)
    assert np.median(np.abs(sample.depth_raw[0].numpy()[measured] - centre[measured])) < 0.005
    assert bool((sample.depth > 0).all())
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_image_size_pads_without_moving_pixels(tiny_shards):
    with ShardDataset(tiny_shards, image_size=(200, 100), cameras="realsense") as ds:
        sample = ds[0]
    assert sample.rgb.shape == (3, 100, 200)
    scale = 100 / 720
    assert sample.meta.scale == pytest.approx(scale) and sample.meta.extra["valid_size"] == (178, 100)
    assert bool((sample.depth_raw[0, :, 178:] == 0).all())  # padding = holes, later filled in depth
    assert bool((sample.depth > 0).all())
    with ShardDataset(tiny_shards, scale=SCALE, cameras="realsense") as ref:
        np.testing.assert_allclose(
            sample.grasps[:, :2].numpy(), ref[0].grasps[:, :2].numpy() * scale / SCALE, rtol=1e-5
        )
    with pytest.raises(ConfigError, match="image_size"):
        ShardDataset(tiny_shards, image_size=(200,))


def test_collate_pads_mixed_sizes(tiny_shards):
    with ShardDataset(tiny_shards, scale=SCALE) as a, ShardDataset(tiny_shards, scale=0.1) as b:
        batch = collate_views([a[0], b[1]])
    assert isinstance(batch, Batch) and len(batch) == 2
    assert batch.rgb.shape == (2, 3, 90, 160) and batch.depth.shape == (2, 1, 90, 160)
    assert bool((batch.depth > 0).all()) and bool((batch.depth_raw[1, :, 72:] == 0).all())
    assert [m.scale for m in batch.meta] == [SCALE, 0.1]
    with pytest.raises(ConfigError):
        collate_views([])


def test_augmentation_is_reproducible_and_keeps_labels_inside(tiny_shards):
    aug = Augmentation(hflip_prob=0.5, rotate_prob=1.0, max_rotation_deg=180.0)
    with ShardDataset(tiny_shards, scale=SCALE, augment=aug, seed=5) as ds:
        first = ds[1]
        again = ds[1]
        ds.set_epoch(1)
        other = ds[1]
    torch.testing.assert_close(first.rgb, again.rgb)
    torch.testing.assert_close(first.grasps, again.grasps)
    assert first.meta.extra["rotation"] != other.meta.extra["rotation"]
    for s in (first, other):
        u, v = s.grasps[:, 0], s.grasps[:, 1]
        assert bool(((u >= -0.5) & (u < 159.5) & (v >= -0.5) & (v < 89.5)).all())
        assert bool((s.depth > 0).all())


def test_worker_processes_give_the_same_batches(tiny_shards):
    aug = Augmentation()
    with ShardDataset(tiny_shards, scale=0.0625, augment=aug, seed=3, cameras="realsense") as ds:
        serial = list(make_loader(ds, batch_size=2, shuffle=True, seed=11))
        parallel = list(make_loader(ds, batch_size=2, shuffle=True, seed=11, num_workers=2))
        clone = pickle.loads(pickle.dumps(ds))  # spawned workers receive a pickled dataset
        torch.testing.assert_close(clone[0].rgb, ds[0].rgb)
        clone.close()
    assert len(serial) == len(parallel) == 2
    for a, b in zip(serial, parallel, strict=True):
        assert [m.view for m in a.meta] == [m.view for m in b.meta]
        torch.testing.assert_close(a.rgb, b.rgb)
        torch.testing.assert_close(a.depth, b.depth)
        for ga, gb in zip(a.grasps, b.grasps, strict=True):
            torch.testing.assert_close(ga, gb)
    with pytest.raises(ConfigError, match="batch_size"):
        make_loader(ds, batch_size=0)


def test_manifest_hash_names_the_data(tiny_shards, tmp_path):
    with ShardDataset(tiny_shards) as a, ShardDataset(tiny_shards, scale=0.5) as b:
        assert a.manifest_hash == b.manifest_hash and len(a.manifest_hash) == 64
    with ShardDataset(tiny_shards, cameras="kinect") as c:
        assert c.manifest_hash != a.manifest_hash


def test_missing_or_broken_folders_raise_typed_errors(tiny_shards, tmp_path):
    with pytest.raises(SourceDataError, match="no manifest"):
        ShardDataset(tmp_path)
    copy = tmp_path / "copy"
    shutil.copytree(tiny_shards, copy)
    first = read_manifest(copy)["shards"][0]["file"]
    (copy / first).unlink()
    with pytest.raises(SourceDataError, match="missing"):
        ShardDataset(copy)


# ----------------------------------------------------------------------------- the view cache
def _same(a, b):
    for name in ("rgb", "depth", "depth_raw", "grasps"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert a.meta == b.meta


def test_a_cached_view_equals_the_uncached_one_exactly(tiny_shards, tmp_path):
    aug = Augmentation(hflip_prob=0.5, rotate_prob=1.0, max_rotation_deg=180.0)
    with (
        ShardDataset(tiny_shards, scale=SCALE, augment=aug, seed=5) as plain,
        ShardDataset(tiny_shards, scale=SCALE, augment=aug, seed=5, cache_dir=tmp_path) as cached,
    ):
        for index in (0, 3):
            path = cached.cache_path(index)
            assert path is not None and not path.exists()
            first = cached[index]  # prepared and written
            assert path.is_file()
            mtime = path.stat().st_mtime_ns
            _same(first, plain[index])
            cached.set_epoch(1)
            plain.set_epoch(1)
            again = cached[index]  # read back, augmented afresh
            assert path.stat().st_mtime_ns == mtime
            _same(again, plain[index])
            assert again.meta.extra["rotation"] != first.meta.extra["rotation"]
            cached.set_epoch(0)
            plain.set_epoch(0)
        # an un-augmented view is the prepared entry itself
    with ShardDataset(tiny_shards, scale=SCALE, cache_dir=tmp_path) as a, ShardDataset(tiny_shards, scale=SCALE) as b:
        _same(a[0], b[0])
        _same(a[0], b[0])  # second read from the cache


def test_a_changed_setting_or_shard_gets_a_new_entry(tiny_shards, tmp_path):
    from model_zoo.transforms import DepthFilter

    with ShardDataset(tiny_shards, scale=SCALE, cache_dir=tmp_path) as base:
        path = base.cache_path(0)
        base[0]
    variants = [
        {"scale": 0.0625},
        {"scale": SCALE, "depth_filter": DepthFilter(sigma_space=3.0)},
        {"scale": SCALE, "depth_filter": DepthFilter(fill="farthest")},
        {"image_size": (176, 96)},
    ]
    for kwargs in variants:
        with ShardDataset(tiny_shards, cache_dir=tmp_path, **kwargs) as other:
            assert other.cache_path(0) != path, kwargs
    # a rebuilt shard (new SHA-256 in the manifest) is a new entry too
    copy = tmp_path / "copy"
    shutil.copytree(tiny_shards, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["shards"][0]["sha256"] = "0" * 64
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with ShardDataset(copy, scale=SCALE, cache_dir=tmp_path) as changed:
        assert changed.views[0].view == base.views[0].view
        assert changed.cache_path(0) != path and changed.cache_path(0).parent.parent == path.parent.parent


def test_a_corrupt_entry_is_rebuilt(tiny_shards, tmp_path, caplog):
    with ShardDataset(tiny_shards, scale=SCALE) as plain:
        expected = plain[0]
    with ShardDataset(tiny_shards, scale=SCALE, cache_dir=tmp_path) as ds:
        ds[0]
        path = ds.cache_path(0)
        whole = path.read_bytes()
        for broken in (whole[: len(whole) // 2], b"", b"not an npz"):
            path.write_bytes(broken)
            with caplog.at_level("WARNING", logger="model_zoo.data"):
                _same(ds[0], expected)
            assert "rebuilding" in caplog.text
            caplog.clear()
            assert path.read_bytes() == whole  # rewritten whole
        # an entry with the wrong arrays (another layout) is rebuilt as well
        np.savez(path, rgb=np.zeros((3, 2, 2), np.float32))
        _same(ds[0], expected)
        assert not list(path.parent.glob("*.tmp"))


def test_refinement_at_load_time_is_the_pipelines_rule(tiny_shards, tmp_path):
    """``refine``: each view's force-closure labels go through the label pipeline's own refinement
    (depth sanity, top fraction, planar NMS) before scaling; the cache keys the rule."""
    from graspnet_planar.config import RefineConfig
    from graspnet_planar.pipeline import refine

    rule = RefineConfig(enabled=True)
    views = _shard_views(tiny_shards)
    with (
        ShardDataset(tiny_shards, scale=SCALE, refine=rule, cache_dir=tmp_path) as ds,
        ShardDataset(tiny_shards, scale=SCALE, cache_dir=tmp_path) as everything,
    ):
        assert ds.cache_key != everything.cache_key
        fewer = 0
        for index in range(len(ds)):
            key = ds.views[index]
            view = views[(key.scene, key.camera, key.view)]
            kept = refine(view.grasps[view.grasps.friction_coefficient > 0], view.depth(), view.intrinsics, rule)
            g = kept.fields()
            expected = np.stack([g[c] for c in ("u", "v", "d", "w", "h", "theta", "score")], axis=1)
            expected[:, [0, 1, 3, 4]] *= SCALE
            got = ds[index].grasps.numpy()
            np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-5)
            all_labels = len(everything[index].grasps)
            assert 0 < len(got) <= max(1, int(np.ceil(0.1 * all_labels)))
            fewer += len(got) < all_labels
        assert fewer == len(ds)
