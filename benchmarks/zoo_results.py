"""The CPU ranking benchmark of the model zoo: every row of the DGCAN paper's tables, trained with
several seeds on a named synthetic benchmark, scored by the benchmark, written as JSON and markdown.

One resumable command. It synthesizes the benchmark's GraspNet tree and builds its shards (skipped
when they exist), scores the labels themselves (the upper bound), then for every row and seed trains
the row's recipe (``OUT/runs/<recipe>/seed<k>``; an interrupted run resumes from its newest
checkpoint), predicts the test scenes, scores them with ``graspnet-planar-v1`` and stores the unit's
result in ``UNITS/<row>/seed<k>.json`` (a stored unit is not run again). Each row is also scored
untrained (its recipe's initial weights, seed 0), so a row that learned nothing shows it. DGCAN-CD is
``cpu_dgcan``'s weights predicted with the collision filter: no training of its own; it runs right
after each seed of DGCAN, while the weights are there. DGCAN's kept checkpoints are scored as well
(``UNITS/dgcan/seed<k>-checkpoints.json``): its AP against iterations, which says whether the
schedule is what keeps it below its goal.

``UNITS`` defaults to ``DOCS/results/units``: the units are small JSON files kept in the repository
beside the report, so the benchmark goes on across machines and sittings (the data is regenerated
bit for bit from the benchmark's commands; ``UNITS/dataset.json`` holds its label counts, and a
run on data with other counts is refused).

With ``--max-minutes`` it stops after the unit that crossed the budget, so the benchmark runs in
parts; run the same command again to go on. ``--rows`` and ``--seeds`` choose which units this run
measures (two parts side by side on two cores, say), not what is reported: ``--report`` (also done at
the end of every run) writes ``DOCS/results/cpu-benchmark.json``, the loss curves and a picture of
predictions beside labels (``DOCS/results/*.png``, which unit it shows in
``DOCS/results/predictions.json``) and ``DOCS/results.md`` for every row, from whatever units of the
current recipes are stored.

    .venv/bin/python benchmarks/zoo_results.py [--out runs/cpu-benchmark] [--benchmark cpu-v1]
        [--rows dgcan ggcnn2 ...] [--seeds 0 1] [--max-minutes 90] [--report] [--docs docs]
        [--set train.max_iters=500 ...] [--jobs 2] [--units DOCS/results/units]

``--root``/``--shards`` score an existing tree instead of the named benchmark's (``--train-scenes``,
``--test-scenes`` then say which scenes are which).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import fcntl
import itertools
import json
import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from machine_info import machine

#: In a unit's run folder: the recipe hash trained there (a changed recipe trains afresh).
UNIT_NAME = "unit.json"

#: AP points (percent) a trained row's worst seed must gain over its untrained weights to count as learned.
UNTRAINED_MARGIN = 5.0

#: Beside ``DOCS/results/predictions.png``: which unit's predictions it shows.
PICTURE_NAME = "predictions.json"

#: Rows whose kept checkpoints are scored too (``UNITS/<row>/seed<k>-checkpoints.json``): AP against
#: training iterations, the measurement of whether the schedule or the data bounds the row.
CURVE_ROWS = ("dgcan",)

#: The full-size recipe ``cpu_dgcan`` extends (its schedule is the paper's).
FULL_RECIPE = "dgcan_r50"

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


@dataclass(frozen=True)
class Row:
    """One row of the benchmark: a recipe, trained per seed (or another row's weights, predicted
    with the collision filter)."""

    key: str
    label: str
    recipe: str
    paper: str
    #: Predict the weights of this row (no training) with the collision filter.
    cd_of: str | None = None


ROWS: tuple[Row, ...] = (
    Row("dgcan", "DGCAN (cpu)", "cpu_dgcan", "DGCAN (Table II)"),
    Row("dgcan_cd", "DGCAN-CD (cpu)", "cpu_dgcan", "DGCAN-CD (Table II)", cd_of="dgcan"),
    Row("rgb", "RGB", "cpu_dgcan_rgb", "RGB (Table V)"),
    Row("rgd", "RGD", "cpu_dgcan_rgd", "RGD (Table V)"),
    Row("sum", "RGB-D-Sum", "cpu_dgcan_sum", "RGB-D-Sum (Table V)"),
    Row("concat", "RGB-D-Concat", "cpu_dgcan_concat", "RGB-D-Concat (Table V)"),
    Row("center", "Center", "cpu_dgcan_center", "Center (Table IV)"),
    Row("cls", "Classification", "cpu_dgcan_cls", "Classification (Table IV)"),
    Row("ggcnn2", "GG-CNN2", "cpu_ggcnn2", "GG-CNN2 (Table II)"),
    Row("grconvnet", "GR-ConvNet", "cpu_grconvnet", "GR-ConvNet (Table II)"),
    Row("chu", "Chu et al.", "cpu_chu", "Chu et al. (Table II)"),
)
ROW_BY_KEY = {row.key: row for row in ROWS}

#: The paper's claims, as chains of row keys from best to worst.
ORDERINGS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Table II: DGCAN > Chu > GG-CNN2 > GR-ConvNet", ("dgcan", "chu", "ggcnn2", "grconvnet")),
    ("Table II: DGCAN-CD > DGCAN", ("dgcan_cd", "dgcan")),
    ("Table IV: Regression > Classification > Center", ("dgcan", "cls", "center")),
    ("Table V: LCA > Concat > Sum > RGD > RGB", ("dgcan", "concat", "sum", "rgd", "rgb")),
)


@dataclass(frozen=True)
class Benchmark:
    """A named benchmark: how its data is made, which scenes train and which test."""

    name: str
    synth: tuple[str, ...]
    train_scenes: str
    test_scenes: str
    camera: str = "realsense"


BENCHMARKS = {
    "cpu-v1": Benchmark(
        name="cpu-v1",
        synth=("--scenes", "0-39,100-103", "--views", "24", "--objects-per-scene", "5", "--num-objects", "10",
               "--label-density", "small", "--camera", "realsense", "--seed", "13"),
        train_scenes="0-39",
        test_scenes="100-103",
    ),
}

#: Every unit trains with these (the benchmark's camera and scenes come on top).
COMMON_OVERRIDES = ("data.num_workers=0",)


def cli() -> list[str]:
    """The ``graspnet-planar`` command of this interpreter's environment."""
    return [sys.executable, "-m", "graspnet_planar"]


