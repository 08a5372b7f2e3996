"""The model zoo's evidence runs: train recipes on a shard folder, predict its test scenes, score them
with the benchmark, and write a markdown table beside the DGCAN paper's numbers.

For each recipe: ``train`` into ``OUT/runs/<recipe>`` (a finished run, one with ``model.pt``, is
reused; an interrupted one resumes), ``predict`` the test scenes of the shards into
``OUT/predictions/<recipe>`` (with ``--cd`` recipes a second time with the collision filter, as
``<recipe>_cd``, DGCAN-CD), score each submission with ``graspnet-planar-v1`` into
``OUT/reports/<name>.json``, then write ``OUT/results.md``: our AP per split next to the paper's
row for that recipe (Tables II, IV and V, RealSense unless ``--camera kinect``), and the
benchmark's Table II text. On synthetic data the absolute numbers are not comparable with the
paper's; the order of the rows is what the ablations are about.

    .venv/bin/python benchmarks/zoo_results.py --shards SHARDS --root GRASPNET_TREE [--out runs/zoo_results]
        [--recipes cpu_dgcan cpu_dgcan_rgb cpu_dgcan_concat cpu_dgcan_center] [--cd cpu_dgcan]
        [--camera realsense] [--scenes 100-189] [--set train.max_iters=500 ...] [--jobs 2]
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path
from typing import Any

from machine_info import machine

#: The paper's AP (percent) per row and camera: (seen, similar, novel). Table II gives RealSense and
#: Kinect; the ablation tables IV and V give RealSense only.
PAPER_AP: dict[str, dict[str, tuple[float, float, float]]] = {
    "GR-ConvNet (Table II)": {"realsense": (19.97, 13.24, 6.32), "kinect": (17.72, 13.04, 4.41)},
    "GG-CNN2 (Table II)": {"realsense": (27.45, 21.49, 9.76), "kinect": (23.73, 18.02, 7.12)},
    "Chu et al. (Table II)": {"realsense": (29.71, 24.17, 10.92), "kinect": (25.69, 20.92, 6.70)},
    "DGCAN (Table II)": {"realsense": (49.85, 41.46, 17.48), "kinect": (47.32, 35.73, 16.10)},
    "DGCAN-CD (Table II)": {"realsense": (52.16, 44.69, 19.26), "kinect": (50.45, 38.62, 17.66)},
    "Center (Table IV)": {"realsense": (42.01, 34.54, 15.25)},
    "Classification (Table IV)": {"realsense": (48.57, 39.01, 17.06)},
    "RGB (Table V)": {"realsense": (40.83, 27.76, 9.94)},
    "RGD (Table V)": {"realsense": (47.87, 38.05, 16.07)},
    "RGB-D-Sum (Table V)": {"realsense": (48.08, 38.95, 15.43)},
    "RGB-D-Concat (Table V)": {"realsense": (48.61, 40.46, 16.82)},
}
#: Recipe (without a ``cpu_`` prefix) → paper row.
PAPER_ROW = {
    "dgcan_r50": "DGCAN (Table II)",
    "dgcan": "DGCAN (Table II)",
    "dgcan_r50_cd": "DGCAN-CD (Table II)",
    "dgcan_cd": "DGCAN-CD (Table II)",
    "dgcan_rgb": "RGB (Table V)",
    "dgcan_rgd": "RGD (Table V)",
    "dgcan_sum": "RGB-D-Sum (Table V)",
    "dgcan_concat": "RGB-D-Concat (Table V)",
    "dgcan_cls": "Classification (Table IV)",
    "dgcan_center": "Center (Table IV)",
    "ggcnn2": "GG-CNN2 (Table II)",
    "grconvnet": "GR-ConvNet (Table II)",
    "chu": "Chu et al. (Table II)",
}
SPLITS = ("test_seen", "test_similar", "test_novel")


def paper_row(name: str) -> str | None:
    return PAPER_ROW.get(name.removeprefix("cpu_"))


def fmt(value: float | None) -> str:
    return "" if value is None else f"{value:.2f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shards", type=Path, required=True)
    parser.add_argument("--root", type=Path, required=True, help="the GraspNet tree the shards were built from")
    parser.add_argument("--out", type=Path, default=Path("runs/zoo_results"))
    parser.add_argument("--recipes", nargs="+", default=["cpu_dgcan", "cpu_dgcan_rgb", "cpu_dgcan_concat",
                                                         "cpu_dgcan_center"])  # fmt: skip
    parser.add_argument(
        "--cd", nargs="*", default=["cpu_dgcan"], help="recipes also predicted with the collision filter"
    )
    parser.add_argument("--camera", choices=["realsense", "kinect"], default="realsense")
    parser.add_argument("--scenes", default=None, help="test scenes (default: the shards' scenes 100-189)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="recipe override applied to every recipe (repeatable)")  # fmt: skip
    parser.add_argument("--jobs", type=int, default=1, help="scenes scored in parallel")
    parser.add_argument("--device", default="auto")
    args = parser.parse_args()

    from benchmark.protocol import GRASPNET_PLANAR_V1
    from benchmark.report import table_ii, write_report
    from benchmark.score import score_submission
    from graspnet_planar.executors import make_executor
    from graspnet_planar.ranges import format_id_ranges, parse_id_ranges
    from model_zoo.config import load_zoo_config, recipe_hash
    from model_zoo.predict import predict_shards, shard_scenes
    from model_zoo.train import FINAL_NAME, latest_checkpoint, train

    available = shard_scenes(args.shards).get(args.camera, [])
    if args.scenes is not None:
        scenes = parse_id_ranges(args.scenes, what="--scenes")
    else:
        scenes = [s for s in available if 100 <= s < 190]
    if not scenes:
        print(f"error: {args.shards} has no {args.camera} test scenes (100-189); pass --scenes", file=sys.stderr)
        return 2
    overrides = [*args.overrides, f"data.cameras=['{args.camera}']", f"train.device='{args.device}'"]
    reports: list[dict[str, Any]] = []
    rows: list[tuple[str, str, dict[str, Any], float, float]] = []
    for name in args.recipes:
        cfg = load_zoo_config(name, overrides)
        run = args.out / "runs" / name
        t0 = time.perf_counter()
        if (run / FINAL_NAME).is_file():
            print(f"{name}: reusing {run / FINAL_NAME}")
            weights = run / FINAL_NAME
        else:
            print(f"{name}: training (recipe {recipe_hash(cfg)}) -> {run}")
            weights = train(cfg, out=run, shards=args.shards, resume=latest_checkpoint(run) is not None).weights
        train_s = time.perf_counter() - t0
        for collision_filter in [False, True] if name in args.cd else [False]:
            label = f"{name}_cd" if collision_filter else name
            pred = args.out / "predictions" / label
            t1 = time.perf_counter()
            predict_shards(weights, args.shards, pred, camera=args.camera, scenes=scenes, root=args.root,
                           collision_filter=collision_filter, device=args.device, overwrite=True,
                           method=label)  # fmt: skip
            with make_executor("local", jobs=args.jobs) as pool:
                report = score_submission(args.root, pred, camera=args.camera, scenes=scenes, split="custom",
                                          protocol=GRASPNET_PLANAR_V1, executor=pool)  # fmt: skip
            (args.out / "reports").mkdir(parents=True, exist_ok=True)
            write_report(args.out / "reports" / f"{label}.json", report)
            reports.append(report)
            rows.append((label, cfg.model.name, report, train_s, time.perf_counter() - t1))
            res = report["results"]
            print(f"{label}: AP {100 * res['AP']:.2f} over {res['views']} views")

    cols = [s for s in SPLITS if any(s in r["results"]["by_split"] for r in reports)]
    lines = [
        f"# Model zoo results on {args.shards}",
        "",
        f"{machine()}; {datetime.date.today()}; camera {args.camera}; test scenes {format_id_ranges(scenes)}; "
        f"protocol {GRASPNET_PLANAR_V1.name}; overrides {overrides}.",
        "",
        "| recipe | model | "
        + " | ".join(f"{s} AP" for s in cols)
        + " | paper row | "
        + " | ".join(f"paper {s} AP" for s in cols)
        + " | train s | predict+score s |",
        "|---|---|" + "---|" * len(cols) + "---|" + "---|" * len(cols) + "---|---|",
    ]
    for label, model, report, train_s, score_s in rows:
        by_split = report["results"]["by_split"]
        ours = [fmt(100 * by_split[s]["AP"]) if s in by_split else "" for s in cols]
        row = paper_row(label)
        paper = PAPER_AP.get(row or "", {}).get(args.camera)
        theirs = [fmt(paper[SPLITS.index(s)]) if paper else "" for s in cols]
        lines.append(f"| {label} | {model} | " + " | ".join(ours) + f" | {row or '-'} | " + " | ".join(theirs)
                     + f" | {train_s:.0f} | {score_s:.0f} |")  # fmt: skip
    lines += ["", "```", table_ii(reports), "```", ""]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.md").write_text("\n".join(lines))
    print("\n".join(lines))
    print(f"wrote {args.out / 'results.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
