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

Whole-process mode (``--whole-process``): the wall time a user waits. A synthetic tree of
``--scene-views`` views and ``--objects`` objects (or ``--root``), ``--per-view`` predictions per
view as a ``graspnet-6dof`` submission; in turn, ``--repeats`` times: graspnetAPI (the oracle
script, a fresh interpreter: imports, ``eval_scene``'s set-up, its loop over every view, the
result written), ``graspnet-planar bench score`` with an empty SDF cache folder (cold: parses the
text ``.sdf`` files and fills the cache), the same command again with the filled cache (warm), and
the warm command on one prediction per view (the floor: start-up, ground truth and file reading,
with almost no per-view work; graspnetAPI's time over it bounds what any per-view speed-up reaches).
Each is a subprocess pinned to one core, single-threaded BLAS; medians of wall time and of CPU
time (user + system of the child). Every view's P@k of our subprocess's report (AP_μ, P@1, P@50)
and of an in-process :func:`benchmark.score.score_scene` (the full (50, 6) array) must equal
graspnetAPI's exactly.

    .venv/bin/python benchmarks/bench_evaluate.py --whole-process [--scene-views 64] [--objects 8]
        [--per-view 1000] [--repeats 3] [--baseline OTHER_CHECKOUT ...]

``--baseline`` times other checkouts of this repository (e.g. ``git archive COMMIT | tar -x``)
with the same warm-cache command in the same rounds (each warmed once first, untimed), so a
change's before and after share one run's load.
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

#: The whole-process row of fixed costs: our command on one prediction per view, warm SDF cache.
FLOOR = "ours, warm, 1 prediction per view (fixed costs)"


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


def predictions(root: Path, view: int, n: int, rng: np.random.Generator, scene: int = SCENE):  # type: ignore[no-untyped-def]
    """n predicted grasps for a view: 40 % near label grasps (label scores), 10 % of those with
    wide jaws, 10 % with narrow (colliding) jaws, 5 % in free space, 35 % random around the
    objects (random rotations, widths and scores)."""
    from graspnet_planar.grasps import Grasps6D
    from graspnet_planar.sources.graspnet import GraspNetDataset

    ds = GraspNetDataset(root)
    labels = Grasps6D.concatenate(list(ds.view_grasps(scene, CAMERA, view, friction_threshold=1.2)))
    centers = ds.annotation(scene, CAMERA, view).poses[:, :3, 3]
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


def _child_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _timed(command: list[str], env: dict[str, str] | None = None, cwd: Path | None = None) -> tuple[float, float]:
    """(wall s, CPU s) of a subprocess pinned to one core; its output is discarded, failures raise.

    ``cwd``: ``python -m`` puts the working directory first on ``sys.path``, ahead of PYTHONPATH,
    so a checkout's code is only the one imported when the command runs from that checkout."""
    cpu0, t0 = _child_cpu(), time.perf_counter()
    done = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=one_core, env=env,
                          cwd=cwd)  # fmt: skip
    wall, cpu = time.perf_counter() - t0, _child_cpu() - cpu0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr.decode()[-3000:]}")
    return wall, cpu


