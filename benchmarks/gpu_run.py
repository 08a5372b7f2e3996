"""The model zoo's prepared GPU run (issue 12): DGCAN at 640x360 and two ablations, each trained for
what fits a fixed budget, then images/s, peak memory and AP on held-out scenes.

Two steps, so the GPU machine spends its time on the GPU:

``prepare`` (the CPU side, before): a small synthetic GraspNet tree (``graspnet-planar synth``) and
its shards (``graspnet-planar build``), packed into one ``.tar.zst`` small enough to carry
(the device takes at most 64 MiB of carried files; the SDFs compress ~200x).

``run`` (the GPU machine): unpack; per recipe (default ``dgcan_r50``, ``dgcan_concat``,
``dgcan_center`` — the model, one fusion and one depth ablation of Tables IV/V), all at
``data.scale = 0.5`` (640x360) with the anchors halved like the image:

1. speed: ``gpu_check.check`` — training steps (float16 autocast, as ``zoo train`` on CUDA) and
   inference on synthetic 640x360 batches of the recipe's batch size: s/step, images/s, peak GiB;
2. train with ``model_zoo.train.train`` for ``floor(train_s / (1.25 s/step))`` iterations (the 25 %
   for data loading and logging), from the view cache (filled by a first epoch);
3. predict the test scenes (``predict_shards``) and score them (``score_submission``, protocol
   ``graspnet-planar-v1``): AP.

Without ImageNet weights on the machine (``--weights`` names a torchvision ResNet-50 ``state_dict``)
the streams start from random weights with trainable batch norm and average-pooled RoI features
(``cpu_dgcan``'s from-scratch stabilisers); the table says which. Writes ``OUT/gpu_run.md`` and
``OUT/gpu_run.json``. ``--dry`` is the CPU-sized rehearsal: ResNet-18, 160x90, two iterations.

    python benchmarks/gpu_run.py prepare --out runs/gpu_data.tar.zst [--dry]
    python benchmarks/gpu_run.py run --data runs/gpu_data.tar.zst --out OUT [--budget-s 480] [--dry]
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import platform
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

RECIPES = ("dgcan_r50", "dgcan_concat", "dgcan_center")
TRAIN_SCENES, TEST_SCENES = "0-1", "100"
CAMERA = "realsense"


def sh(*cmd: str) -> None:
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def prepare(out: Path, dry: bool) -> int:
    """Synthesize and build on the CPU side, pack tree + shards into ``out`` (.tar.zst)."""
    views = "4" if dry else "6"
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        exe = str(Path(sys.executable).with_name("graspnet-planar"))
        scenes = f"{TRAIN_SCENES},{TEST_SCENES}"
        sh(exe, "synth", str(work / "tree"), "--scenes", scenes, "--views", views, "--camera", CAMERA,
           "--num-objects", "4", "--objects-per-scene", "3", "--label-density", "tiny", "-j", "2")  # fmt: skip
        sh(exe, "build", str(work / "tree"), "--camera", CAMERA, "--scenes", scenes, "--out", str(work / "shards"),
           "-j", "2")  # fmt: skip
        out.parent.mkdir(parents=True, exist_ok=True)
        tar = out.with_suffix("")  # .tar
        with tarfile.open(tar, "w") as t:
            t.add(work / "tree", arcname="tree")
            t.add(work / "shards", arcname="shards")
        sh("zstd", "-q", "-f", "-T0", "-10", "--rm", str(tar), "-o", str(out))
    size = out.stat().st_size / 2**20
    print(f"wrote {out}: {size:.1f} MiB{'  (over the 64 MiB carry limit!)' if size > 64 else ''}")
    return 0 if size <= 64 else 1


def unpack(archive: Path, into: Path) -> tuple[Path, Path]:
    into.mkdir(parents=True, exist_ok=True)
    tar = into / "data.tar"
    sh("zstd", "-q", "-d", "-f", str(archive), "-o", str(tar))
    with tarfile.open(tar) as t:
        t.extractall(into, filter="data")
    tar.unlink()
    return into / "tree", into / "shards"


def overrides_for(dry: bool, weights: Path | None, cache: Path) -> list[str]:
    scale, anchors = (0.125, "[4, 8, 16, 32]") if dry else (0.5, "[16, 32, 64, 128]")
    out = [
        f"data.scale={scale}",
        f"model.anchor_sizes={anchors}",
        f"data.cameras=['{CAMERA}']",
        f"data.train_scenes='{TRAIN_SCENES}'",
        f"data.view_cache='{cache}'",
        "data.num_workers=0" if dry else "data.num_workers=6",
        "train.warmup_iters=20",
        "train.lr_steps=[]",
        "train.checkpoint_every=100000",
        "train.log_every=10",
    ]
    if weights is not None:
        out.append(f"model.pretrained='{weights}'")
    else:  # from scratch: cpu_dgcan's stabilisers
        out += ["model.pretrained='none'", "model.norm='batch'", "model.roi_pool='avg'", "train.lr=0.005",
                "train.grad_clip=10.0"]  # fmt: skip
    if dry:
        out += ["model.backbone='resnet18'", "model.gpn_samples=64", "model.train_proposals=64",
                "model.test_proposals=32", "model.roi_samples=16", "train.batch_size=2",
                "train.device='cpu'"]  # fmt: skip
    return out


def run(args: argparse.Namespace) -> int:
    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from gpu_check import check

    from benchmark.protocol import GRASPNET_PLANAR_V1
    from benchmark.score import score_submission
    from graspnet_planar.executors import make_executor
    from graspnet_planar.ranges import parse_id_ranges
    from model_zoo.config import load_zoo_config
    from model_zoo.predict import predict_shards
    from model_zoo.train import train

    t_start = time.perf_counter()
    device = torch.device("cpu" if args.dry else "cuda")
    if device.type == "cuda" and not torch.cuda.is_available():
        print("error: no CUDA device visible to torch (use --dry on a CPU)", file=sys.stderr)
        return 2
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    tree, shards = unpack(args.data, out / "data")
    overrides = overrides_for(args.dry, args.weights, out / "view-cache")
    test_scenes = parse_id_ranges(TEST_SCENES, what="test scenes")
    recipes = list(args.recipes)
    # speed first, for every recipe: it sets the iteration counts
    speed: dict[str, dict[str, Any]] = {}
    for name in recipes:
        cfg = load_zoo_config(name, overrides)
        w, h = round(1280 * cfg.data.scale), round(720 * cfg.data.scale)
        speed[name] = check(name, device, w, h, cfg.train.batch_size, 2 if args.dry else 8, 1 if args.dry else 2,
                            overrides)  # fmt: skip
        print(f"{name}: {speed[name]['train_s_per_step']:.3f} s/step, peak {speed[name]['train_peak_gib']:.2f} GiB",
              flush=True)  # fmt: skip
    spent = time.perf_counter() - t_start
    reserve = 20.0 if args.dry else 45.0 * len(recipes)  # predict + score
    train_s = max((args.budget_s - spent - reserve) / len(recipes), 1.0)
    rows = []
    for name in recipes:
        s_step = float(speed[name]["train_s_per_step"])
        iters = 2 if args.dry else max(20, math.floor(train_s / (1.25 * s_step)))
        cfg = load_zoo_config(name, [*overrides, f"train.max_iters={iters}"])
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats()
        t0 = time.perf_counter()
        result = train(cfg, out=out / "runs" / name, shards=shards, progress=False)
        took = time.perf_counter() - t0
        peak = torch.cuda.max_memory_allocated() / 2**30 if device.type == "cuda" else float("nan")
        t1 = time.perf_counter()
        pred = out / "predictions" / name
        predict_shards(result.weights, shards, pred, camera=CAMERA, scenes=test_scenes, root=tree,
                       device=str(device), overwrite=True, progress=False)  # fmt: skip
        with make_executor("local", jobs=2 if args.dry else 12) as pool:
            report = score_submission(tree, pred, camera=CAMERA, scenes=test_scenes, split="custom",
                                      protocol=GRASPNET_PLANAR_V1, executor=pool)  # fmt: skip
        res = report["results"]
        sp = speed[name]
        rows.append({
            "recipe": name, "iterations": iters, "batch": cfg.train.batch_size, "train_s": took,
            "train_images_per_s": iters * cfg.train.batch_size / took, "train_peak_gib": peak,
            "step_images_per_s": sp["train_images_per_s"], "infer_images_per_s": sp["infer_images_per_s"],
            "infer_peak_gib": sp["infer_peak_gib"], "AP": 100 * res["AP"], "views": res["views"],
            "predict_score_s": time.perf_counter() - t1,
            "final_loss": result.metrics[-1].get("loss") if result.metrics else None,
        })  # fmt: skip
        print(f"{name}: {iters} iterations in {took:.0f} s, AP {100 * res['AP']:.2f} over {res['views']} views",
              flush=True)  # fmt: skip
    what = torch.cuda.get_device_name(0) if device.type == "cuda" else (platform.processor() or "CPU")
    init = f"weights {args.weights.name}" if args.weights else "random weights (trainable BN, avg-pooled RoIs)"
    lines = [
        f"# gpu_run {datetime.date.today()}: {what}, torch {torch.__version__}"
        + (" (DRY: CPU-sized)" if args.dry else ""),
        f"# {init}; train scenes {TRAIN_SCENES}, test scene {TEST_SCENES}, {CAMERA}; overrides {overrides}",
        f"# total {time.perf_counter() - t_start:.0f} s",
        "",
        "| recipe | iterations x batch | train s | train images/s (loop) | step images/s | train peak GiB | "
        "infer images/s | infer peak GiB | final loss | AP (test scene) | predict+score s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        loss = "" if r["final_loss"] is None else f"{r['final_loss']:.3f}"
        lines.append(f"| {r['recipe']} | {r['iterations']} x {r['batch']} | {r['train_s']:.0f} | "
                     f"{r['train_images_per_s']:.2f} | {r['step_images_per_s']:.2f} | {r['train_peak_gib']:.2f} | "
                     f"{r['infer_images_per_s']:.2f} | {r['infer_peak_gib']:.2f} | {loss} | {r['AP']:.2f} | "
                     f"{r['predict_score_s']:.0f} |")  # fmt: skip
    (out / "gpu_run.md").write_text("\n".join(lines) + "\n")
    (out / "gpu_run.json").write_text(json.dumps({"speed": speed, "runs": rows}, indent=1, default=str) + "\n")
    print("\n".join(lines))
    if not args.keep_data:
        shutil.rmtree(out / "data", ignore_errors=True)
        shutil.rmtree(out / "view-cache", ignore_errors=True)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("prepare", help="CPU side: synth + build + pack")
    p.add_argument("--out", type=Path, default=Path("runs/gpu_data.tar.zst"))
    p.add_argument("--dry", action="store_true", help="4 views per scene instead of 6")
    r = sub.add_parser("run", help="GPU side: speed, train, predict, score")
    r.add_argument("--data", type=Path, default=Path("runs/gpu_data.tar.zst"))
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--recipes", nargs="+", default=list(RECIPES))
    r.add_argument("--budget-s", type=float, default=480.0, help="wall-clock seconds for the whole run")
    r.add_argument("--weights", type=Path, default=None, help="torchvision ResNet-50 state_dict (ImageNet)")
    r.add_argument("--dry", action="store_true", help="CPU-sized rehearsal")
    r.add_argument("--keep-data", action="store_true")
    args = parser.parse_args()
    return prepare(args.out, args.dry) if args.command == "prepare" else run(args)


if __name__ == "__main__":
    sys.exit(main())
