"""Where one view's scoring time goes: CPU ms per view of each step of ``evaluate_view``.

Loads a scene's ground truth once (warm SDF cache), reads a prediction folder, scores every view
``--repeats`` times in this process (pinned to one core, single-threaded BLAS) and prints, for
the fastest pass, the CPU time per view of each timed step (nested steps are indented and are
part of their parent). Every pass must give the same precision arrays.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_view_steps.py --root TREE --pred PRED [--scene 0]
        [--camera realsense] [--repeats 3]

To compare two versions of the code, run it from each checkout in turn (``PYTHONPATH=CHECKOUT``).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import collections
import functools
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from machine_info import machine


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, required=True, help="the GraspNet tree")
    parser.add_argument("--pred", type=Path, required=True, help="a prediction folder (submission)")
    parser.add_argument("--scene", type=int, default=0)
    parser.add_argument("--camera", default="realsense")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})

    import benchmark.evaluate.view as view
    from benchmark.evaluate.ground_truth import SceneGroundTruth
    from benchmark.protocol import GRASPNET_1BILLION_V1
    from benchmark.score import scene_view_grasps
    from benchmark.submission import Submission
    from graspnet_planar.cache import default_cache
    from graspnet_planar.scoring import evaluator
    from graspnet_planar.scoring.collision.points import PointCollisionChecker
    from graspnet_planar.scoring.sdf import StackedSdfContactFinder
    from graspnet_planar.sources.graspnet import GraspNetDataset

    protocol = GRASPNET_1BILLION_V1
    dataset = GraspNetDataset(args.root, cache=default_cache())
    t0 = time.process_time()
    gt = SceneGroundTruth.load(dataset, args.scene, args.camera, protocol)
    load_s = time.process_time() - t0
    with Submission.open(args.pred) as submission:
        items = [(v, rows.dtype, g) for v, rows, g in scene_view_grasps(dataset, submission, args.scene, args.camera,
                                                                          protocol)]  # fmt: skip

    spent: collections.Counter[str] = collections.Counter()
    labels: list[str] = []

    def timed(owner: Any, name: str, label: str) -> None:
        inner: Callable[..., Any] = getattr(owner, name)

        @functools.wraps(inner)
        def wrapper(*a: Any, **k: Any) -> Any:
            start = time.process_time()
            try:
                return inner(*a, **k)
            finally:
                spent[label] += time.process_time() - start

        setattr(owner, name, wrapper)
        labels.append(label)

    timed(view, "evaluate_view", "evaluate_view (all)")
    timed(view, "grasp_nms", "  grasp NMS")
    timed(SceneGroundTruth, "posed_models", "  posed model points + KD-tree")
    timed(view, "nearest_object", "  assignment to objects")
    timed(view, "transform_points", "  table transform")
    timed(view, "judge_objects", "  judge_objects (crops, collision, force closure)")
    timed(evaluator, "collide_objects", "    crops + collision, all objects in one pass")
    timed(PointCollisionChecker, "count_groups", "      collision check (all objects)")
    timed(evaluator, "collide_object", "      objects over the exhaustive budget, per object")
    timed(StackedSdfContactFinder, "find_contacts", "    SDF contact search (all objects at once)")

    best: dict[str, float] | None = None
    reference = None
    for _ in range(args.repeats):
        spent.clear()
        precision = [view.evaluate_view(g, gt, v, protocol, stored_dtype=dt).precision for v, dt, g in items]
        if reference is None:
            reference = precision
        elif not all(np.array_equal(a, b) for a, b in zip(reference, precision, strict=True)):
            raise SystemExit("passes disagree")
        if best is None or spent["evaluate_view (all)"] < best["evaluate_view (all)"]:
            best = dict(spent)
    assert best is not None
    print(f"machine: {machine()}")
    print(f"scene {args.scene} {args.camera}: {len(items)} views; ground truth loaded in {load_s:.2f} s CPU")
    print(f"| step | CPU ms / view (fastest of {args.repeats} passes) |")
    print("|---|---|")
    for label in labels:
        print(f"| {label} | {1000 * best.get(label, 0.0) / len(items):.2f} |")


if __name__ == "__main__":
    main()