def shown(cmd: list[str]) -> str:
    text = shlex.join(cmd)
    return text.replace(shlex.join(cli()), "graspnet-planar", 1)


def write_json(path: Path, data: Any) -> None:
    from graspnet_planar.fileio import write_text_atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(data, indent=1) + "\n")


def read_json(path: Path) -> Any:
    return json.loads(path.read_text(encoding="utf-8"))


# -- stages ------------------------------------------------------------------------------------------


def make_data(bench: Benchmark, out: Path, jobs: int) -> tuple[Path, Path, list[str]]:
    """Synthesize and build the benchmark under ``out`` unless done; returns (root, shards, commands).

    Parts started side by side on a fresh machine make the data once: the first holds
    ``OUT/data.lock`` while it synthesizes and builds, the others wait for it and then find it done."""
    root, shards = out / "graspnet", out / "shards"
    synth = [*cli(), "synth", str(root), *bench.synth, "-j", str(jobs)]
    build = [*cli(), "build", str(root), "--camera", bench.camera, "--scenes",
             f"{bench.train_scenes},{bench.test_scenes}", "--out", str(shards), "-j", str(jobs)]  # fmt: skip
    commands = [shown(synth), shown(build)]
    done = out / "data.json"
    out.mkdir(parents=True, exist_ok=True)
    with (out / "data.lock").open("a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"waiting for another run making the benchmark's data under {out} ...", flush=True)
            fcntl.flock(lock, fcntl.LOCK_EX)
        if done.is_file() and read_json(done).get("commands") == commands:
            return root, shards, commands
        for cmd, marker in ((synth, root / ".synth-done"), (build, shards / "manifest.json")):
            if marker.exists():
                continue
            print(f"$ {shown(cmd)}", flush=True)
            subprocess.run(cmd, check=True)  # killed if this run stops (see exit_on_sigterm)
            if cmd is synth:
                marker.touch()
        write_json(done, {"commands": commands})
    return root, shards, commands


def exit_on_sigterm() -> None:
    """SIGTERM (``kill``, ``pkill``) ends this process with an exit (status 143), as Ctrl-C does with an
    exception, rather than at once: ``subprocess.run`` then kills a synth/build stage in flight
    (their pool workers end with them, :func:`graspnet_planar.executors.watch_parent`), and a
    training stops where it is (its newest checkpoint is where the same command goes on)."""
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))


def dataset_summary(shards: Path, camera: str, train: list[int], test: list[int]) -> dict[str, Any]:
    from graspnet_planar.shards import ShardReader, read_manifest

    counts = {"train": {"scenes": 0, "views": 0, "labels": 0}, "test_seen": {"scenes": 0, "views": 0, "labels": 0}}
    for entry in read_manifest(shards)["shards"]:
        scene = int(entry["scene"])
        part = "train" if scene in train else "test_seen" if scene in test else None
        if entry["camera"] != camera or part is None:
            continue
        counts[part]["scenes"] += 1
        with ShardReader(shards / entry["file"]) as reader:
            for view in reader:
                counts[part]["views"] += 1
                counts[part]["labels"] += len(view.grasps)
    return counts


def score(root: Path, pred: Path, camera: str, scenes: list[int], jobs: int) -> dict[str, Any]:
    from benchmark.protocol import GRASPNET_PLANAR_V1
    from benchmark.score import score_submission
    from graspnet_planar.executors import make_executor

    with make_executor("local", jobs=jobs) as pool:
        report = score_submission(root, pred, camera=camera, scenes=scenes, split="custom",
                                  protocol=GRASPNET_PLANAR_V1, executor=pool)  # fmt: skip
    res = report["results"]
    return {"AP": 100 * res["AP"], "AP0.8": 100 * res["AP0.8"], "AP0.4": 100 * res["AP0.4"], "views": res["views"]}


def label_bound(out: Path, units: Path, root: Path, shards: Path, camera: str, test: list[int],
                jobs: int) -> dict[str, Any]:  # fmt: skip
    from benchmark.label_submission import write_label_submission

    path = units / "labels.json"
    if path.is_file():
        return dict(read_json(path))
    # a folder of this process's own: parts of the benchmark run side by side, and two of them scoring
    # the labels at once must not write (and clean up) the same submission folder
    (out / "predictions").mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="labels-", dir=out / "predictions") as tmp:
        pred = write_label_submission(shards, Path(tmp) / "labels", camera=camera, scenes=test)
        result = score(root, pred, camera, test, jobs)
    write_json(path, result)
    return result


