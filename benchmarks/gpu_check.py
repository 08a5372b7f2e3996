"""Model zoo on a GPU: one training step (forward + backward + SGD step, float16 autocast and loss
scaling as ``zoo train`` does on CUDA) and inference at full resolution, per recipe.

For each recipe the model is built from its packaged config (random weights), then on synthetic
1280×720 RGB-D batches (:mod:`zoo_inputs`, labelled like real views) it runs ``--warmup`` and
``--iters`` timed training steps and inference passes, synchronising the device around each.
Prints one markdown table: images/s for training and inference, seconds per step, peak memory
(``torch.cuda.max_memory_allocated``) and the last loss, which must be finite. Exit status 1 if
any recipe fails. ``--device cpu --size 320x180 --iters 1 --warmup 0`` is a quick dry run.

    PYTHONPATH=. python3 benchmarks/gpu_check.py [--recipes dgcan_r50 ...] [--size 1280x720] [--batch 1]
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import platform
import sys
import time
import traceback
from pathlib import Path

import torch
from zoo_inputs import synthetic_batch

from model_zoo.config import load_zoo_config
from model_zoo.registry import build_model
from model_zoo.train import make_optimizer

DEFAULT = ("dgcan_r50", "dgcan_concat", "dgcan_rgb", "chu", "ggcnn2", "grconvnet")


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def check(name: str, device: torch.device, width: int, height: int, batch_size: int, iters: int,
          warmup: int, overrides: list[str] | tuple[str, ...] = ()) -> dict[str, object]:  # fmt: skip
    cfg = load_zoo_config(name, list(overrides))
    torch.manual_seed(0)
    model = build_model(cfg).to(device)
    optimizer = make_optimizer(model, cfg.train)
    use_amp = cfg.train.amp and device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    batches = [synthetic_batch(batch_size, width, height, seed=i, device=device) for i in range(2)]
    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)
    model.train()
    step_times, loss = [], float("nan")
    for i in range(warmup + iters):
        batch = batches[i % 2]
        sync(device)
        t0 = time.perf_counter()
        with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=use_amp):
            losses = model(batch)
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(losses["loss"]).backward()
        if cfg.train.grad_clip > 0:
            scaler.unscale_(optimizer)
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip)
        scaler.step(optimizer)
        scaler.update()
        sync(device)
        if i >= warmup:
            step_times.append(time.perf_counter() - t0)
        loss = float(losses["loss"].detach())
    train_peak = torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else float("nan")
    model.eval()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    infer_times, n_out = [], 0
    with torch.no_grad():
        for i in range(warmup + iters):
            sync(device)
            t0 = time.perf_counter()
            with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=use_amp):
                out = model.predict(batches[i % 2])
            sync(device)
            if i >= warmup:
                infer_times.append(time.perf_counter() - t0)
            n_out = len(out[0])
    infer_peak = torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else float("nan")
    step = sum(step_times) / len(step_times)
    infer = sum(infer_times) / len(infer_times)
    return {
        "recipe": name,
        "model": cfg.model.name,
        "parameters": sum(p.numel() for p in model.parameters()),
        "train_s_per_step": step,
        "train_images_per_s": batch_size / step,
        "train_peak_gib": train_peak,
        "infer_images_per_s": batch_size / infer,
        "infer_peak_gib": infer_peak,
        "last_loss": loss,
        "grasps": n_out,
        "ok": math.isfinite(loss),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipes", nargs="+", default=list(DEFAULT))
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--size", default="1280x720", help="WIDTHxHEIGHT of the batch images")
    parser.add_argument("--batch", type=int, default=1, help="views per step (the DGCAN code: 1 per GPU)")
    parser.add_argument("--iters", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    args = parser.parse_args()
    width, height = (int(x) for x in args.size.lower().split("x"))
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("error: no CUDA device visible to torch", file=sys.stderr)
        return 2
    what = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "CPU"
    print(f"# {what}, torch {torch.__version__}, Python {platform.python_version()}, {datetime.date.today()}")
    print(f"# {width}x{height}, batch {args.batch}, mean of {args.iters} after {args.warmup} warm-up, random weights, "
          "float16 autocast on CUDA")  # fmt: skip
    print("| recipe | model | parameters | train s/step | train images/s | train peak GiB | "
          "infer images/s | infer peak GiB | last loss | grasps |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    rows, failed = [], False
    for name in args.recipes:
        try:
            r = check(name, device, width, height, args.batch, args.iters, args.warmup)
        except Exception as exc:  # report and go on: one broken model must not hide the others
            traceback.print_exc()
            print(f"| {name} | FAILED: {type(exc).__name__}: {exc} |||||||||", flush=True)
            rows.append({"recipe": name, "ok": False, "error": f"{type(exc).__name__}: {exc}"})
            failed = True
            if device.type == "cuda":
                torch.cuda.empty_cache()
            continue
        rows.append(r)
        failed |= not r["ok"]
        print(f"| {name} | {r['model']} | {r['parameters']:,} | {r['train_s_per_step']:.3f} | "
              f"{r['train_images_per_s']:.2f} | {r['train_peak_gib']:.2f} | {r['infer_images_per_s']:.2f} | "
              f"{r['infer_peak_gib']:.2f} | {r['last_loss']:.4g} | {r['grasps']} |", flush=True)  # fmt: skip
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
