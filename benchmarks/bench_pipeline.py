"""Label pipeline cost per view on one core: the vectorised stages against a naive per-grasp loop.

    .venv/bin/python benchmarks/bench_pipeline.py ROOT [--scene 0] [--camera realsense] [--naive 300]
        [--model benchmark|exact]

ROOT is a GraspNet tree, e.g. written by
``graspnet-planar synth ROOT --scenes 0 --objects-per-scene 10 --num-objects 10 --label-density full``.
Prints the machine, date, command, the per-scene set-up (labels read and selected once per scene,
engines built), the per-view stages, seconds per view per core, peak RSS, and the naive loop's
cost for the same views (measured on a sample of grasps, extrapolated per grasp).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import datetime
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from machine_info import machine

from graspnet_planar.build import evaluator_poses, scene_models
from graspnet_planar.config import load_config
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.pipeline import build_view_labels, select_grasps, select_views, source_grasps
from graspnet_planar.sources.graspnet import GraspNetDataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root")
    parser.add_argument("--scene", type=int, default=0)
    parser.add_argument("--camera", default="realsense")
    parser.add_argument("--views", type=int, default=0, help="time only the first N selected views (0 = all)")
    parser.add_argument("--naive", type=int, default=300, help="grasps per view for the naive loop")
    parser.add_argument("--model", choices=["benchmark", "exact"], default="benchmark", help="rescore.model")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    config = load_config(overrides=[f'rescore.model="{args.model}"'])
    ds = GraspNetDataset(Path(args.root))
    scene, camera = args.scene, args.camera

    t0 = time.perf_counter()
    cam_to_table = ds.camera_to_table(scene, camera)
    views = select_views(cam_to_table, config.views.max_tilt_deg).tolist()
    if args.views:
        views = views[: args.views]
    intrinsics = ds.intrinsics(scene, camera)
    ann = ds.annotation(scene, camera, views[0])
    object_to_table = cam_to_table[views[0]][None] @ ann.poses
    candidates, slots = [], 0
    for i, (object_id, mask) in enumerate(zip(ann.object_ids.tolist(), ds.collision_labels(scene), strict=False)):
        labels = ds.grasp_labels(object_id)
        slots += labels.scores.size
        candidates.append(source_grasps(labels, mask, object_to_table[i], object_id, config.grasps))
        del labels
    pool = Grasps6D.concatenate(candidates)
    t_labels = time.perf_counter() - t0
    t0 = time.perf_counter()
    judged_ids = ds.annotation(scene, camera, 0).object_ids if args.model == "benchmark" else ann.object_ids
    geometry = scene_models(ds, judged_ids.tolist(), object_to_table, config)
    align, camera_poses = ds.cam0_wrt_table(scene, camera), ds.camera_poses(scene, camera)
    t_engines = time.perf_counter() - t0

    per_view, counts, naive_rate = [], [], []
    for view in views:
        t0 = time.perf_counter()
        poses = None
        if args.model == "benchmark":
            poses = evaluator_poses(ds.annotation(scene, camera, view).poses, align, camera_poses, len(judged_ids),
                                    scene, view)  # fmt: skip
        planar = build_view_labels(pool, cam_to_table[view], intrinsics, geometry, config, poses=poses)
        per_view.append(time.perf_counter() - t0)
        axis = cam_to_table[view][:3, 2]
        chosen = select_grasps(pool, axis, config.grasps.max_approach_deg)
        counts.append((len(chosen), len(planar)))
        sample = (
            chosen[np.linspace(0, len(chosen) - 1, min(args.naive, len(chosen))).astype(int)] if len(chosen) else chosen
        )
        t0 = time.perf_counter()
        for k in range(len(sample)):  # the same stages, one grasp at a time
            build_view_labels(sample[k : k + 1], cam_to_table[view], intrinsics, geometry, config, poses=poses)
        naive_rate.append((time.perf_counter() - t0) / max(len(sample), 1))
    rss_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2

    n = len(views)
    median_view = statistics.median(per_view)
    setup_per_view = (t_labels + t_engines) / n
    naive_view = statistics.median([r * c for r, (c, _) in zip(naive_rate, counts, strict=True)])
    print("# label pipeline, one core")
    print(f"machine: {machine()}")
    print(f"date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}")
    print(f"command: {' '.join(sys.argv)}")
    print(f"scene {scene} ({camera}): {len(ann.object_ids)} objects, {slots:,} label slots, {len(pool):,} valid")
    cands = int(statistics.median(c for c, _ in counts))
    kept = int(statistics.median(k for _, k in counts))
    print(
        f"views with tilt < {config.views.max_tilt_deg:g}°: {n}; median candidates per view {cands:,}, labels {kept:,}"
    )
    print()
    print("| step | seconds |")
    print("|---|---|")
    print(f"| per scene: read + select labels of all objects | {t_labels:.2f} |")
    engines = "read the evaluator's models (points, SDF files)" if args.model == "benchmark" else "build the engines"
    print(f"rescore.model = {args.model}")
    print(f"| per scene: {engines} | {t_engines:.2f} |")
    print(f"| per view: select, re-orient, project, round trip, re-score (median) | {median_view:.3f} |")
    print(f"| **per view, scene set-up amortised over {n} views** | **{median_view + setup_per_view:.3f}** |")
    print(f"| naive per-grasp loop, per view (median, extrapolated) | {naive_view:.2f} |")
    print()
    print(f"speed-up over the naive loop (per-view stages): {naive_view / median_view:.0f}x")
    print(f"peak RSS: {rss_gb:.2f} GB")


if __name__ == "__main__":
    main()
