"""Scoring end to end: label submissions on the tiny tree, reports, CLI and CI gates."""

from __future__ import annotations

import json
import shutil
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest
from click.testing import CliRunner

from benchmark.label_submission import write_label_submission
from benchmark.protocol import GRASPNET_1BILLION_V1, GRASPNET_PLANAR_V1
from benchmark.score import score_submission, scored_views
from benchmark.submission import Submission, SubmissionWriter
from graspnet_planar import Grasps6D, SubmissionError
from graspnet_planar.build import plan_shards, run_build
from graspnet_planar.cli import main
from graspnet_planar.config import load_config
from graspnet_planar.sources.graspnet import GraspNetDataset


@pytest.fixture(scope="module")
def shards(tiny_tree, tmp_path_factory):
    out = tmp_path_factory.mktemp("score_shards")
    with ProcessPoolExecutor(2) as pool:
        result = run_build(
            tiny_tree, out, plan_shards(tiny_tree, "realsense", [0, 1], load_config()), load_config(), pool
        )
    assert not result.failed
    return out


@pytest.fixture(scope="module")
def label_pred(shards, tmp_path_factory):
    return write_label_submission(shards, tmp_path_factory.mktemp("pred") / "labels", camera="realsense")


def test_labels_score_and_report(tiny_tree, label_pred):
    before = Submission.open(label_pred).sha256
    with ThreadPoolExecutor(2) as pool:
        report = score_submission(tiny_tree, label_pred, camera="realsense", scenes=[0, 1], split="custom",
                                  protocol=GRASPNET_PLANAR_V1, executor=pool)  # fmt: skip
    ds = GraspNetDataset(tiny_tree)
    expected_views = sum(len(scored_views(ds, s, "realsense", GRASPNET_PLANAR_V1)) for s in (0, 1))
    res = report["results"]
    assert res["views"] == expected_views == len(report["per_view"])
    assert 0.05 < res["AP"] <= 1.0
    assert set(res["AP_mu"]) == {"0.2", "0.4", "0.6", "0.8", "1", "1.2"}
    assert res["AP"] == pytest.approx(np.mean(list(res["AP_mu"].values())))
    assert report["protocol"]["name"] == "graspnet-planar-v1"
    assert report["submission"]["sha256"] == before and report["submission"]["format"] == "planar-v1"
    assert Submission.open(label_pred).sha256 == before  # the submission was not modified
    json.dumps(report)  # JSON-able


def test_6dof_labels_under_the_graspnet_protocol(tiny_tree, tmp_path):
    ds = GraspNetDataset(tiny_tree)
    pred = tmp_path / "six"
    with SubmissionWriter(pred, "graspnet-6dof", camera="kinect", meta={"method": "6-DoF labels"}) as writer:
        for view in ds.view_ids(0, "kinect"):
            grasps = Grasps6D.concatenate(list(ds.view_grasps(0, "kinect", view)))
            writer.write_view(0, "kinect", view, grasps)
    with ThreadPoolExecutor(1) as pool:
        report = score_submission(tiny_tree, pred, camera="kinect", scenes=[0], split="custom",
                                  protocol=GRASPNET_1BILLION_V1, executor=pool)  # fmt: skip
    assert report["results"]["views"] == len(ds.view_ids(0, "kinect"))
    assert report["results"]["AP"] > 0.05
    assert report["warnings"] == {"count": 0, "first": []}


def test_graspnet_protocol_scores_implausible_rows_with_warnings(tiny_tree, tmp_path):
    """Rows graspnetAPI scores (a fingertip behind the camera) are scored, as failures, and counted."""
    ds = GraspNetDataset(tiny_tree)
    pred = tmp_path / "six"
    with SubmissionWriter(pred, "graspnet-6dof", camera="kinect") as writer:
        for view in ds.view_ids(0, "kinect"):
            grasps = Grasps6D.concatenate(list(ds.view_grasps(0, "kinect", view)))
            behind = grasps[:1].replace(translation=[[0.0, 0.0, -0.3]], score=[2.0])  # ranked first, fails
            writer.write_view(0, "kinect", view, Grasps6D.concatenate([grasps, behind]))
    with ThreadPoolExecutor(1) as pool:
        report = score_submission(tiny_tree, pred, camera="kinect", scenes=[0], split="custom",
                                  protocol=GRASPNET_1BILLION_V1, executor=pool)  # fmt: skip
    n_views = len(ds.view_ids(0, "kinect"))
    assert report["results"]["views"] == n_views
    assert report["warnings"]["count"] == n_views
    assert "fingertip depth" in report["warnings"]["first"][0]
    assert 0.05 < report["results"]["AP"]