def unit_config(row: Row, seed: int, overrides: list[str], bench: Benchmark, train: str) -> Any:
    from model_zoo.config import load_zoo_config

    return load_zoo_config(row.recipe, [*COMMON_OVERRIDES, f"data.cameras=['{bench.camera}']",
                                        f"data.train_scenes='{train}'", f"train.seed={seed}",
                                        "train.device='cpu'", *overrides])  # fmt: skip


def schedule(ctx: dict[str, Any]) -> dict[str, Any]:
    """DGCAN (cpu)'s learning-rate steps and the iterations of the full-size recipe it shortens
    (``dgcan_r50``, the paper's schedule; None in a tree without it)."""
    from graspnet_planar.errors import ConfigError
    from model_zoo.config import load_zoo_config

    train = unit_config(ROW_BY_KEY["dgcan"], 0, ctx["overrides"], ctx["bench"], ctx["train"]).train
    try:
        full: int | None = int(load_zoo_config(FULL_RECIPE).train.max_iters)
    except ConfigError:
        full = None
    return {"lr_steps": list(train.lr_steps), "lr_gamma": train.lr_gamma, "full_iterations": full}


def unit_hash(row: Row, seed: int | None, ctx: dict[str, Any]) -> str:
    """The recipe hash a stored unit of ``row`` at ``seed`` (None: untrained, seed 0) must carry."""
    from model_zoo.config import recipe_hash

    source = ROW_BY_KEY[row.cd_of] if row.cd_of else row
    return str(recipe_hash(unit_config(source, 0 if seed is None else seed, ctx["overrides"], ctx["bench"],
                                       ctx["train"])))  # fmt: skip


def loss_curve(run: Path) -> list[list[float]]:
    from model_zoo.train import METRICS_NAME

    curve = []
    for line in (run / METRICS_NAME).read_text(encoding="utf-8").splitlines():
        metric = json.loads(line)
        curve.append([int(metric["step"]), float(metric["loss"])])
    return curve


def flattened(curve: list[list[float]], tolerance: float = 0.05) -> bool | None:
    """Whether the mean loss of the last fifth of the run is within ``tolerance`` (relative) of the
    fifth before it; ``None`` when the curve is too short to say."""
    losses = [loss for _, loss in curve]
    n = len(losses) // 5
    if n < 2:
        return None
    last, before = sum(losses[-n:]) / n, sum(losses[-2 * n : -n]) / n
    return bool(abs(before - last) <= tolerance * abs(before))


def unit_path(store: Path, key: str, seed: int | None) -> Path:
    """Where a stored unit of row ``key`` lives (``seed`` None: the untrained one)."""
    return store / key / ("untrained.json" if seed is None else f"seed{seed}.json")


def checkpoint_path(store: Path, row: Row, seed: int) -> Path:
    return store / row.key / f"seed{seed}-checkpoints.json"


def run_folder(ctx: dict[str, Any], recipe: str, seed: int) -> Path:
    """The training run of ``recipe`` at ``seed`` (weights, checkpoints, metrics)."""
    return Path(ctx["out"]) / "runs" / recipe / f"seed{seed}"


def predict_and_score(row: Row, weights: Path, what: str, ctx: dict[str, Any], *,
                      keep: str | None = None) -> dict[str, Any]:  # fmt: skip
    """Predict the test scenes with ``weights`` (with the collision filter for a CD row) and score
    them; ``what`` names the weights in the submission. ``keep``: the predictions stay in
    ``OUT/predictions/<row>/<keep>`` (for the picture); otherwise they go to a folder of this
    process's own, removed after scoring, so parts run side by side never share one."""
    from model_zoo.predict import predict_shards

    folder = Path(ctx["out"]) / "predictions" / row.key
    folder.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        pred = folder / keep if keep else Path(stack.enter_context(tempfile.TemporaryDirectory(dir=folder))) / "pred"
        camera = ctx["bench"].camera
        predict_shards(weights, ctx["shards"], pred, camera=camera, scenes=ctx["test"], root=ctx["root"],
                       collision_filter=row.cd_of is not None, device="cpu", overwrite=True,
                       method=f"{row.label} {what}", progress=False)  # fmt: skip
        return score(ctx["root"], pred, camera, ctx["test"], ctx["jobs"])


def run_unit(row: Row, seed: int, ctx: dict[str, Any]) -> dict[str, Any]:
    """Train (or reuse) and score one row at one seed; the stored result."""
    from model_zoo.config import recipe_hash
    from model_zoo.train import FINAL_NAME, latest_checkpoint, train

    source = ROW_BY_KEY[row.cd_of] if row.cd_of else row
    config = unit_config(source, seed, ctx["overrides"], ctx["bench"], ctx["train"])
    run = run_folder(ctx, source.recipe, seed)
    expected = recipe_hash(config)
    marker = run / UNIT_NAME
    if marker.is_file() and (old := read_json(marker).get("recipe_hash")) != expected:
        # another recipe trained here (an edited recipe or --set): keep it aside, train afresh
        aside = run.with_name(f"{run.name}.{old}")
        shutil.rmtree(aside, ignore_errors=True)
        run.rename(aside)
        print(f"{row.key} seed {seed}: {run} holds recipe {old}, not {expected}: moved to {aside}", flush=True)
    t0 = time.perf_counter()
    timing = run / "seconds.json"
    if not (run / FINAL_NAME).is_file():
        run.mkdir(parents=True, exist_ok=True)
        write_json(marker, {"recipe_hash": expected})
        resumed = latest_checkpoint(run) is not None
        print(f"{row.key} seed {seed}: training {config.name} (recipe {recipe_hash(config)}) -> {run}", flush=True)
        train(config, out=run, shards=ctx["shards"], resume=resumed)
        # a resumed run counts only its last part: the parts before it were cut off
        write_json(timing, {"train_seconds": time.perf_counter() - t0, "resumed": resumed})
    weights = run / FINAL_NAME
    trained = read_json(timing) if timing.is_file() else {"train_seconds": None, "resumed": None}
    t1 = time.perf_counter()
    scored = predict_and_score(row, weights, f"seed {seed}", ctx, keep=f"seed{seed}")
    curve = loss_curve(run)
    return {
        "recipe": source.recipe,
        "recipe_hash": recipe_hash(config),
        "seed": seed,
        **scored,
        "iterations": config.train.max_iters,
        "train_seconds": trained["train_seconds"],
        "train_resumed": trained["resumed"],
        "predict_score_seconds": time.perf_counter() - t1,
        "loss_curve": curve,
        "loss_flattened": flattened(curve),
    }


