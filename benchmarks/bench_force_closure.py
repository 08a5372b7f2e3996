"""Force-closure throughput per core: mesh ray casts and the SDF march, vectorised vs a naive
per-grasp loop, on the 10-object benchmark scene (``benchmarks/scene.py``).

    .venv/bin/python benchmarks/bench_force_closure.py [--grasps 200000] [--naive 2000] [--repeats 5]

Pinned to one core; prints the machine, date, command and a table of medians.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import datetime
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from machine_info import machine

sys.path.insert(0, str(Path(__file__).resolve().parent))

from scene import benchmark_scene, surface_grasps

from graspnet_planar import Grasps6D
from graspnet_planar.scoring.force_closure import ForceClosure, MeshContactFinder
from graspnet_planar.scoring.sdf import SdfContactFinder, SignedDistanceField


def median_time(fn, repeats: int) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grasps", type=int, default=200_000, help="grasps for the vectorised engines")
    parser.add_argument("--naive", type=int, default=2_000, help="grasps for the naive per-grasp loops")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    rng = np.random.default_rng(0)
    scene, meshes = benchmark_scene()
    per_object = args.grasps // len(meshes)
    # grasps in the camera frame, scored against each posed object
    work = []
    for posed, (_, mesh) in zip(scene.meshes, meshes, strict=True):
        g = surface_grasps(mesh, per_object, rng, pose=posed.pose)
        mesh_fc = ForceClosure(MeshContactFinder(mesh.vertices, mesh.faces, threads=1))
        t0 = time.perf_counter()
        sdf = SignedDistanceField.from_mesh(mesh.vertices, mesh.faces)
        sdf_build = time.perf_counter() - t0
        work.append((g, posed.pose, mesh_fc, ForceClosure(SdfContactFinder(sdf)), sdf_build, sdf.values.shape))
    n_total = sum(len(w[0]) for w in work)

    def run(which: int, limit: int | None = None, per_grasp: bool = False) -> None:
        for item in work:
            g, pose, fc = item[0], item[1], item[2 + which]
            if limit is not None:
                g = g[: max(1, limit // len(work))]
            if per_grasp:
                for i in range(len(g)):
                    fc.evaluate(g[i], pose)
            else:
                fc.evaluate(g, pose)

    rows = []
    for which, name in ((0, "mesh (open3d rays)"), (1, "sdf (dex-net march)")):
        t_vec = median_time(lambda which=which: run(which), args.repeats)
        n_naive = (args.naive // len(work)) * len(work)
        t_naive = median_time(lambda which=which: run(which, args.naive, per_grasp=True), max(1, args.repeats // 2))
        rows.append((name, "vectorised", n_total, t_vec, n_total / t_vec))
        rows.append((name, "per-grasp loop", n_naive, t_naive, n_naive / t_naive))

    # agreement of the two finders' grid scores on the same grasps
    agree = []
    for g, pose, mesh_fc, sdf_fc, *_ in work:
        agree.append(np.mean(mesh_fc.evaluate(g, pose).score == sdf_fc.evaluate(g, pose).score))

    print("# force closure, one core")
    print(f"machine: {machine()}")
    print(f"date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}")
    print(f"command: {' '.join(sys.argv)}")
    faces = [len(m.faces) for _, m in meshes]
    print(f"scene: {len(meshes)} objects, {min(faces)}–{max(faces)} triangles")
    grids = ", ".join("x".join(map(str, w[5])) for w in work[:3])
    print(f"sdf grids: {grids}, ...; build {sum(w[4] for w in work):.2f} s for all")
    print()
    print(f"| {'finder':<20} | {'mode':<15} | {'grasps':>8} | {'median s':>9} | {'grasps/s/core':>13} |")
    print(f"|{'-' * 22}|{'-' * 17}|{'-' * 10}|{'-' * 11}|{'-' * 15}|")
    for name, mode, n, t, rate in rows:
        print(f"| {name:<20} | {mode:<15} | {n:>8} | {t:>9.3f} | {rate:>13,.0f} |")
    print()
    for i in (0, 2):
        print(f"speed-up of vectorised over the per-grasp loop, {rows[i][0]}: {rows[i][4] / rows[i + 1][4]:.0f}x")
    print(f"mesh and sdf finders give the same μ grid score for {np.mean(agree):.1%} of grasps")
    _ = Grasps6D  # the benchmark's grasps are Grasps6D batches


if __name__ == "__main__":
    main()
