"""Label-by-label agreement of GraspNet-Planar labels with graspnetAPI 1.2.11 (the oracle venv).

    python benchmarks/label_agreement.py ROOT --scenes 0,100 [--camera realsense] [--model benchmark]
        [--oracle .oracle-venv/bin/python] [--work DIR] [--json OUT.json] [--shards BUILT]

Builds the labels of ``ROOT`` (a GraspNet tree, e.g. ``make demo``'s or one written by
``graspnet-planar synth --models``) with ``rescore.model = MODEL``, exports every label the way a
planar submission reaches the benchmark (``write_label_submission``: planar-v1 rows in float32,
then ``benchmark.score.scene_view_grasps``: ``planar_to_grasps6d`` with the protocol's grasp depth
δ = 0.02 m, width ``w·d/f``), and has graspnetAPI judge each one with its own code
(``tests/oracle/graspnetapi_judge.py``: the assignment, ``collision_detection`` and dex-net's
``get_grasp_score``, with no NMS and no top-k). Printed per data set: labels checked, share
collision-free and not empty, share at the label's μ, share within one μ step; and the same
shares from our evaluator (``graspnet_planar.audit``), which must match graspnetAPI's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
JUDGE = REPO / "tests" / "oracle" / "graspnetapi_judge.py"


class _Serial:
    """An executor that runs each job in this process, in order (the build's seam takes any)."""

    def __enter__(self) -> _Serial:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def submit(self, fn: Any, *args: Any) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args))
        except Exception as exc:  # reported by run_build
            future.set_exception(exc)
        return future


def agreement(
    root: Path, scenes: list[int], camera: str, model: str, oracle: str, work: Path, shards: Path | None = None
) -> dict[str, Any]:
    from benchmark.label_submission import write_label_submission
    from benchmark.protocol import get_protocol
    from benchmark.score import scene_view_grasps
    from benchmark.submission import Submission
    from graspnet_planar.audit import audit_shards
    from graspnet_planar.build import plan_shards, run_build
    from graspnet_planar.config import load_config
    from graspnet_planar.conversions import grasps6d_to_rows
    from graspnet_planar.shards import ShardReader, read_manifest
    from graspnet_planar.sources.graspnet import GraspNetDataset

    config = load_config(overrides=[f'rescore.model="{model}"'] if shards is None else [])
    protocol = get_protocol(config.rescore.protocol)
    plans = plan_shards(root, camera, scenes, config)
    build_seconds = 0.0
    if shards is None:  # build them here
        shards = work / f"shards-{model}"
        t0 = time.perf_counter()
        result = run_build(root, shards, plans, config, _Serial())  # type: ignore[arg-type]
        if result.failed:
            raise SystemExit(f"build failed: {result.failed}")
        build_seconds = time.perf_counter() - t0
    submission_dir = work / f"submission-{model}"
    write_label_submission(shards, submission_dir, camera=camera, overwrite=True)
    ds = GraspNetDataset(root)
    manifest = read_manifest(shards)
    label_mu, oracle_mu, oracle_collision = [], [], []
    with Submission.open(submission_dir) as submission:
        for entry in manifest["shards"]:
            scene = int(entry["scene"])
            with ShardReader(shards / entry["file"]) as reader:
                labels = {v.view: v.grasps for v in reader}
            inputs = {}
            for view, _rows, grasps in scene_view_grasps(ds, submission, scene, camera, protocol):
                if view not in labels:
                    continue
                if len(grasps) != len(labels[view]):
                    raise SystemExit(f"scene {scene} view {view}: {len(grasps)} rows for {len(labels[view])} labels")
                inputs[f"rows_{view:04d}"] = grasps6d_to_rows(grasps)
                label_mu.append(labels[view].friction_coefficient)
            src, out = work / f"judge-in-{model}-{scene}.npz", work / f"judge-out-{model}-{scene}.npz"
            np.savez(src, **inputs)
            proc = subprocess.run([oracle, str(JUDGE), str(root), camera, str(scene), str(src), str(out)],
                                  capture_output=True, text=True)  # fmt: skip
            if proc.returncode:
                raise SystemExit(f"oracle failed on scene {scene}:\n{proc.stderr[-3000:]}")
            with np.load(out) as judged:
                for key in sorted(inputs):
                    tag = key[5:]
                    oracle_mu.append(judged[f"scores_{tag}"])
                    oracle_collision.append(judged[f"collision_{tag}"])
    mu, theirs, collided = np.concatenate(label_mu), np.concatenate(oracle_mu), np.concatenate(oracle_collision)
    step = float(np.min(np.diff(protocol.friction_coefficients)))
    ours = audit_shards(shards, root, protocol=protocol).overall
    n = int(mu.size)
    return {
        "model": model,
        "labels": n,
        "views": sum(len(p.views) for p in plans),
        "build_seconds": round(build_seconds, 2),
        "graspnetapi": {
            "collision_free": float(np.mean(~collided)) if n else 1.0,
            "mu_equal": float(np.mean(np.abs(theirs - mu) < 1e-6)) if n else 1.0,
            "mu_within_one_step": float(np.mean((theirs > 0) & (np.abs(theirs - mu) <= step + 1e-6))) if n else 1.0,
        },
        "ours": {
            "collision_free": ours.collision_free_share,
            "mu_equal": ours.mu_equal_share,
            "mu_within_one_step": ours.mu_within_one_step_share,
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("root", type=Path)
    parser.add_argument("--scenes", default="0,100")
    parser.add_argument("--camera", default="realsense")
    parser.add_argument("--model", action="append", choices=["benchmark", "exact"],
                        help="rescore.model (repeatable; default both)")  # fmt: skip
    parser.add_argument("--oracle", default=os.environ.get("GRASPNET_PLANAR_ORACLE",
                                                           str(REPO / ".oracle-venv" / "bin" / "python")))  # fmt: skip
    parser.add_argument("--work", type=Path, default=None, help="Folder for shards and submissions (default: temp)")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--shards", type=Path, default=None,
                        help="Judge these shards (built elsewhere, e.g. by an older version); no build")  # fmt: skip
    args = parser.parse_args()
    from graspnet_planar.ranges import parse_id_ranges

    scenes = parse_id_ranges(args.scenes, what="--scenes")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        if args.shards is not None:
            rows.append(agreement(args.root, scenes, args.camera, "given", args.oracle, work, args.shards))
        for model in [] if args.shards is not None else args.model or ["benchmark", "exact"]:
            rows.append(agreement(args.root, scenes, args.camera, model, args.oracle, work))
    print(f"{'model':<10} {'labels':>7} {'views':>6}  graspnetAPI: {'free':>7} {'same μ':>7} {'±1 step':>7}"
          f"   ours: {'free':>7} {'same μ':>7}")  # fmt: skip
    for r in rows:
        g, o = r["graspnetapi"], r["ours"]
        print(f"{r['model']:<10} {r['labels']:>7} {r['views']:>6}  {'':12} {g['collision_free']:>7.1%} "
              f"{g['mu_equal']:>7.1%} {g['mu_within_one_step']:>7.1%}   {'':5} {o['collision_free']:>7.1%} "
              f"{o['mu_equal']:>7.1%}")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