def run_checkpoints(row: Row, seed: int, ctx: dict[str, Any]) -> dict[str, Any] | None:
    """Score the kept checkpoints before the final weights of a trained unit (AP against iterations);
    ``None`` when this machine has none of that recipe's (the unit was trained elsewhere)."""
    from model_zoo.config import recipe_hash
    from model_zoo.train import CHECKPOINT_DIR

    config = unit_config(row, seed, ctx["overrides"], ctx["bench"], ctx["train"])
    run = run_folder(ctx, row.recipe, seed)
    marker = run / UNIT_NAME
    if not marker.is_file() or read_json(marker).get("recipe_hash") != recipe_hash(config):
        return None
    points = []
    for weights in sorted((run / CHECKPOINT_DIR).glob("step_*.pt")):
        step = int(weights.stem.removeprefix("step_"))
        if step >= config.train.max_iters:  # the final weights: the unit itself
            continue
        scored = predict_and_score(row, weights, f"seed {seed} step {step}", ctx)
        points.append({"step": step, **{k: scored[k] for k in ("AP", "AP0.8", "AP0.4")}})
    if not points:
        return None
    return {"recipe_hash": recipe_hash(config), "seed": seed, "points": points}


def run_untrained(row: Row, ctx: dict[str, Any]) -> dict[str, Any]:
    """Score the recipe's initial weights (seed 0): what the row reaches without learning."""
    from model_zoo.checkpoint import Checkpoint, save_checkpoint
    from model_zoo.config import recipe_hash
    from model_zoo.train import initial_model, make_dataset

    source = ROW_BY_KEY[row.cd_of] if row.cd_of else row
    recipe = unit_config(source, 0, ctx["overrides"], ctx["bench"], ctx["train"])
    # the model training starts from (a depth range "from the training labels" resolved); the unit
    # keeps the recipe's own hash, like a trained unit
    config, model = initial_model(recipe, make_dataset(recipe, ctx["shards"], train=True))
    weights = ctx["out"] / "runs" / source.recipe / "untrained.pt"
    save_checkpoint(weights, Checkpoint(model={k: v.detach().cpu() for k, v in model.state_dict().items()},
                                        config=config.to_dict(), config_hash=recipe_hash(config), step=0))  # fmt: skip
    scored = predict_and_score(row, weights, "untrained", ctx)
    return {"recipe_hash": recipe_hash(recipe), **scored}


# -- report --------------------------------------------------------------------------------------------


def collect(
    store: Path, rows: list[Row], seeds: list[int], hashes: dict[tuple[str, int | None], str]
) -> list[dict[str, Any]]:
    """Stored units of ``rows`` whose recipe hash is ``hashes[(row, seed)]`` (others are not this
    recipe's: left out, with a line saying so)."""

    def current(path: Path, key: tuple[str, int | None]) -> bool:
        if not path.is_file():
            return False
        stored = read_json(path).get("recipe_hash")
        if stored != hashes[key]:
            print(f"{path}: recipe {stored}, not the current {hashes[key]}: left out of the report", flush=True)
            return False
        return True

    collected = []
    for row in rows:
        units = [read_json(p) for s in seeds if current(p := unit_path(store, row.key, s), (row.key, s))]
        untrained = unit_path(store, row.key, None)
        untrained_ok = current(untrained, (row.key, None))
        curves = {u["seed"]: read_json(p)["points"] for u in units
                  if current(p := checkpoint_path(store, row, u["seed"]), (row.key, u["seed"]))}  # fmt: skip
        paper = PAPER_AP.get(row.paper, {}).get("realsense")
        collected.append({
            "row": row.label,
            "key": row.key,
            "recipe": row.recipe + (" + collision filter" if row.cd_of else ""),
            "paper_row": row.paper,
            "paper_AP": paper[0] if paper else None,
            "seeds": [u["seed"] for u in units],
            "AP": [u["AP"] for u in units],
            "AP0.8": [u["AP0.8"] for u in units],
            "AP0.4": [u["AP0.4"] for u in units],
            "untrained_AP": read_json(untrained)["AP"] if untrained_ok else None,
            "iterations": units[0]["iterations"] if units else None,
            "train_seconds": [u["train_seconds"] for u in units],
            "loss_flattened": [u["loss_flattened"] for u in units],
            # AP (percent) at the kept checkpoints, then the final weights: one list per step, per seed
            "AP_by_iteration": iteration_table(units, curves) if units and len(curves) == len(units) else None,
        })  # fmt: skip
    return collected