def test_invalid_submission_is_not_scored(tiny_tree, label_pred, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(label_pred, broken)
    victim = sorted(broken.rglob("*.npy"))[0]
    victim.unlink()
    with ThreadPoolExecutor(1) as pool, pytest.raises(SubmissionError, match="nothing was scored") as info:
        score_submission(tiny_tree, broken, camera="realsense", scenes=[0, 1], split="custom",
                         protocol=GRASPNET_PLANAR_V1, executor=pool)  # fmt: skip
    assert any(victim.name in str(p) for p in info.value.problems)


def test_cli_score_leaderboard_and_gates(tiny_tree, label_pred, tmp_path):
    runner = CliRunner()
    report = tmp_path / "r.json"
    args = ["bench", "score", "--root", str(tiny_tree), "--camera", "realsense", "--split", "custom", "--scenes",
            "0-1", "--pred", str(label_pred), "--json", str(report)]  # fmt: skip
    res = runner.invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "AP " in res.output and report.exists()
    ap = 100 * json.loads(report.read_text())["results"]["AP"]
    res = runner.invoke(main, ["bench", "leaderboard", str(report), "--format", "md"])
    assert res.exit_code == 0 and "GraspNet-Planar labels" in res.output
    res = runner.invoke(main, ["bench", "leaderboard", str(report), "--fail-under", f"AP={ap - 1:.2f}"])
    assert res.exit_code == 0
    res = runner.invoke(main, ["bench", "leaderboard", str(report), "--fail-under", f"AP={ap + 1:.2f}"])
    assert res.exit_code == 1 and "fail-under" in res.output
    res = runner.invoke(main, ["bench", "validate", str(label_pred), "--root", str(tiny_tree), "--camera", "realsense",
                               "--split", "custom", "--scenes", "0-1", "--protocol", "graspnet-planar-v1"])  # fmt: skip
    assert res.exit_code == 0 and res.output.startswith("OK:")


def test_cli_score_cache_dir_is_honoured_and_gives_the_same_report(tiny_tree, label_pred, tmp_path):
    """--cache-dir fills that folder with the scene's parsed SDFs; warm, cold and --no-cache agree."""
    runner = CliRunner()
    base = ["bench", "score", "--root", str(tiny_tree), "--camera", "realsense", "--split", "custom", "--scenes",
            "0-1", "--pred", str(label_pred), "--protocol", "graspnet-planar-v1",
            "--gt-cache-mb", "0"]  # fmt: skip  (the SDFs are read on every run: no warm ground truth)
    cache = tmp_path / "my-cache"
    per_view = []
    for i, extra in enumerate([["--cache-dir", str(cache)], ["--cache-dir", str(cache)], ["--no-cache"]]):
        res = runner.invoke(main, [*base, *extra, "--json", str(tmp_path / f"r{i}.json")])
        assert res.exit_code == 0, res.output
        per_view.append(json.loads((tmp_path / f"r{i}.json").read_text())["per_view"])
        if i == 0:
            ds = GraspNetDataset(tiny_tree)
            objects = {int(o) for s in (0, 1) for o in ds.annotation(s, "realsense", 0).object_ids}
            assert len(list((cache / "sdf-v1").glob("*.npz"))) == len(objects)
    assert per_view[0] == per_view[1] == per_view[2]
    res = runner.invoke(main, [*base, "--no-cache", "--cache-dir", str(cache)])
    assert res.exit_code == 2 and "exclude" in res.output


def test_scoring_imports_only_what_it_uses(tiny_tree, tmp_path):
    """``bench score`` in a fresh interpreter: no torch, open3d, trimesh, dask, fcl, and not all of
    scipy.spatial (only its compiled KD-tree, :mod:`graspnet_planar.kdtree`)."""
    import subprocess
    import sys

    ds = GraspNetDataset(tiny_tree)
    pred = tmp_path / "six"
    with SubmissionWriter(pred, "graspnet-6dof", camera="kinect") as writer:
        for view in ds.view_ids(0, "kinect"):
            writer.write_view(0, "kinect", view, Grasps6D.concatenate(list(ds.view_grasps(0, "kinect", view))))
    code = (
        "import sys\n"
        "from graspnet_planar.cli import main\n"
        f"args = ['bench', 'score', '--root', {str(tiny_tree)!r}, '--camera', 'kinect', '--split', 'custom',"
        f" '--scenes', '0', '--pred', {str(pred)!r}, '--protocol', 'graspnet-1billion-v1', '-j', '1',"
        f" '--cache-dir', {str(tmp_path / 'cache')!r}]\n"
        "try:\n    main(args)\nexcept SystemExit as exc:\n    assert not exc.code, exc.code\n"
        "heavy = ['torch', 'open3d', 'trimesh', 'dask', 'fcl', 'scipy.spatial', 'scipy.spatial.transform']\n"
        "print('LOADED', [m for m in heavy if m in sys.modules], 'scipy.spatial._ckdtree' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "LOADED [] True" in out.stdout, out.stdout + out.stderr
