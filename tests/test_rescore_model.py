"""rescore.model: labels judged as the benchmark scores them (issue 11), and ``graspnet-planar audit``.

The benchmark model's promise is checked against the benchmark itself (each label exported as a
planar-v1 submission row and scored alone by ``benchmark.evaluate.evaluate_view``) and, in
``test_rescore_model_oracle.py``, against graspnetAPI.
"""

from __future__ import annotations

import json
import subprocess
from concurrent.futures import Future

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import REPO, oracle_python

from benchmark.evaluate import SceneGroundTruth, evaluate_view
from benchmark.label_submission import write_label_submission
from benchmark.protocol import GRASPNET_PLANAR_V1
from benchmark.score import scene_view_grasps
from benchmark.submission import FORMATS, Submission
from graspnet_planar import ConfigError
from graspnet_planar.audit import audit_shards
from graspnet_planar.build import plan_shards, run_build
from graspnet_planar.cli import main
from graspnet_planar.config import load_config
from graspnet_planar.conversions import grasps6d_from_rows, grasps6d_to_rows
from graspnet_planar.pipeline import SUBMISSION_DTYPE, as_submitted, round_trip
from graspnet_planar.scoring.evaluator import EvaluatorScene
from graspnet_planar.shards import ShardReader, read_manifest
from graspnet_planar.sources.graspnet import GraspNetDataset

SCENE = 0


class _Serial:
    def submit(self, fn, *args):
        future: Future = Future()
        future.set_result(fn(*args))
        return future


def _build(tree, out, model):
    config = load_config(overrides=[f'rescore.model="{model}"'])
    result = run_build(tree, out, plan_shards(tree, "realsense", [SCENE], config), config, _Serial())
    assert not result.failed
    return out


@pytest.fixture(scope="module")
def benchmark_shards(tiny_tree, tmp_path_factory):
    return _build(tiny_tree, tmp_path_factory.mktemp("shards_benchmark"), "benchmark")


@pytest.fixture(scope="module")
def exact_shards(tiny_tree, tmp_path_factory):
    return _build(tiny_tree, tmp_path_factory.mktemp("shards_exact"), "exact")


def test_config_rescore_model_and_protocol():
    cfg = load_config()
    assert (cfg.rescore.model, cfg.rescore.protocol) == ("benchmark", "graspnet-planar-v1")
    assert load_config(overrides=['rescore.model="exact"', "rescore.approach_sweep=true"]).rescore.approach_sweep
    for overrides, message in [
        (['rescore.model="fcl"'], "rescore.model must be one of 'benchmark', 'exact'"),
        (['rescore.protocol="graspnet-9"'], "unknown protocol 'graspnet-9'"),
        (["rescore.approach_sweep=true"], "applies to rescore.model = 'exact' only"),
        (["rescore.friction_coefficients=[0.4, 0.8]"], "applies to rescore.model = 'exact' only"),
    ]:
        with pytest.raises(ConfigError, match=message):
            load_config(overrides=overrides)


def test_labels_are_rounded_as_planar_v1_stores_them():
    assert np.dtype(SUBMISSION_DTYPE) == np.dtype(FORMATS["planar-v1"].write_dtype)


def test_round_trip_is_the_benchmark_s_conversion(tiny_tree, benchmark_shards, tmp_path):
    """The grasp the pipeline judged is bit for bit the grasp the benchmark reads from the labels' submission."""
    write_label_submission(benchmark_shards, tmp_path / "sub", camera="realsense")
    ds = GraspNetDataset(tiny_tree)
    (entry,) = read_manifest(benchmark_shards)["shards"]
    with ShardReader(benchmark_shards / entry["file"]) as reader:
        labels = {v.view: v.grasps for v in reader}
    seen = 0
    with Submission.open(tmp_path / "sub") as submission:
        for view, _, grasps in scene_view_grasps(ds, submission, SCENE, "realsense", GRASPNET_PLANAR_V1):
            ours = round_trip(as_submitted(labels[view]), ds.intrinsics(SCENE, "realsense"), GRASPNET_PLANAR_V1)
            np.testing.assert_array_equal(ours.translation, grasps.translation)
            np.testing.assert_array_equal(ours.rotation, grasps.rotation)
            np.testing.assert_array_equal(ours.width, grasps.width)
            np.testing.assert_array_equal(ours.depth, grasps.depth)
            seen += len(grasps)
    assert seen > 50


def test_every_benchmark_label_scores_its_mu_in_the_benchmark(tiny_tree, benchmark_shards, tmp_path):
    """Each label (a sample of up to 40 per view), submitted alone, is scored by evaluate_view with exactly its μ.

    Fails on the pipeline before issue 11 (exact models on the grasp before projection: about one
    label in three gets another μ)."""
    write_label_submission(benchmark_shards, tmp_path / "sub", camera="realsense")
    ds = GraspNetDataset(tiny_tree)
    gt = SceneGroundTruth.load(ds, SCENE, "realsense", GRASPNET_PLANAR_V1)
    (entry,) = read_manifest(benchmark_shards)["shards"]
    with ShardReader(benchmark_shards / entry["file"]) as reader:
        labels = {v.view: v.grasps for v in reader}
    rng = np.random.default_rng(3)
    checked = 0
    with Submission.open(tmp_path / "sub") as submission:
        for view, rows, grasps in scene_view_grasps(ds, submission, SCENE, "realsense", GRASPNET_PLANAR_V1):
            for i in rng.choice(len(grasps), size=min(40, len(grasps)), replace=False).tolist():
                result = evaluate_view(grasps[[i]], gt, view, GRASPNET_PLANAR_V1, stored_dtype=rows.dtype)
                assert result.friction_coefficient.tolist() == [labels[view].friction_coefficient[i]], (view, i)
                checked += 1
    assert checked >= 60


