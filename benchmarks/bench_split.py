"""Benchmark of scoring a whole split's shape: several scenes × many views, ``bench score`` with
``-j 1``, ``-j 2`` and ``--executor dask -j 2`` (a real LocalCluster), plus a warm second submission;
and the projection to the real ``test`` split (90 scenes × 256 views per camera).

The tree is ``--root`` (e.g. one written by ``graspnet-planar synth --label-density tiny``); every
view gets ``--per-view`` 6-DoF predictions (the mix of ``bench_evaluate.py``) in one
``graspnet-6dof`` submission. Each ``bench score`` run is a fresh process (the SDF cache warm: it is
filled before the timed runs); the three reports must be identical. Then, in this process, the
same submission scored twice with the ground-truth cache: the first and the second submission's
time.

Projection: a scene costs ``a + b·views`` (``a`` = loading its ground truth, measured here per
scene; ``b`` = the rest per view, from the ``-j 1`` run); the real split is
``90·(a + 256·b)`` on one core and ``⌈90/16⌉·(a + 256·b)`` on 16 (ideal scaling: scenes are
independent). graspnetAPI's ``a'`` and ``b'`` come from ``--oracle-npz`` (the ``theirs.npz`` that
``bench_evaluate.py --whole-process --keep`` leaves: ``setup_seconds`` and the per-view
``seconds_NNNN`` of its ``eval_scene`` replay), measured on that subset and extrapolated the same
way.

    .venv/bin/python benchmarks/bench_split.py --root TREE [--per-view 1000] [--oracle-npz theirs.npz]
        [--pred KEPT_SUBMISSION]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import datetime
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_evaluate import predictions
from machine_info import machine

REPO = Path(__file__).resolve().parents[1]
CAMERA = "realsense"
REAL_SCENES, REAL_VIEWS = 90, 256


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--per-view", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pred", type=Path, default=None,
                        help="keep the submission here and reuse it on later runs (written when missing)")  # fmt: skip
    parser.add_argument("--oracle-npz", type=Path, default=None, help="graspnetAPI timings (bench_evaluate --keep)")
    args = parser.parse_args()

    from benchmark.evaluate import SceneGroundTruth
    from benchmark.protocol import GRASPNET_1BILLION_V1 as protocol
    from benchmark.score import score_submission
    from benchmark.submission import SubmissionWriter
    from graspnet_planar.cache import ArrayCache
    from graspnet_planar.executors import InlineExecutor
    from graspnet_planar.sources.graspnet import GraspNetDataset

    work = Path(tempfile.mkdtemp(prefix="bench_split_"))
    cache = ArrayCache(work / "cache")
    ds = GraspNetDataset(args.root, cache=cache)
    scenes = ds.scene_ids()
    views = {s: ds.view_ids(s, CAMERA) for s in scenes}
    n_views = sum(len(v) for v in views.values())
    pred = args.pred if args.pred is not None else work / "pred"
    if (pred / "submission.json").is_file():
        print(f"{len(scenes)} scenes, {n_views} views: reusing the submission in {pred}", flush=True)
    else:
        rng = np.random.default_rng(args.seed)
        t0 = time.perf_counter()
        with SubmissionWriter(pred, "graspnet-6dof", camera=CAMERA) as writer:
            for s in scenes:
                for v in views[s]:
                    writer.write_view(s, CAMERA, v, predictions(args.root, v, args.per_view, rng, scene=s))
        print(f"{len(scenes)} scenes, {n_views} views, {args.per_view} predictions each: written in "
              f"{time.perf_counter() - t0:.0f} s", flush=True)  # fmt: skip
    # the SDF cache filled (untimed), and a: loading a scene's ground truth with it warm
    load_s = []
    for s in scenes:
        SceneGroundTruth.load(ds, s, CAMERA, protocol)
        t1 = time.perf_counter()
        SceneGroundTruth.load(ds, s, CAMERA, protocol)
        load_s.append(time.perf_counter() - t1)
    a = float(np.median(load_s))

    ids = ",".join(map(str, scenes))
    base = [sys.executable, "-m", "graspnet_planar", "bench", "score", "--root", str(args.root), "--camera", CAMERA,
            "--split", "custom", "--scenes", ids, "--pred", str(pred), "--protocol", protocol.name,
            "--cache-dir", str(cache.folder)]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    runs = {"-j 1": ["-j", "1"], "-j 2": ["-j", "2"], "--executor dask -j 2": ["--executor", "dask", "-j", "2"]}
    seconds, reports = {}, {}
    for name, extra in runs.items():
        out = work / f"{name.replace(' ', '_')}.json"
        t1 = time.perf_counter()
        done = subprocess.run([*base, *extra, "--json", str(out)], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE)  # fmt: skip
        seconds[name] = time.perf_counter() - t1
        if done.returncode:
            raise SystemExit(f"{name} failed:\n{done.stderr.decode()[-3000:]}")
        reports[name] = json.loads(out.read_text())["per_view"]
        print(f"{name}: {seconds[name]:.1f} s", flush=True)
    same = all(r == reports["-j 1"] for r in reports.values())

    # a warm second submission (the same rows; the ground truth stays in this process)
    warm: list[float] = []
    with InlineExecutor() as pool:
        for _ in range(2):
            t1 = time.perf_counter()
            score_submission(args.root, pred, camera=CAMERA, scenes=scenes, split="custom", protocol=protocol,
                             executor=pool, cache=cache, gt_cache_mb=8192)  # fmt: skip
            warm.append(time.perf_counter() - t1)

    b = (seconds["-j 1"] / len(scenes) - a) / (n_views / len(scenes))
    per_scene = a + REAL_VIEWS * b
    shutil.rmtree(work, ignore_errors=True)

    print()
    print(f"machine: {machine()}")
    print(f"date:    {datetime.datetime.now().isoformat(timespec='seconds')}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    print(f"tree:    {args.root}: {len(scenes)} scenes × {n_views // len(scenes)} views, {args.per_view} 6-DoF "
          f"predictions per view; protocol {protocol.name}; SDF cache warm")  # fmt: skip
    print()
    print("| run | wall s | s per view | reports identical to -j 1 |")
    print("|---|---|---|---|")
    for name, sec in seconds.items():
        identical = "yes" if reports[name] == reports["-j 1"] else "NO"
        print(f"| `bench score {name}` | {sec:.1f} | {sec / n_views:.4f} | {identical} |")
    print(f"| in one process, 1st submission | {warm[0]:.1f} | {warm[0] / n_views:.4f} | |")
    print(f"| in one process, 2nd submission (warm ground truth) | {warm[1]:.1f} | {warm[1] / n_views:.4f} | |")
    print()
    print(f"per scene: ground truth load a = {a:.2f} s (median), per view b = {b * 1000:.1f} ms")
    print()
    print(f"| projected: real test split, {REAL_SCENES} scenes × {REAL_VIEWS} views | 1 core | 16 cores |")
    print("|---|---|---|")
    per16 = math.ceil(REAL_SCENES / 16)
    print(f"| ours | {REAL_SCENES * per_scene / 60:.0f} min | {per16 * per_scene / 60:.1f} min |")
    if args.oracle_npz is not None:
        theirs = np.load(args.oracle_npz)
        a_t = float(theirs["setup_seconds"])
        b_t = float(np.median([float(theirs[k]) for k in theirs.files if k.startswith("seconds_")]))
        per_scene_t = a_t + REAL_VIEWS * b_t
        print(f"| graspnetAPI (a' = {a_t:.1f} s, b' = {b_t:.2f} s/view, measured on one scene, extrapolated) "
              f"| {REAL_SCENES * per_scene_t / 3600:.1f} h | {per16 * per_scene_t / 3600:.2f} h |")  # fmt: skip
    if not same:
        raise SystemExit("the reports differ between executors")


if __name__ == "__main__":
    main()