def whole_process(args: argparse.Namespace) -> None:
    """The whole-process comparison (see the module docstring)."""
    import json
    import statistics

    from benchmark.protocol import GRASPNET_1BILLION_V1
    from benchmark.score import score_scene
    from benchmark.submission import SubmissionWriter

    work = Path(tempfile.mkdtemp(prefix="bench_whole_"))
    root, described = args.root, str(args.root)
    if root is None:
        from graspnet_planar.synth.generate import SynthConfig, generate_dataset

        root = work / "tree"
        t0 = time.perf_counter()
        config = SynthConfig(
            scenes=(SCENE,), views=args.scene_views, objects_per_scene=args.objects, num_objects=args.objects,
            label_density="tiny", cameras=(CAMERA,), seed=args.seed, noise=False,
        )  # fmt: skip
        generate_dataset(root, config, jobs=2)
        described = f"synthetic tree (synth: {args.objects} objects, {args.scene_views} views, tiny labels)"
        print(f"synthesised {root} in {time.perf_counter() - t0:.0f} s", flush=True)
    from graspnet_planar.sources.graspnet import GraspNetDataset

    views = GraspNetDataset(root, cache=None).view_ids(SCENE, CAMERA)
    pred = work / "pred"
    rng = np.random.default_rng([args.seed, args.per_view])
    with SubmissionWriter(pred, "graspnet-6dof", camera=CAMERA) as writer:
        for view in views:
            writer.write_view(SCENE, CAMERA, view, predictions(root, view, args.per_view, rng))
    # the floor: the same command on one prediction per view (start-up, ground truth, reading the
    # files; almost no per-view work) bounds what any per-view speed-up can reach
    floor_pred = work / "pred_floor"
    with SubmissionWriter(floor_pred, "graspnet-6dof", camera=CAMERA) as writer:
        for view in views:
            writer.write_view(SCENE, CAMERA, view, predictions(root, view, 1, rng))
    # graspnetAPI reads DUMP/scene_XXXX/CAMERA/NNNN.npy: the submission folder is such a dump
    theirs_out = work / "theirs.npz"
    theirs_cmd = [args.oracle, str(ORACLE_SCRIPT), "eval", str(root), CAMERA, str(SCENE), str(pred), str(theirs_out),
                  *map(str, views)]  # fmt: skip
    ours_json = work / "ours.json"
    ours_cmd = [sys.executable, "-m", "graspnet_planar", "bench", "score", "--root", str(root), "--camera", CAMERA,
                "--split", "custom", "--scenes", str(SCENE), "--pred", str(pred), "--protocol",
                GRASPNET_1BILLION_V1.name, "--json", str(ours_json), "-j", "1"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    times: dict[str, list[tuple[float, float]]] = {"graspnetAPI": [], "ours, cold SDF cache": [],
                                                   "ours, warm SDF cache": [], FLOOR: []}  # fmt: skip
    baselines = {f"baseline {path}, warm SDF cache": path for path in args.baseline}
    base_envs = {}
    for k, (name, path) in enumerate(baselines.items()):
        times[name] = []
        base_envs[name] = ({**os.environ, "PYTHONPATH": os.pathsep.join([str(path), os.environ.get("PYTHONPATH", "")])},
                           str(work / f"cache_base_{k}"))  # fmt: skip
        _timed([*ours_cmd, "--cache-dir", base_envs[name][1]], base_envs[name][0], path)  # fills its cache, untimed
    floor_cmd = [str(floor_pred) if part == str(pred) else part for part in ours_cmd]
    floor_cmd[floor_cmd.index("--json") + 1] = str(work / "floor.json")
    for i in range(args.repeats):
        times["graspnetAPI"].append(_timed(theirs_cmd))
        cache = work / f"cache_{i}"
        times["ours, cold SDF cache"].append(_timed([*ours_cmd, "--cache-dir", str(cache)], env, REPO))
        times["ours, warm SDF cache"].append(_timed([*ours_cmd, "--cache-dir", str(cache)], env, REPO))
        times[FLOOR].append(_timed([*floor_cmd, "--cache-dir", str(cache)], env, REPO))
        for name, (other, base_cache) in base_envs.items():  # another checkout of this repository
            times[name].append(_timed([*ours_cmd, "--cache-dir", base_cache], other, baselines[name]))
        print(f"run {i + 1}: " + ", ".join(f"{k} {v[-1][0]:.2f} s" for k, v in times.items()), flush=True)

    theirs = dict(np.load(theirs_out))
    report = json.loads(ours_json.read_text())
    in_process = score_scene(str(root), str(pred), SCENE, CAMERA, GRASPNET_1BILLION_V1, cache=None)
    mismatched = []
    for entry in report["per_view"]:
        acc = theirs[f"acc_{entry['view']:04d}"]
        same = (entry["AP_mu"] == [float(v) for v in acc.mean(axis=0)] and entry["P@1"] == acc[0].tolist()
                and entry["P@50"] == acc[-1].tolist() and np.array_equal(in_process[entry["view"]], acc))  # fmt: skip
        if not same:
            mismatched.append(entry["view"])
    if len(report["per_view"]) != len(views):
        mismatched.append(-1)
    if args.keep:
        print(f"kept {work}")
    else:
        shutil.rmtree(work, ignore_errors=True)
    med = {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v)) for k, v in times.items()}
    base_wall, base_cpu = med["graspnetAPI"]
    print()
    print(f"machine: {machine()}")
    print(f"date:    {datetime.datetime.now().isoformat(timespec='seconds')}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    print(f"scene:   {described}, scene {SCENE} {CAMERA}, {len(views)} views × {args.per_view} 6-DoF predictions; "
          f"each run one process pinned to one core, single-threaded BLAS; medians of {args.repeats}")  # fmt: skip
    print()
    print("| whole process | wall s (median) | CPU s (median) | speed-up, wall | speed-up, CPU |")
    print("|---|---|---|---|---|")
    for name, (wall, cpu) in med.items():
        print(f"| {name} | {wall:.2f} | {cpu:.2f} | **{base_wall / wall:.1f}×** | {base_cpu / cpu:.1f}× |")
    print()
    print(f"the floor row scores 1 prediction per view: with no per-view work at all, ours could be at most "
          f"{base_cpu / med[FLOOR][1]:.1f}× graspnetAPI (CPU) on this machine and load")
    print(f"per-view P@k identical to graspnetAPI: {'yes, all ' + str(len(views)) if not mismatched else 'NO'}"
          + (f" (differ: {mismatched})" if mismatched else ""))  # fmt: skip
    if mismatched:
        raise SystemExit(1)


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
    parser.add_argument("--whole-process", action="store_true", help="whole-process mode (module docstring)")
    parser.add_argument("--scene-views", type=int, default=64, help="whole-process: views of the synthetic scene")
    parser.add_argument("--objects", type=int, default=8, help="whole-process: objects of the synthetic scene")
    parser.add_argument("--per-view", type=int, default=1000, help="whole-process: predictions per view")
    parser.add_argument("--repeats", type=int, default=3, help="whole-process: runs of each, in turn")
    parser.add_argument("--baseline", type=Path, nargs="*", default=[],
                        help="whole-process: other checkouts of this repo, timed the same way (warm)")  # fmt: skip
    args = parser.parse_args()
    if args.whole_process:
        whole_process(args)
        return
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
