"""End-to-end builds on a tiny synthetic tree: shards, manifest, resume, failures, Dask."""

from __future__ import annotations

import shutil
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from click.testing import CliRunner

from graspnet_planar.build import plan_shards, run_build, summarize_shards
from graspnet_planar.cli import main
from graspnet_planar.config import load_config
from graspnet_planar.executors import make_executor
from graspnet_planar.geometry.views import camera_tilt_deg
from graspnet_planar.shards import MANIFEST_NAME, ShardReader, read_manifest, shard_name, verify_shards
from graspnet_planar.sources.graspnet import GraspNetDataset


@pytest.fixture(scope="module")
def built(tiny_tree, tmp_path_factory):
    out = tmp_path_factory.mktemp("shards")
    config = load_config()
    plans = plan_shards(tiny_tree, "realsense", [0, 1], config)
    with ProcessPoolExecutor(2) as pool:
        result = run_build(tiny_tree, out, plans, config, pool)
    return out, plans, result


def test_build_writes_valid_shards(tiny_tree, built):
    out, plans, result = built
    assert not result.failed and len(result.built) == 2
    assert result.manifest == out / MANIFEST_NAME
    assert verify_shards(out) == []
    ds = GraspNetDataset(tiny_tree)
    for plan in plans:
        tilt = camera_tilt_deg(ds.camera_to_table(plan.scene, "realsense"))
        assert list(plan.views) == np.flatnonzero(tilt < 15).tolist() and len(plan.views) >= 2
        with ShardReader(out / shard_name(plan.scene, "realsense")) as reader:
            assert reader.view_ids() == list(plan.views)
            for view in reader:
                g = view.grasps
                assert len(g) > 0
                assert set(np.unique(g.friction_coefficient)) <= {0.2, 0.4, 0.6, 0.8, 1.0, 1.2}
                np.testing.assert_allclose(g.score, 1.1 - g.friction_coefficient)
                assert set(g.object_id.tolist()) <= set(view.object_ids.tolist())
                assert np.all(g.d > 0.3) and np.all(g.d < 0.8)
                # rectangles lie on their objects: the label mask under most centres is the object
                label = ds.label(plan.scene, "realsense", view.view)
                col = np.clip(np.round(g.u).astype(int), 0, label.shape[1] - 1)
                row = np.clip(np.round(g.v).astype(int), 0, label.shape[0] - 1)
                assert np.mean(label[row, col] == g.object_id + 1) > 0.8
                assert view.rgb_png == ds.image_bytes(plan.scene, "realsense", view.view, "rgb")
    rows = summarize_shards(out)
    assert [r["split"] for r in rows] == ["train"]
    assert rows[0]["images"] == sum(len(p.views) for p in plans)
    assert rows[0]["total_grasps"] == sum(s.grasps for s in result.built)


def test_resume_skips_complete_shards(tiny_tree, built, tmp_path):
    out, plans, _ = built
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    with ProcessPoolExecutor(1) as pool:
        again = run_build(tiny_tree, copy, plans, load_config(), pool)
    assert len(again.skipped) == 2 and not again.built
    assert read_manifest(copy)["config_hash"] == read_manifest(out)["config_hash"]
    # another config rebuilds
    other = load_config(overrides=["grasps.max_approach_deg=20"])
    with ProcessPoolExecutor(1) as pool:
        rebuilt = run_build(tiny_tree, copy, plans, other, pool)
    assert len(rebuilt.built) == 2 and not rebuilt.skipped
    assert verify_shards(copy) == []


