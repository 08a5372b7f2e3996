"""Benchmark of the AP evaluator against graspnetAPI 1.2.11's own ``eval_scene`` loop, same scene,
same predictions, same run.

Scene: a synthetic GraspNet tree written by ``synth`` (6 objects, 4 views, RealSense; or
``--root`` for an existing tree). Predictions per view at each size: label grasps (exact score
ties), the same with wide jaws, narrow colliding jaws, free-space grasps and random grasps
around the objects, saved as float32 ``.npy`` dumps like a real submission.

Each evaluator runs in its own process pinned to one core with single-threaded BLAS:
graspnetAPI through the oracle venv (``tests/oracle/graspnetapi_eval.py``, which replays
``eval_scene``'s per-ann loop) and ours (:func:`benchmark.evaluate.evaluate_view`). Seconds per
view exclude the scene set-up (model and SDF loading), reported separately; peak memory is each
process's maximum RSS. Every view's P@k array is compared (max |Δ|).

    .venv/bin/python benchmarks/bench_evaluate.py [--root TREE] [--sizes 50 1000 10000] [--views 0 1 2 3] [--keep]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import datetime
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from machine_info import machine

REPO = Path(__file__).resolve().parents[1]
ORACLE_SCRIPT = REPO / "tests" / "oracle" / "graspnetapi_eval.py"
SCENE, CAMERA = 0, "realsense"


def one_core() -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )


def predictions(root: Path, view: int, n: int, rng: np.random.Generator):  # type: ignore[no-untyped-def]
    """n predicted grasps for a view: 40 % near label grasps (label scores), 10 % of those with
    wide jaws, 10 % with narrow (colliding) jaws, 5 % in free space, 35 % random around the
    objects (random rotations, widths and scores)."""
    from graspnet_planar.grasps import Grasps6D
    from graspnet_planar.sources.graspnet import GraspNetDataset

    ds = GraspNetDataset(root)
    labels = Grasps6D.concatenate(list(ds.view_grasps(SCENE, CAMERA, view, friction_threshold=1.2)))
    centers = ds.annotation(SCENE, CAMERA, view).poses[:, :3, 3]
    counts = np.array([0.4, 0.1, 0.1, 0.05, 0.35]) * n
    n_good, n_wide, n_narrow, n_free = (max(1, int(c)) for c in counts[:4])
    n_near = max(1, n - n_good - n_wide - n_narrow - n_free)

    def near_labels(m: int):  # type: ignore[no-untyped-def]
        """m label grasps moved by ~1 mm (a network's regression noise): no exact duplicates."""
        picked = labels[rng.integers(0, len(labels), m)]
        return picked.replace(translation=picked.translation + rng.normal(scale=0.001, size=(m, 3)))

    good = near_labels(n_good)  # label scores: exact ties
    wide = near_labels(n_wide).replace(width=rng.uniform(0.105, 0.2, n_wide), score=rng.random(n_wide))
    narrow = near_labels(n_narrow).replace(width=np.full(n_narrow, 0.01), score=rng.random(n_narrow))
    free = Grasps6D(
        rotation=random_rotations(rng, n_free),
        translation=rng.uniform(-0.1, 0.1, (n_free, 3)) + np.array([0.0, 0.0, 0.25]),
        width=np.full(n_free, 0.05),
        depth=np.full(n_free, 0.02),
        score=rng.random(n_free),
    )
    near = Grasps6D(
        rotation=random_rotations(rng, n_near),
        translation=centers[rng.integers(0, len(centers), n_near)] + rng.normal(scale=0.03, size=(n_near, 3)),
        width=rng.uniform(0.0, 0.12, n_near),
        depth=rng.choice([0.01, 0.02, 0.03, 0.04], n_near),
        score=rng.random(n_near),
    )
    grasps = Grasps6D.concatenate([good, wide, narrow, free, near])
    return grasps[rng.permutation(len(grasps))[:n]]


def worker(root: Path, dump: Path, views: list[int], out: Path) -> None:
    """Our evaluator on the dumps of one size (run in its own process)."""
    one_core()
    from benchmark.evaluate import SceneGroundTruth, evaluate_view
    from benchmark.protocol import GRASPNET_1BILLION_V1
    from graspnet_planar.conversions import grasps6d_from_rows
    from graspnet_planar.sources.graspnet import GraspNetDataset

    t0 = time.perf_counter()
    gt = SceneGroundTruth.load(GraspNetDataset(root), SCENE, CAMERA, GRASPNET_1BILLION_V1)
    result: dict[str, Any] = {"setup_seconds": np.array(time.perf_counter() - t0)}
    for view in views:
        rows = np.load(dump / f"scene_{SCENE:04d}" / CAMERA / f"{view:04d}.npy")
        t1 = time.perf_counter()
        grasps = grasps6d_from_rows(rows)
        ev = evaluate_view(grasps, gt, view, GRASPNET_1BILLION_V1, stored_dtype=rows.dtype)
        result[f"seconds_{view:04d}"] = np.array(time.perf_counter() - t1)
        result[f"acc_{view:04d}"] = ev.precision
    result["peak_rss_kib"] = np.array(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    np.savez(out, **result)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, help="an existing GraspNet tree (default: synthesise one)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[50, 1000, 10000])
    parser.add_argument("--views", type=int, nargs="+", default=[0, 1, 2, 3])
    default_oracle = os.environ.get("GRASPNET_PLANAR_ORACLE", str(REPO / ".oracle-venv" / "bin" / "python"))
    parser.add_argument("--oracle", default=default_oracle, help="graspnetAPI's interpreter (the oracle venv)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep", action="store_true", help="keep the temporary folder (tree, dumps, results)")
    parser.add_argument("--worker", nargs=3, metavar=("ROOT", "DUMP", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(Path(args.worker[0]), Path(args.worker[1]), args.views, Path(args.worker[2]))
        return

    from graspnet_planar.conversions import grasps6d_to_rows

    work = Path(tempfile.mkdtemp(prefix="bench_evaluate_"))
    root = args.root
    described = str(root)
    if root is None:
        from graspnet_planar.synth.generate import SynthConfig, generate_dataset

        root = work / "tree"
        t0 = time.perf_counter()
        config = SynthConfig(
            scenes=(SCENE,), views=max(args.views) + 1, objects_per_scene=6, num_objects=6,
            label_density="tiny", cameras=(CAMERA,), seed=args.seed,
        )  # fmt: skip
        generate_dataset(root, config, jobs=2)
        described = f"synthetic tree (synth: 6 objects, tiny labels, seed {args.seed})"
        print(f"synthesised {root} in {time.perf_counter() - t0:.0f} s", flush=True)

    rows_out = []
    for size in args.sizes:
        rng = np.random.default_rng([args.seed, size])
        dump = work / f"dump_{size}"
        folder = dump / f"scene_{SCENE:04d}" / CAMERA
        folder.mkdir(parents=True)
        for view in args.views:
            rows = grasps6d_to_rows(predictions(root, view, size, rng)).astype(np.float32)
            np.save(folder / f"{view:04d}.npy", rows)
        views = [str(v) for v in args.views]
        theirs_out, ours_out = work / f"theirs_{size}.npz", work / f"ours_{size}.npz"
        oracle_command = [args.oracle, str(ORACLE_SCRIPT), "eval", str(root), CAMERA, str(SCENE), str(dump)]
        subprocess.run(
            [*oracle_command, str(theirs_out), *views],
            check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=one_core,
        )  # fmt: skip
        subprocess.run(
            [sys.executable, __file__, "--worker", str(root), str(dump), str(ours_out), "--views", *views],
            check=True, preexec_fn=one_core,
        )  # fmt: skip
        theirs, ours = dict(np.load(theirs_out)), dict(np.load(ours_out))
        keys = [f"{v:04d}" for v in args.views]
        t_theirs = float(np.mean([theirs[f"seconds_{k}"] for k in keys]))
        t_ours = float(np.mean([ours[f"seconds_{k}"] for k in keys]))
        diff = max(float(np.abs(theirs[f"acc_{k}"] - ours[f"acc_{k}"]).max()) for k in keys)
        rows_out.append(
            (size, t_theirs, t_ours, float(theirs["setup_seconds"]), float(ours["setup_seconds"]),
             int(theirs["peak_rss_kib"]), int(ours["peak_rss_kib"]), diff)
        )  # fmt: skip
        print(f"size {size}: graspnetAPI {t_theirs:.4f} s/view, ours {t_ours:.5f} s/view", flush=True)

    if args.keep:
        print(f"kept {work}")
    else:
        shutil.rmtree(work, ignore_errors=True)
    print()
    print(f"machine: {machine()}")
    print(f"date:    {datetime.datetime.now().isoformat(timespec='seconds')}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    print(f"scene:   {described}, scene {SCENE} {CAMERA}, views {args.views}; one core each, single-threaded BLAS")
    print()
    print("| predictions/view | graspnetAPI s/view | ours s/view | speed-up | set-up s (theirs / ours) "
          "| peak RSS MiB (theirs / ours) | max abs dP@k |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for size, t_theirs, t_ours, s_theirs, s_ours, m_theirs, m_ours, diff in rows_out:
        print(
            f"| {size:,} | {t_theirs:.3f} | {t_ours:.4f} | **{t_theirs / t_ours:.0f}×** "
            f"| {s_theirs:.1f} / {s_ours:.1f} | {m_theirs / 1024:.0f} / {m_ours / 1024:.0f} | {diff:.1g} |"
        )


if __name__ == "__main__":
    main()
