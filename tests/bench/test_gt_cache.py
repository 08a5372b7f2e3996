"""Warm ground truth: a scene's SceneGroundTruth is loaded once and reused across submissions,
reloaded when its files change, and the LRU keeps to its byte bound."""

from __future__ import annotations

import json
import logging
import os
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from benchmark.evaluate import GroundTruthCache, SceneGroundTruth
from benchmark.protocol import GRASPNET_1BILLION_V1
from benchmark.submission import SubmissionWriter
from graspnet_planar.cli import main
from graspnet_planar.sources.graspnet import GraspNetDataset

CAMERA = "realsense"


@pytest.fixture
def tree(tiny_tree, tmp_path):
    """A private copy of the tiny tree (its files are modified here)."""
    return shutil.copytree(tiny_tree, tmp_path / "tree")


def _bump_mtime(path):
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))


def _same(a: SceneGroundTruth, b: SceneGroundTruth) -> bool:
    return (np.array_equal(a.object_ids, b.object_ids)
            and all(np.array_equal(x, y) for x, y in zip(a.model_points, b.model_points, strict=True))
            and all(np.array_equal(a.object_poses[v], b.object_poses[v]) for v in a.views))  # fmt: skip


def test_second_get_does_not_reload(tree):
    cache = GroundTruthCache(2**30)
    first = cache.get(GraspNetDataset(tree), 0, CAMERA, GRASPNET_1BILLION_V1)
    second = cache.get(GraspNetDataset(tree), 0, CAMERA, GRASPNET_1BILLION_V1)
    assert (cache.loads, cache.hits) == (1, 1)
    assert second is first
    assert _same(first, SceneGroundTruth.load(GraspNetDataset(tree), 0, CAMERA, GRASPNET_1BILLION_V1))
    assert cache.nbytes == first.nbytes > sum(f.sdf.values.nbytes for f in first.contact_finders)


@pytest.mark.parametrize("changed", ["annotation", "camera_poses", "sdf", "removed view"])
def test_a_changed_tree_reloads(tree, changed):
    cache = GroundTruthCache(2**30)
    ds = GraspNetDataset(tree)
    first = cache.get(ds, 0, CAMERA, GRASPNET_1BILLION_V1)
    camera_dir = tree / "scenes" / "scene_0000" / CAMERA
    if changed == "annotation":
        _bump_mtime(camera_dir / "annotations" / "0002.xml")
    elif changed == "camera_poses":
        _bump_mtime(camera_dir / "camera_poses.npy")
    elif changed == "sdf":
        _bump_mtime(tree / "models" / f"{int(first.object_ids[-1]):03d}" / "textured.sdf")
    else:
        (camera_dir / "annotations" / "0003.xml").unlink()
    again = cache.get(GraspNetDataset(tree), 0, CAMERA, GRASPNET_1BILLION_V1)
    assert cache.loads == 2 and again is not first
    assert cache.get(GraspNetDataset(tree), 0, CAMERA, GRASPNET_1BILLION_V1) is again and cache.loads == 2
    if changed == "removed view":
        assert again.views == [0, 1, 2]


def test_other_protocol_point_parameters_are_other_entries(tree):
    import dataclasses

    cache = GroundTruthCache(2**30)
    ds = GraspNetDataset(tree)
    cache.get(ds, 0, CAMERA, GRASPNET_1BILLION_V1)
    cache.get(ds, 0, CAMERA, dataclasses.replace(GRASPNET_1BILLION_V1, voxel_size=0.01))
    assert cache.loads == 2 and len(cache) == 2