def test_failed_scene_leaves_finished_shards_valid(tiny_tree, tmp_path):
    tree = tmp_path / "tree"
    shutil.copytree(tiny_tree, tree)
    broken = tree / "collision_label" / "scene_0001" / "collision_labels.npz"
    good = broken.read_bytes()
    broken.write_bytes(good[: len(good) // 2])  # truncated
    out = tmp_path / "out"
    config = load_config()
    plans = plan_shards(tree, "realsense", [0, 1], config)
    with ProcessPoolExecutor(2) as pool:
        result = run_build(tree, out, plans, config, pool)
    assert [p.scene for p, _ in result.failed] == [1]
    assert "collision_labels.npz" in result.failed[0][1]
    assert result.manifest is None and not (out / MANIFEST_NAME).exists()
    assert (out / shard_name(0, "realsense")).exists()
    assert not (out / shard_name(1, "realsense")).exists()
    assert not list(out.glob("*.tmp"))
    broken.write_bytes(good)
    with ProcessPoolExecutor(2) as pool:
        finished = run_build(tree, out, plans, config, pool)
    assert [s.scene for s in finished.skipped] == [0] and [s.scene for s in finished.built] == [1]
    assert verify_shards(out) == []


def test_dask_local_cluster_builds_the_same_shards(tiny_tree, built, tmp_path):
    _, plans, result = built
    with make_executor("dask", jobs=2) as pool:
        dask_result = run_build(tiny_tree, tmp_path, plans, load_config(), pool)
    assert not dask_result.failed
    for a, b in zip(sorted(result.built, key=lambda s: s.scene), sorted(dask_result.built, key=lambda s: s.scene),
                    strict=True):  # fmt: skip
        assert (a.views, a.grasps) == (b.views, b.grasps)
        with ShardReader(a.path) as ra, ShardReader(b.path) as rb:
            for va, vb in zip(ra, rb, strict=True):
                assert va.grasps == vb.grasps


def test_cli_build_inspect_verify_show(tiny_tree, tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli"
    res = runner.invoke(main, ["build", str(tiny_tree), "--camera", "kinect", "--scenes", "0", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "1 shards built" in res.output and "manifest:" in res.output
    res = runner.invoke(main, ["inspect", str(out)])
    assert res.exit_code == 0 and "train" in res.output and "kinect" in res.output
    assert runner.invoke(main, ["verify", str(out)]).exit_code == 0
    png = tmp_path / "view.png"
    with ShardReader(out / shard_name(0, "kinect")) as reader:
        view = reader.view_ids()[0]
    res = runner.invoke(main, ["show", str(out), "--scene", "0", "--view", str(view), "--out", str(png)])
    assert res.exit_code == 0, res.output
    from PIL import Image

    with Image.open(png) as img:
        assert img.size == (1280, 720)
    res = runner.invoke(main, ["build", str(tiny_tree), "--camera", "kinect", "--out", str(out), "--set",
                               "grasps.max_aproach_deg=10"])  # fmt: skip
    assert res.exit_code == 2 and "did you mean 'grasps.max_approach_deg'" in res.output
    (out / shard_name(0, "kinect")).write_bytes(b"garbage")
    res = runner.invoke(main, ["verify", str(out)])
    assert res.exit_code == 1 and "scene_0000_kinect.mcap" in res.output


def test_full_disk_names_the_file_and_leaves_no_shard(tiny_tree, tmp_path, monkeypatch):
    import errno

    from graspnet_planar import OutputError
    from graspnet_planar.build import build_shard
    from graspnet_planar.shards import shard as shard_module

    real_write = shard_module._HashingStream.write
    written = {"n": 0}

    def filling_write(self, data):  # type: ignore[no-untyped-def]
        written["n"] += len(data)
        if written["n"] > 200_000:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(self, data)

    monkeypatch.setattr(shard_module._HashingStream, "write", filling_write)
    plan = plan_shards(tiny_tree, "realsense", [0], load_config())[0]
    with pytest.raises(OutputError, match=r"scene_0000_realsense.mcap.tmp: cannot write view \d+ \(No space left"):
        build_shard(str(tiny_tree), str(tmp_path), plan, load_config())
    assert list(tmp_path.iterdir()) == []


def test_missing_source_file_names_it(tiny_tree, tmp_path):
    tree = tmp_path / "tree"
    shutil.copytree(tiny_tree, tree)
    plan = plan_shards(tree, "realsense", [0], load_config())[0]
    (tree / "scenes" / "scene_0000" / "realsense" / "rgb" / f"{plan.views[-1]:04d}.png").unlink()
    with ProcessPoolExecutor(1) as pool:
        result = run_build(tree, tmp_path / "out", [plan], load_config(), pool)
    assert len(result.failed) == 1
    assert f"rgb/{plan.views[-1]:04d}.png: rgb image is missing" in result.failed[0][1]
    assert not list((tmp_path / "out").glob("*.mcap*"))