def iteration_table(units: list[dict[str, Any]], curves: dict[int, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """``[{"step": s, "AP": [one per seed]}, ...]`` over the steps every seed has, the final weights last."""
    by_step = [{p["step"]: p["AP"] for p in curves[u["seed"]]} for u in units]
    steps = sorted(set.intersection(*(set(seed_curve) for seed_curve in by_step)))
    table = [{"step": step, "AP": [seed_curve[step] for seed_curve in by_step]} for step in steps]
    return [*table, {"step": units[0]["iterations"], "AP": [u["AP"] for u in units]}]


def mean(values: list[float]) -> float:
    return sum(values) / len(values)


def reading(rows: list[dict[str, Any]]) -> list[str]:
    """Which of the paper's orderings hold here, pair by pair, and whether the seeds separate them."""
    by_key = {r["key"]: r for r in rows if len(r["AP"]) >= 1}
    lines = []
    for title, chain in ORDERINGS:
        pairs = []
        for better, worse in itertools.pairwise(chain):
            a, b = by_key.get(better), by_key.get(worse)
            if a is None or b is None:
                pairs.append(f"{ROW_BY_KEY[better].label} vs {ROW_BY_KEY[worse].label}: not measured yet")
                continue
            holds = mean(a["AP"]) > mean(b["AP"])
            apart = min(a["AP"]) > max(b["AP"]) if holds else max(a["AP"]) < min(b["AP"])
            seeded = len(a["AP"]) > 1 and len(b["AP"]) > 1
            if not seeded:
                spread = ", on one seed (no spread to judge it by)"
            else:
                spread = ", every seed agrees" if apart else ", within the seeds' spread"
            verdict = ("holds" if holds else "reversed") + spread
            pairs.append(f"{a['row']} {mean(a['AP']):.2f} vs {b['row']} {mean(b['AP']):.2f}: {verdict}")
        lines.append(f"- **{title}** — " + "; ".join(pairs) + ".")
    learned = []
    for r in rows:
        if r["AP"] and r["untrained_AP"] is not None:
            above = min(r["AP"]) - r["untrained_AP"]
            learned.append(f"{r['row']} {min(r['AP']):.2f} vs {r['untrained_AP']:.2f}"
                           + ("" if above >= UNTRAINED_MARGIN else " (not clearly)"))  # fmt: skip
    if learned:
        lines.append(f"- **Above its untrained self** (the worst seed against the initial weights; clearly: by "
                     f"≥ {UNTRAINED_MARGIN:g} AP) — " + "; ".join(learned) + ".")  # fmt: skip
    return lines


def plot_curves(path: Path, title: str, curves: dict[str, list[list[float]]]) -> None:
    """A line plot of loss against iteration (PIL; one line per seed, moving average of 5 points)."""
    from PIL import Image, ImageDraw, ImageFont

    width, height, margin = 640, 400, 60
    image = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default()
    points = [(s, v) for c in curves.values() for s, v in c if math.isfinite(v)]
    if not points:
        return
    x_max = max(s for s, _ in points) or 1
    y_min, y_max = min(v for _, v in points), max(v for _, v in points)
    y_max = y_max if y_max > y_min else y_min + 1

    def xy(step: float, value: float) -> tuple[float, float]:
        return (margin + (width - 2 * margin) * step / x_max,
                height - margin - (height - 2 * margin) * (value - y_min) / (y_max - y_min))  # fmt: skip

    draw.rectangle([margin, margin, width - margin, height - margin], outline="black")
    for i in range(5):
        value = y_min + (y_max - y_min) * i / 4
        _, y = xy(0, value)
        draw.text((4, y - 6), f"{value:.2f}", fill="black", font=font)
        step = x_max * i / 4
        x, _ = xy(step, y_min)
        draw.text((x - 10, height - margin + 6), f"{step:.0f}", fill="black", font=font)
    draw.text((margin, 20), title, fill="black", font=font)
    draw.text((width // 2 - 20, height - 20), "iteration", fill="black", font=font)
    draw.text((4, margin - 20), "loss", fill="black", font=font)
    colours = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e"]
    for i, (name, curve) in enumerate(sorted(curves.items())):
        values = [v for _, v in curve]
        smooth = [mean(values[max(0, j - 4) : j + 1]) for j in range(len(values))]
        line = [xy(s, v) for (s, _), v in zip(curve, smooth, strict=True)]
        colour = colours[i % len(colours)]
        if len(line) > 1:
            draw.line(line, fill=colour, width=2)
        draw.text((width - margin - 90, margin + 8 + 14 * i), name, fill=colour, font=font)
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path)


def stored_seeds(store: Path) -> set[int]:
    """The seeds of the trained units in ``store`` (``<row>/seed<k>.json``, whatever their recipe)."""
    return {int(m[1]) for p in store.glob("*/seed*.json") if (m := re.fullmatch(r"seed(\d+)\.json", p.name))}


def write_report(out: Path, store: Path, docs: Path, meta: dict[str, Any], rows: list[Row], seeds: list[int],
                 hashes: dict[tuple[str, int | None], str]) -> dict[str, Any]:  # fmt: skip
    """The report of ``rows`` at ``seeds`` from the units in ``store``. The picture shows the first
    row (in ``rows``' order) with a unit whose predictions are on this machine, at its first seed; on a
    machine without them it keeps the picture if ``DOCS/results/predictions.json`` says it is that unit's."""
    collected = collect(store, rows, seeds, hashes)
    data = {
        "benchmark": meta["benchmark"],
        "label_upper_bound": meta["label_upper_bound"],
        "machine": machine(),
        "date": str(datetime.date.today()),
        "rows": collected,
    }
    results = docs / "results"
    write_json(results / "cpu-benchmark.json", data)
    reported = {(r["key"], s) for r in collected for s in r["seeds"]}
    for row in rows:
        if row.cd_of:
            continue
        curves = {f"seed {s}": read_json(unit_path(store, row.key, s))["loss_curve"]
                  for s in seeds if (row.key, s) in reported}  # fmt: skip
        if curves:
            plot_curves(results / f"loss-{row.key}.png", f"{row.label} ({row.recipe}): training loss", curves)
    picture = None
    for key, seed in [(r["key"], r["seeds"][0]) for r in collected if r["seeds"]]:
        pred = out / "predictions" / key / f"seed{seed}"
        shown_unit = {"key": key, "seed": seed, "recipe_hash": hashes[(key, seed)]}
        if pred.is_dir():
            from graspnet_planar.shards import ShardReader, shard_name
            from model_zoo.demo import draw_predictions_beside_labels

            camera, scene = meta["bench"].camera, meta["test_scenes"][0]
            with ShardReader(meta["shards"] / shard_name(scene, camera)) as reader:
                view = next(iter(reader)).view
            image = draw_predictions_beside_labels(pred, meta["shards"], scene, camera, view)
            image.save(results / "predictions.png")  # type: ignore[attr-defined]
            write_json(results / PICTURE_NAME, {**shown_unit, "scene": scene, "view": view})
        # this machine lacks the unit's predictions (made elsewhere): keep its picture, if it is this unit's
        drawn = read_json(results / PICTURE_NAME) if (results / PICTURE_NAME).is_file() else {}
        if (results / "predictions.png").is_file() and {k: drawn.get(k) for k in shown_unit} == shown_unit:
            picture = (key, seed, int(drawn["scene"]), int(drawn["view"]))
            break
    (docs / "results.md").write_text(render_markdown(data, meta, picture, seeds), encoding="utf-8")
    return data


def span(values: list[float]) -> str:
    if not values:
        return "—"
    if len(values) == 1:
        return f"{values[0]:.2f} (1 seed)"
    return f"{mean(values):.2f} ({min(values):.2f}–{max(values):.2f})"


def number(value: float | None, digits: int = 2) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def render_markdown(data: dict[str, Any], meta: dict[str, Any], picture: tuple[str, int, int, int] | None,
                    seeds: list[int]) -> str:  # fmt: skip
    bound = data["label_upper_bound"]["AP"]
    bench = data["benchmark"]
    lines = [
        "# Model zoo results: the CPU ranking benchmark",
        "",
        "Generated by `benchmarks/zoo_results.py` from `docs/results/cpu-benchmark.json`; do not edit by hand.",
        "",
        f"{data['machine']}; {data['date']}; benchmark `{bench['name']}`, camera {bench['camera']}, "
        f"protocol graspnet-planar-v1 (AP in percent, test-seen scenes {bench['test_scenes']}).",
        "",
        "## Reproduce",
        "",
        "```sh",
        f"python benchmarks/zoo_results.py --out {meta['out_shown']} --benchmark {bench['name']} "
        f"--seeds {' '.join(map(str, seeds))}" + "".join(f" --set {o}" for o in meta["overrides"]),
        "```",
        "",
        "It skips the units already stored in `docs/results/units` (the results of earlier sittings, "
        "kept in git); `--units` with an empty folder measures every unit afresh. It runs (when its "
        "data is missing):",
        "",
        "```sh",
        *bench["commands"],
        "```",
        "",
        f"Data: {bench['train']['scenes']} training scenes ({bench['train']['views']} views, "
        f"{bench['train']['labels']:,} labels), {bench['test_seen']['scenes']} test-seen scenes "
        f"({bench['test_seen']['views']} views, {bench['test_seen']['labels']:,} labels).",
        "",
        "## Results",
        "",
        f"Label upper bound (the test labels as predictions): **{bound:.2f} AP**; one third of it: {bound / 3:.2f}.",
        "",
        "| row | recipe | AP mean (min–max) | AP0.8 | AP0.4 | untrained AP | seeds | iterations | "
        "loss flattened | train s (mean) | paper AP (seen) | paper row |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|---:|---:|---|",
    ]
    for r in data["rows"]:
        train_s = [t for t in r["train_seconds"] if t is not None]
        flat = ", ".join("yes" if f else "no" if f is not None else "?" for f in r["loss_flattened"]) or "—"
        lines.append(
            f"| {r['row']} | `{r['recipe']}` | {span(r['AP'])} | {span(r['AP0.8'])} | {span(r['AP0.4'])} | "
            f"{number(r['untrained_AP'])} | {len(r['AP'])} | {r['iterations'] or '—'} | {flat} | "
            f"{number(mean(train_s) if train_s else None, 0)} | {number(r['paper_AP'])} | {r['paper_row']} |"
        )
    lines += ["", "## Loss curves", ""]
    for r in data["rows"]:
        if r["AP"] and "collision filter" not in r["recipe"]:
            lines.append(f"![{r['row']} loss](results/loss-{r['key']}.png)")
    if picture:
        lines += ["", "## Predictions beside labels", "",
                  f"`{picture[0]}` seed {picture[1]}, scene {picture[2]} view {picture[3]}: the best 50 predictions "
                  "(left) and labels (right), coloured by score.", "",
                  "![predictions](results/predictions.png)"]  # fmt: skip
    curved = [r for r in data["rows"] if r.get("AP_by_iteration")]
    if curved:
        lines += ["", "## AP against training iterations", "",
                  "The kept checkpoints, predicted and scored like the final weights (AP, percent; the last "
                  "line is the final weights).", ""]  # fmt: skip
    for r in curved:
        if lines[-1]:
            lines.append("")
        lines += [f"| {r['row']}: iteration | " + " | ".join(f"seed {s}" for s in r["seeds"]) + " | mean |",
                  "|---:|" + "---:|" * (len(r["seeds"]) + 1)]  # fmt: skip
        lines += [f"| {p['step']} | " + " | ".join(f"{ap:.2f}" for ap in p["AP"]) + f" | {mean(p['AP']):.2f} |"
                  for p in r["AP_by_iteration"]]  # fmt: skip
    lines += ["", "## Reading", "", *reading(data["rows"]), ""]
    missing = [r["row"] for r in data["rows"] if len(r["AP"]) < len(seeds)]
    if missing:
        pending = ", ".join(missing)
        lines += [f"Not yet measured with every seed: {pending} (the benchmark runs in resumable parts).", ""]
    dgcan = next((r for r in data["rows"] if r["key"] == "dgcan" and r["AP"]), None)
    if dgcan:
        reached = mean(dgcan["AP"]) >= bound / 3
        lines += [f"DGCAN (cpu) mean AP {mean(dgcan['AP']):.2f} against one third of the label bound "
                  f"{bound / 3:.2f}: {'reached' if reached else 'not reached'}."
                  + ("" if reached else " " + what_bounds(dgcan, bound, meta.get("schedule", {}))), ""]  # fmt: skip
    return "\n".join(lines)


def what_bounds(row: dict[str, Any], bound: float, schedule: dict[str, Any]) -> str:
    """The measured reading of what keeps a row below its goal, from its AP against iterations: still
    rising at the end of a loss curve that has not flattened (the schedule bounds it), or not."""
    table = row.get("AP_by_iteration") or []
    if len(table) < 2:
        return "Its AP against iterations is not measured (no kept checkpoints scored)."
    steps = list(schedule.get("lr_steps") or [])
    gamma = schedule.get("lr_gamma")
    parts = []
    for a, b in itertools.pairwise(table):
        drop = [s for s in steps if a["step"] <= s < b["step"]]
        after = f" (the learning rate ×{gamma:g} at {', '.join(map(str, drop))})" if drop and gamma else ""
        parts.append(f"{mean(a['AP']):.2f} → {mean(b['AP']):.2f} from iteration {a['step']} to {b['step']}{after}")
    before, last = table[-2], table[-1]
    every = all(y > x for x, y in zip(before["AP"], last["AP"], strict=True))
    flat = [f for f in row["loss_flattened"] if f is not None]
    still_falling = bool(flat) and not all(flat)
    loss = "had not flattened" if still_falling else "had flattened" if flat else "is too short to judge"
    text = (f"What bounds it, measured (the table above): its mean AP went {'; '.join(parts)}; the last step "
            f"{'rose on every seed' if every else 'did not rise on every seed'}, and its loss {loss}; the labels "
            f"themselves score {bound:.2f}.")  # fmt: skip
    if every and still_falling:
        train_s = [t for t in row["train_seconds"] if t is not None]
        cost = f" cost {mean(train_s) / 60:.0f} min a seed here (two units at a time on 2 cores)" if train_s else ""
        text += f" The schedule bounds it: {last['step']} iterations{cost}"
        full = schedule.get("full_iterations")
        text += f"; the full recipe `{FULL_RECIPE}` trains {full:,}." if full else "."
        text += f" Whether a longer CPU schedule reaches {bound / 3:.2f} is not measured here."
    else:
        text += " More iterations of this schedule would not close the gap alone."
    return text


# -- main ------------------------------------------------------------------------------------------------


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/cpu-benchmark"))
    parser.add_argument("--benchmark", choices=sorted(BENCHMARKS), default="cpu-v1")
    parser.add_argument("--root", type=Path, help="an existing GraspNet tree instead of the benchmark's")
    parser.add_argument("--shards", type=Path, help="its shard folder (with --root)")
    parser.add_argument("--train-scenes", help="with --root: training scenes (default: the benchmark's)")
    parser.add_argument("--test-scenes", help="with --root: test scenes (default: the benchmark's)")
    parser.add_argument("--rows", nargs="+", choices=[r.key for r in ROWS], default=[r.key for r in ROWS])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="recipe override applied to every row (repeatable; part of the recipe hash)")  # fmt: skip
    parser.add_argument("--max-minutes", type=float, default=None, help="stop after the unit that crosses this")
    parser.add_argument("--report", action="store_true", help="only write the report from stored units")
    parser.add_argument("--docs", type=Path, default=Path("docs"), help="where results.md and results/ go")
    parser.add_argument("--jobs", type=int, default=1, help="processes for synth/build and scoring")
    parser.add_argument("--units", type=Path, default=None,
                        help="where the units' results live (default: DOCS/results/units, kept in git)")  # fmt: skip
    args = parser.parse_args()
    exit_on_sigterm()
    store: Path = args.units if args.units is not None else args.docs / "results" / "units"

    from graspnet_planar.ranges import format_id_ranges, parse_id_ranges

    bench = BENCHMARKS[args.benchmark]
    out: Path = args.out
    if args.root is not None:
        if args.shards is None:
            parser.error("--root needs --shards")
        root, shards, commands = args.root, args.shards, ["(an existing tree: --root/--shards)"]
    else:
        root, shards, commands = make_data(bench, out, args.jobs)
    train_ids = parse_id_ranges(args.train_scenes or bench.train_scenes, what="--train-scenes")
    test_ids = parse_id_ranges(args.test_scenes or bench.test_scenes, what="--test-scenes")
    train_text = format_id_ranges(train_ids)
    print("benchmark data:", *commands, sep="\n  ", flush=True)
    summary = out / "dataset.json"
    if not summary.is_file():
        write_json(summary, dataset_summary(shards, bench.camera, train_ids, test_ids))
    counts = read_json(summary)
    stored_counts = store / "dataset.json"
    if not stored_counts.is_file():
        write_json(stored_counts, counts)
    elif (theirs := read_json(stored_counts)) != counts:
        print(f"error: the units in {store} were measured on other data than {shards}: label counts "
              f"{theirs} there, {counts} here (another benchmark, or its data changed); "
              "give another --units folder", file=sys.stderr)  # fmt: skip
        return 2
    bound = label_bound(out, store, root, shards, bench.camera, test_ids, args.jobs)
    print(f"label upper bound: AP {bound['AP']:.2f}", flush=True)

    rows = [ROW_BY_KEY[k] for k in args.rows]
    # a cd row needs its source row's weights at the same seed: right after that unit, while they are
    # on this machine (a cd row without its source among --rows trains the source's weights itself)
    plan: list[tuple[Row, int | None]] = []
    for row in rows:
        if row.cd_of and row.cd_of in args.rows:
            continue
        for seed in [None, *args.seeds]:
            plan.append((row, seed))
            plan += [(cd, seed) for cd in rows if cd.cd_of == row.key]
    ctx: dict[str, Any] = {
        "out": out, "bench": bench, "root": root, "shards": shards, "train": train_text, "test": test_ids,
        "overrides": args.overrides, "jobs": args.jobs,
    }  # fmt: skip
    t_start = time.perf_counter()
    stopped, units = False, 0
    if not args.report:
        for row, seed in plan:
            path = unit_path(store, row.key, seed)
            if path.is_file():
                stored = read_json(path).get("recipe_hash")
                expected = unit_hash(row, seed, ctx)
                if stored == expected:
                    continue
                # a result of another recipe (edited, or other --set): never reported as this one
                aside = path.with_name(f"{path.stem}.{stored}.json")
                path.replace(aside)
                print(f"{row.key}: {path.name} was recipe {stored}, not {expected}: moved to {aside.name}", flush=True)
            over = args.max_minutes is not None and time.perf_counter() - t_start > 60 * args.max_minutes
            if over and units:  # every call does at least one unit
                stopped = True
                break
            t0 = time.perf_counter()
            result = run_untrained(row, ctx) if seed is None else run_unit(row, seed, ctx)
            write_json(path, result)
            units += 1
            what = "untrained" if seed is None else f"seed {seed}"
            print(f"{row.key} {what}: AP {result['AP']:.2f} ({time.perf_counter() - t0:.0f} s)", flush=True)
    meta = {
        "benchmark": {"name": bench.name, "camera": bench.camera, "commands": commands,
                      "train_scenes": train_text, "test_scenes": format_id_ranges(test_ids), **counts},
        "label_upper_bound": bound,
        "bench": bench,
        "shards": shards,
        "test_scenes": test_ids,
        "overrides": args.overrides,
        "out_shown": os.path.relpath(out) if not out.is_absolute() else str(out),
        "schedule": schedule(ctx),
    }
    if not args.report and not stopped:
        for row in rows:
            if row.key not in CURVE_ROWS:
                continue
            for seed in args.seeds:
                path, expected = checkpoint_path(store, row, seed), unit_hash(row, seed, ctx)
                measured = path.is_file() and read_json(path).get("recipe_hash") == expected
                if measured or not unit_path(store, row.key, seed).is_file():
                    continue
                t0 = time.perf_counter()
                curve = run_checkpoints(row, seed, ctx)
                if curve is None:
                    print(f"{row.key} seed {seed}: no checkpoints of recipe {expected} under {out / 'runs'}: "
                          "its AP against iterations is not measured here", flush=True)  # fmt: skip
                    continue
                write_json(path, curve)
                print(f"{row.key} seed {seed}: checkpoints " + ", ".join(f"{p['step']}: AP {p['AP']:.2f}"
                      for p in curve["points"]) + f" ({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    # the report is the whole benchmark's, whichever part this run measured: every row, every seed
    # stored (units of another recipe are left out, with a line saying so)
    seeds = sorted(set(args.seeds) | stored_seeds(store))
    hashes = {(row.key, seed): unit_hash(row, seed, ctx) for row in ROWS for seed in [None, *seeds]}
    write_report(out, store, args.docs, meta, list(ROWS), seeds, hashes)
    print(f"wrote {args.docs / 'results.md'} and {args.docs / 'results' / 'cpu-benchmark.json'}")
    if stopped:
        print(f"stopped after {args.max_minutes} minutes; run the same command again to go on")
    return 0


if __name__ == "__main__":
    sys.exit(main())
