"""Model zoo on the CPU: inference time per 640×360 view and parameter count of each packaged recipe's model.

Each model is built from its recipe (random weights: nothing is downloaded) and run through
``model.predict`` on one synthetic 640×360 RGB-D view (:mod:`zoo_inputs`), whatever resolution the
recipe trains at; the time is the median of ``--repeats`` runs after one warm-up, with
``--threads`` torch threads. The two-stage models spend most of their time in the RoI head, once
per proposal, and how many proposals an untrained GPN keeps (finite, non-degenerate boxes after
its NMS) varies from model to model with random weights; so the "RoIs" column counts the boxes
that reached ``torchvision::roi_align`` in an extra, untimed pass (recorded by the torch
profiler), and "grasps" is what came out. A trained model on a cluttered view sends up to the
recipe's ``test_proposals``.

    .venv/bin/python benchmarks/bench_zoo.py [--recipes dgcan_r50 ggcnn2 ...] [--repeats 5] [--threads 2]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "2")

import argparse
import datetime
import statistics
import time

import torch
from machine_info import machine
from zoo_inputs import synthetic_batch

from model_zoo.config import load_zoo_config
from model_zoo.registry import build_model

DEFAULT = ("dgcan_r50", "dgcan_rgb", "dgcan_rgd", "dgcan_sum", "dgcan_concat", "dgcan_cls", "dgcan_center", "chu",
           "ggcnn2", "grconvnet", "cpu_dgcan", "cpu_chu")  # fmt: skip


def roi_count(model: torch.nn.Module, batch: object) -> str:
    """Boxes passed to ``torchvision::roi_align`` in one ``predict`` ("-" for a model without RoIs)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        model.predict(batch)
    counts = [e.input_shapes[1][0] for e in prof.events() if e.name == "torchvision::roi_align" and e.input_shapes]
    return str(sum(counts)) if counts else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipes", nargs="+", default=list(DEFAULT))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    batch = synthetic_batch(1, args.width, args.height)
    print(f"# {machine()}, torch {torch.__version__}, {args.threads} threads, {datetime.date.today()}")
    print(f"# {args.width}x{args.height}, batch 1, median of {args.repeats} after 1 warm-up, random weights")
    print("| recipe | model | backbone | parameters | RoIs / view | ms / view (median) | min | grasps |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.recipes:
        cfg = load_zoo_config(name)
        if cfg.model.options.get("depth_bin_range") == ():  # from the training labels, at train time
            cfg = load_zoo_config(name, ["model.depth_bin_range=[0.3, 0.7]"])  # random weights: any range
        torch.manual_seed(0)
        model = build_model(cfg).eval()
        params = sum(p.numel() for p in model.parameters())
        times = []
        with torch.no_grad():
            out = model.predict(batch)
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                out = model.predict(batch)
                times.append(time.perf_counter() - t0)
            rois = roi_count(model, batch)
        backbone = cfg.model.options.get("backbone", "-")
        median, fastest = 1000 * statistics.median(times), 1000 * min(times)
        print(f"| {name} | {cfg.model.name} | {backbone} | {params:,} | {rois} | {median:,.0f} | {fastest:,.0f} "
              f"| {len(out[0])} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
