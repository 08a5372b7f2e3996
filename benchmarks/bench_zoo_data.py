"""Throughput of the model zoo's data pipeline and of the DGCAN-CD collision filter, on one core.

Measures, per view of a shard folder (1280×720 GraspNet-size images):

* ``ShardDataset[i]`` end to end (read + PNG decode + resize + augmentation + hole filling +
  bilateral filter + normalisation) at several output scales, with and without augmentation —
  the time one DataLoader worker needs per item (a GPU step needing ``B`` items at ``t`` ms each
  is fed by ``B · t / step_ms`` workers);
* the dense targets of the GG-CNN2 / GR-ConvNet baselines for the view's labels;
* ``collision_free`` for 200 and 1000 grasps against the view's depth (point cloud + 1 cm voxels +
  the check).

Usage::

    python benchmarks/bench_zoo_data.py --shards DIR [--items 8]

``DIR`` is any finished build (``graspnet-planar synth`` + ``graspnet-planar build``, or the tiny
shards the tests make). Prints a Markdown table.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from machine_info import machine

from model_zoo.collision_filter import collision_free
from model_zoo.data import ShardDataset
from model_zoo.dense import DenseSpec, draw_dense_targets
from model_zoo.transforms import Augmentation

torch.set_num_threads(1)


def _time(fn, repeat: int) -> float:  # type: ignore[no-untyped-def]
    fn()  # warm-up (imports, caches)
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t0) / repeat * 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shards", type=Path, required=True)
    parser.add_argument("--items", type=int, default=8, help="views timed per row")
    args = parser.parse_args()

    rows = []
    for scale in (1.0, 0.5, 0.25):
        for augment in (None, Augmentation()):
            ds = ShardDataset(args.shards, scale=scale, augment=augment, seed=0)
            n = min(args.items, len(ds))
            state = {"i": 0}

            def item(ds=ds, n=n, state=state):  # type: ignore[no-untyped-def]
                ds[state["i"] % n]
                state["i"] += 1

            ms = _time(item, n)
            size = ds[0].rgb.shape[-1], ds[0].rgb.shape[-2]
            rows.append((f"`ShardDataset[i]` {size[0]}×{size[1]}, {'augmented' if augment else 'plain'}", ms))
            ds.close()

    ds = ShardDataset(args.shards, scale=0.5)
    sample = ds[0]
    spec = DenseSpec()
    rows.append(
        (
            f"dense targets, {len(sample.grasps)} labels, 640×360",
            _time(lambda: draw_dense_targets(sample.grasps, sample.depth, scale=0.5, spec=spec), 5),
        )
    )
    ds.close()

    full = ShardDataset(args.shards)
    view = full._readers.get(full.views[0].shard).read_view(full.views[0].view)
    full.close()
    k = view.intrinsics
    depth = view.depth().astype(np.float64) / k.depth_scale
    g = view.grasps.fields()
    labels = np.stack([g[c] for c in ("u", "v", "d", "w", "h", "theta", "score")], axis=1)
    rng = np.random.default_rng(0)
    for count in (200, 1000):
        grasps = labels[rng.integers(0, len(labels), count)]
        grasps = grasps + rng.normal(0, 1, grasps.shape) * [2.0, 2.0, 0.005, 2.0, 0.0, 0.05, 0.0]
        rows.append(
            (
                f"`collision_free`, {count} grasps, 1280×720 depth",
                _time(lambda g=grasps: collision_free(g, depth, k), 3),
            )
        )

    print(f"Machine: {machine()}; torch {torch.__version__}, 1 thread, 1 core; load average {os.getloadavg()[0]:.1f}")
    print(f"Shards: {args.shards} ({len(labels)} labels in the first view)\n")
    print("| step | ms per view |")
    print("|---|---:|")
    for name, ms in rows:
        print(f"| {name} | {ms:.1f} |")


if __name__ == "__main__":
    main()