def test_audit_agrees_with_benchmark_labels_and_not_with_exact_ones(tiny_tree, benchmark_shards, exact_shards):
    ours = audit_shards(benchmark_shards, tiny_tree)
    assert ours.overall.labels == ours.total_labels > 50
    assert ours.overall.mu_equal_share == ours.overall.collision_free_share == 1.0
    assert sum(a.labels for a in ours.per_object.values()) == ours.overall.labels
    exact = audit_shards(exact_shards, tiny_tree, sample=100, seed=1)
    assert exact.overall.labels == 100
    assert exact.overall.mu_equal_share < 0.97  # the exact models disagree with the evaluator
    assert exact.overall.mu_equal_share <= exact.overall.mu_within_one_step_share <= 1.0


def test_cli_audit_prints_shares_and_gates_on_the_threshold(tiny_tree, benchmark_shards, exact_shards, tmp_path):
    runner = CliRunner()
    res = runner.invoke(main, ["audit", str(benchmark_shards), "--root", str(tiny_tree), "--sample", "40",
                               "--json", str(tmp_path / "a.json")])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "40 of" in res.output and "re-judged with graspnet-planar-v1" in res.output
    assert "all" in res.output and "100.0%" in res.output
    figures = json.loads((tmp_path / "a.json").read_text())
    assert figures["overall"] == {"labels": 40, "collision_free": 1.0, "mu_equal": 1.0, "mu_within_one_step": 1.0}
    res = runner.invoke(main, ["audit", str(benchmark_shards), "--root", str(tiny_tree), "--sample", "40",
                               "--min-agreement", "1"])  # fmt: skip
    assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["audit", str(exact_shards), "--root", str(tiny_tree), "--sample", "60"])
    assert res.exit_code == 1, res.output
    assert "is below --min-agreement 0.97" in res.output
    res = runner.invoke(main, ["audit", str(exact_shards), "--root", str(tiny_tree), "--sample", "60",
                               "--min-agreement", "0.2"])  # fmt: skip
    assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["audit", str(exact_shards), "--root", str(tiny_tree / "nowhere")])
    assert res.exit_code == 2 and "does not exist" in res.output


JUDGE = REPO / "tests" / "oracle" / "graspnetapi_judge.py"


def test_benchmark_labels_match_graspnetapi_label_by_label(tiny_tree, benchmark_shards, tmp_path):
    """Parity with graspnetAPI 1.2.11 (oracle venv): labels of a scene (a sample), exported as the planar
    track exports it, judged by graspnetAPI's own assignment, ``collision_detection`` and dex-net
    ``get_grasp_score`` with no NMS and no top-k, gets exactly the label's μ; our evaluator's verdict
    (collision, empty, μ) is graspnetAPI's on the same rows."""
    write_label_submission(benchmark_shards, tmp_path / "sub", camera="realsense")
    ds = GraspNetDataset(tiny_tree)
    (entry,) = read_manifest(benchmark_shards)["shards"]
    with ShardReader(benchmark_shards / entry["file"]) as reader:
        labels = {v.view: v.grasps for v in reader}
    inputs, picked = {}, {}
    rng = np.random.default_rng(5)
    with Submission.open(tmp_path / "sub") as submission:
        for view, _, grasps in scene_view_grasps(ds, submission, SCENE, "realsense", GRASPNET_PLANAR_V1):
            # a sample (dex-net's force closure takes ~0.3 s a grasp), always the best and worst μ
            mu = labels[view].friction_coefficient
            extremes = [int(np.argmin(mu)), int(np.argmax(mu))]
            picked[view] = np.unique(np.concatenate([extremes, rng.choice(len(grasps), size=14, replace=False)]))
            inputs[f"rows_{view:04d}"] = grasps6d_to_rows(grasps[picked[view]])
    np.savez(tmp_path / "in.npz", **inputs)
    proc = subprocess.run(
        [oracle_python(), str(JUDGE), str(tiny_tree), "realsense", str(SCENE), str(tmp_path / "in.npz"),
         str(tmp_path / "out.npz")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    gt = SceneGroundTruth.load(ds, SCENE, "realsense", GRASPNET_PLANAR_V1)
    evaluator = EvaluatorScene(gt.object_ids, gt.model_points, gt.contact_finders, gt.table_points, GRASPNET_PLANAR_V1)
    with np.load(tmp_path / "out.npz") as theirs:
        for key, rows in inputs.items():
            view = int(key[5:])
            np.testing.assert_array_equal(theirs[f"scores_{key[5:]}"], labels[view].friction_coefficient[picked[view]])
            assert not theirs[f"collision_{key[5:]}"].any()
            ours = evaluator.judge(grasps6d_from_rows(rows), gt.object_poses[view], gt.table_poses[view])
            np.testing.assert_array_equal(ours.object_index, theirs[f"object_{key[5:]}"])
            np.testing.assert_array_equal(ours.friction_coefficient, theirs[f"scores_{key[5:]}"])
    assert sum(len(v) for v in picked.values()) >= 30