def test_lru_evicts_by_bytes(tree):
    ds = GraspNetDataset(tree)
    sizes = [SceneGroundTruth.load(ds, s, CAMERA, GRASPNET_1BILLION_V1).nbytes for s in (0, 1)]
    # room for the larger one, not for both: each get of the other scene evicts
    cache = GroundTruthCache(max(sizes) + min(sizes) // 2)
    cache.get(ds, 0, CAMERA, GRASPNET_1BILLION_V1)
    cache.get(ds, 1, CAMERA, GRASPNET_1BILLION_V1)
    assert len(cache) == 1 and cache.nbytes == sizes[1]
    cache.get(ds, 0, CAMERA, GRASPNET_1BILLION_V1)
    assert cache.loads == 3 and len(cache) == 1
    # room for both: the least recently used goes first when a third would not fit
    roomy = GroundTruthCache(sum(sizes))
    roomy.get(ds, 0, CAMERA, GRASPNET_1BILLION_V1)
    roomy.get(ds, 1, CAMERA, GRASPNET_1BILLION_V1)
    roomy.get(ds, 0, CAMERA, GRASPNET_1BILLION_V1)  # 0 is now the most recent
    assert (roomy.loads, len(roomy), roomy.nbytes) == (2, 2, sum(sizes))


def test_a_scene_larger_than_the_bound_is_not_kept(tree):
    cache = GroundTruthCache(1024)
    cache.get(GraspNetDataset(tree), 0, CAMERA, GRASPNET_1BILLION_V1)
    cache.get(GraspNetDataset(tree), 0, CAMERA, GRASPNET_1BILLION_V1)
    assert (cache.loads, len(cache)) == (2, 0)


def _six_dof_submission(tree, path, rng):
    ds = GraspNetDataset(tree)
    from graspnet_planar.grasps import Grasps6D

    with SubmissionWriter(path, "graspnet-6dof", camera=CAMERA) as writer:
        for scene in (0, 1):
            for view in ds.view_ids(scene, CAMERA):
                labels = Grasps6D.concatenate(list(ds.view_grasps(scene, CAMERA, view, friction_threshold=1.2)))
                pick = labels[rng.permutation(len(labels))[:60]]
                writer.write_view(scene, CAMERA, view, pick.replace(score=rng.random(len(pick))))
    return path


def test_bench_score_with_several_submissions_loads_each_scene_once(tree, tmp_path, caplog, rng):
    a = _six_dof_submission(tree, tmp_path / "a", rng)
    b = _six_dof_submission(tree, tmp_path / "b", rng)
    args = ["bench", "score", "--root", str(tree), "--camera", CAMERA, "--split", "custom", "--scenes", "0-1",
            "--protocol", "graspnet-1billion-v1", "--pred", str(a), "--pred", str(b), "--pred", str(a),
            "--json", str(tmp_path / "a.json"), "--json", str(tmp_path / "b.json"),
            "--json", str(tmp_path / "a2.json")]  # fmt: skip
    with caplog.at_level(logging.INFO, logger="benchmark.evaluate.ground_truth"):
        res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    messages = [r.getMessage() for r in caplog.records if r.name == "benchmark.evaluate.ground_truth"]
    assert sum("ground truth loaded" in m for m in messages) == 2  # scenes 0 and 1, once each
    assert sum("reused from memory" in m for m in messages) == 4  # two more submissions × two scenes
    reports = {k: json.loads((tmp_path / f"{k}.json").read_text()) for k in ("a", "b", "a2")}
    assert reports["a"]["per_view"] == reports["a2"]["per_view"]
    # the warm reports equal a cold, cache-less run of the same submission
    cold = tmp_path / "cold.json"
    res = CliRunner().invoke(main, [*args[:12], "--pred", str(b), "--json", str(cold), "--gt-cache-mb", "0"])
    assert res.exit_code == 0, res.output
    assert json.loads(cold.read_text())["per_view"] == reports["b"]["per_view"]


def test_bench_score_json_count_must_match(tree, tmp_path, rng):
    a = _six_dof_submission(tree, tmp_path / "a", rng)
    res = CliRunner().invoke(main, ["bench", "score", "--root", str(tree), "--camera", CAMERA, "--split", "custom",
                                    "--scenes", "0", "--pred", str(a), "--pred", str(a), "--json",
                                    str(tmp_path / "x.json")])  # fmt: skip
    assert res.exit_code == 2 and "once per --pred" in res.output
