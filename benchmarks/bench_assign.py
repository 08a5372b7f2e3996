"""DGCAN's score-aware assignment on real training views: the dense IoU matrix against the pairs.

Runs one training forward of the recipe (default ``cpu_dgcan``) per view of ``--shards`` and keeps
the inputs of every :func:`model_zoo.dgcan.gpn.assign` call (the GPN's anchors and the RoI head's
proposals against that view's labels). Each call is then timed ``--repeats`` times, on one thread,
with the dense baseline (the whole ``N × G`` IoU matrix from torchvision's ``box_iou`` in chunks,
then the rule on it: the implementation before the pair sweep) and with ``assign``. Both must give
the same labels, matches and best IoUs. Prints medians per call kind and their ratio.

    .venv/bin/python benchmarks/bench_assign.py --shards SHARDS [--recipe cpu_dgcan] [--views 4] [--repeats 5]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import datetime
import statistics
import time
from pathlib import Path
from typing import Any

import torch
from machine_info import machine
from torchvision.ops import box_iou

import model_zoo.dgcan.gpn as gpn
import model_zoo.dgcan.roi_head as roi_head
from model_zoo.config import load_zoo_config
from model_zoo.data import collate_views
from model_zoo.registry import build_model
from model_zoo.train import make_dataset

_CHUNK = 1 << 22


def _best(iou: torch.Tensor, candidate: torch.Tensor, scores: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    cand_scores = torch.where(candidate, scores.unsqueeze(0), torch.finfo(iou.dtype).min)
    best_score = cand_scores.max(dim=1).values
    tie = candidate & (scores.unsqueeze(0) == best_score.unsqueeze(1))
    return candidate.any(dim=1), torch.where(tie, iou, -1.0).argmax(dim=1)


def dense_assign(boxes: torch.Tensor, gt: torch.Tensor, gt_scores: torch.Tensor | None, *, pos_iou: float,
                 neg_iou: float, min_pos_iou: float = 0.0, low_quality: bool = False,
                 score_aware: bool = True) -> gpn.Assignment:  # fmt: skip
    """The assignment on the dense IoU matrix (the baseline)."""
    n, g = boxes.shape[0], gt.shape[0]
    label = torch.full((n,), -1, dtype=torch.int64)
    matched = torch.full((n,), -1, dtype=torch.int64)
    if g == 0 or n == 0:
        label[:] = 0
        return gpn.Assignment(label, matched, boxes.new_zeros(n))
    scores = gt_scores.float() if score_aware and gt_scores is not None else torch.zeros(g)
    step = max(1, _CHUNK // g)
    max_iou = torch.zeros(n)
    has = torch.zeros(n, dtype=torch.bool)
    gt_max = torch.zeros(g)
    for s in range(0, n, step):
        iou = box_iou(boxes[s : s + step], gt).to(torch.float32)
        max_iou[s : s + step] = iou.max(dim=1).values
        if low_quality:
            gt_max = torch.maximum(gt_max, iou.max(dim=0).values)
        else:
            has[s : s + step], matched[s : s + step] = _best(iou, iou > pos_iou, scores)
    if low_quality:
        claims = (gt_max >= min_pos_iou) & (gt_max > 0)
        for s in range(0, n, step):
            iou = box_iou(boxes[s : s + step], gt).to(torch.float32)
            candidate = (iou > pos_iou) | ((iou == gt_max.unsqueeze(0)) & claims.unsqueeze(0))
            has[s : s + step], matched[s : s + step] = _best(iou, candidate, scores)
    label[max_iou < neg_iou] = 0
    label[has] = 1
    matched[~has] = -1
    return gpn.Assignment(label, matched, max_iou)


def capture(recipe: str, shards: Path, views: int) -> list[tuple[str, tuple[Any, ...], dict[str, Any]]]:
    """The arguments of every assign call of one training forward per view."""
    config = load_zoo_config(recipe, ["data.view_cache=off", "data.num_workers=0"])
    dataset = make_dataset(config, shards, train=True)
    torch.manual_seed(0)
    model = build_model(config)
    model.train()
    calls: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = []
    real = gpn.assign

    def keep(*args: Any, **kwargs: Any) -> gpn.Assignment:
        kind = "GPN anchors" if kwargs.get("low_quality") else "RoI proposals"
        calls.append((kind, tuple(a.detach().clone() if torch.is_tensor(a) else a for a in args), kwargs))
        return real(*args, **kwargs)

    gpn.assign = roi_head.assign = keep  # type: ignore[assignment]
    try:
        with torch.no_grad():
            for i in range(min(views, len(dataset))):
                model(collate_views([dataset[i]]))
    finally:
        gpn.assign = roi_head.assign = real  # type: ignore[assignment]
        dataset.close()
    return calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shards", type=Path, required=True)
    parser.add_argument("--recipe", default="cpu_dgcan")
    parser.add_argument("--views", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    calls = capture(args.recipe, args.shards, args.views)
    times: dict[str, dict[str, list[float]]] = {}
    sizes: dict[str, list[tuple[int, int]]] = {}
    for kind, call_args, kwargs in calls:
        boxes, gt = call_args[0], call_args[1]
        sizes.setdefault(kind, []).append((boxes.shape[0], gt.shape[0]))
        slot = times.setdefault(kind, {"dense": [], "pairs": []})
        for name, fn in (("dense", dense_assign), ("pairs", gpn.assign)):
            runs = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                result = fn(*call_args, **kwargs)
                runs.append(time.perf_counter() - t)
            slot[name].append(statistics.median(runs))
            if name == "dense":
                reference = result
        for field in ("label", "matched", "max_iou"):
            if not torch.equal(getattr(result, field), getattr(reference, field)):
                raise SystemExit(f"{kind} call {len(slot['pairs'])}: {field} differs from the dense assignment")
    print(f"# {machine()}, torch {torch.__version__}, 1 thread, {datetime.date.today()}, "
          f"load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    print(
        f"# {args.recipe} on {args.shards}, {args.views} views, median of {args.repeats} per call; "
        "results identical to the dense assignment\n"
    )
    print("| call | calls | boxes × labels (median) | dense ms | pairs ms | speed-up |")
    print("|---|---:|---|---:|---:|---:|")
    for kind, slot in times.items():
        n = statistics.median(s[0] for s in sizes[kind])
        g = statistics.median(s[1] for s in sizes[kind])
        dense, pairs = statistics.median(slot["dense"]), statistics.median(slot["pairs"])
        print(f"| {kind} | {len(slot['dense'])} | {n:.0f} × {g:.0f} | {1000 * dense:.0f} | {1000 * pairs:.0f} | "
              f"{dense / pairs:.1f}× |")  # fmt: skip


if __name__ == "__main__":
    main()
