"""Training throughput per recipe: the data loader alone and the training step alone, images/s.

For each recipe (default: the ``cpu_*`` recipes), on one core (one torch thread, no loader workers):

* **loader**: batches of ``train.batch_size`` from the recipe's training dataset (augmented, as
  ``zoo train`` reads it), collated; the median time per batch over ``--epochs`` passes. Measured
  with ``data.view_cache = off`` (every view read, decoded, resized and depth-filtered every epoch:
  the code before the cache) and with the cache warm (a first, untimed pass fills it);
* **step**: forward, backward, gradient clipping and the optimiser step of the recipe's model on
  batches already in memory; the median of ``--steps`` after two warm-up steps.

The loader does not bound training when its images/s exceed the step's (a ``DataLoader`` worker
runs beside the step on the other core).

    .venv/bin/python benchmarks/bench_zoo_train.py --shards SHARDS [--recipes cpu_ggcnn2 ...] [--epochs 3] [--steps 5]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import datetime
import statistics
import tempfile
import time
from pathlib import Path

import torch
from machine_info import machine

from model_zoo.config import load_zoo_config
from model_zoo.data import collate_views
from model_zoo.registry import build_model
from model_zoo.train import EpochBatchSampler, make_dataset, make_optimizer

DEFAULT = ("cpu_ggcnn2", "cpu_grconvnet", "cpu_dgcan", "cpu_chu")


def loader_seconds(config, shards: Path, epochs: int, warm: bool) -> list[float]:  # type: ignore[no-untyped-def]
    """Seconds per batch of the recipe's training loader (no workers), ``epochs`` passes."""
    dataset = make_dataset(config, shards, train=True)
    bs = config.train.batch_size
    if warm:  # fill the cache, untimed
        for i in range(len(dataset)):
            dataset[i]
    times = []
    for epoch in range(epochs):
        dataset.set_epoch(epoch + 1)
        sampler = EpochBatchSampler(len(dataset), bs, seed=0, epoch=epoch)
        t = time.perf_counter()
        for indices in sampler:
            collate_views([dataset[i] for i in indices])
            now = time.perf_counter()
            times.append(now - t)
            t = now
    dataset.close()
    return times


def step_seconds(config, shards: Path, steps: int) -> list[float]:  # type: ignore[no-untyped-def]
    dataset = make_dataset(config, shards, train=True)
    bs = config.train.batch_size
    batches = [collate_views([dataset[(b * bs + i) % len(dataset)] for i in range(bs)]) for b in range(2)]
    dataset.close()
    torch.manual_seed(0)
    model = build_model(config)
    model.train()
    optimizer = make_optimizer(model, config.train)
    times = []
    for i in range(steps + 2):
        batch = batches[i % len(batches)]
        t = time.perf_counter()
        loss = model(batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.train.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.train.grad_clip)
        optimizer.step()
        if i >= 2:
            times.append(time.perf_counter() - t)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shards", type=Path, required=True)
    parser.add_argument("--recipes", nargs="+", default=list(DEFAULT))
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--skip-uncached", action="store_true", help="only the cached loader and the step")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"# {machine()}, torch {torch.__version__}, 1 thread, {datetime.date.today()}, "
          f"load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    print(f"# shards {args.shards}; medians: loader over {args.epochs} epochs, step over {args.steps} steps\n")
    print("| recipe | input | batch | loader, no cache (img/s) | loader, cache warm (img/s) | step (img/s) |")
    print("|---|---|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as cache:
        for name in args.recipes:
            off = load_zoo_config(name, ["data.view_cache=off"])
            on = load_zoo_config(name, [f"data.view_cache={cache}"])
            bs = on.train.batch_size
            cold = "-"
            if not args.skip_uncached:
                cold = f"{bs / statistics.median(loader_seconds(off, args.shards, args.epochs, warm=False)):.1f}"
            warm = bs / statistics.median(loader_seconds(on, args.shards, args.epochs, warm=True))
            step = bs / statistics.median(step_seconds(on, args.shards, args.steps))
            sample = make_dataset(on, args.shards, train=False)[0]
            size = f"{sample.rgb.shape[-1]}x{sample.rgb.shape[-2]}"
            print(f"| {name} | {size} | {bs} | {cold} | {warm:.1f} | {step:.1f} |", flush=True)


if __name__ == "__main__":
    main()
