"""The model zoo's stage of ``graspnet-planar demo`` (a ``graspnet_planar.demo`` entry point): train
a tiny recipe briefly on the demo's shards, predict the test scene, score it with the benchmark.

It runs after the benchmark stage and puts the trained model beside that stage's reference rows
(the labels themselves, and the labels with random scores) in one Table II."""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterator
from pathlib import Path

__all__ = ["DEMO_RECIPE", "run_demo_stage"]

#: The packaged recipe the demo trains.
DEMO_RECIPE = "demo_tiny"


def run_demo_stage(out: str | Path) -> Iterator[str]:
    """Yields the lines to print. Expects ``out/graspnet`` (synth) and ``out/shards`` (build)."""
    from benchmark.protocol import GRASPNET_PLANAR_V1
    from benchmark.report import load_report, table_ii, write_report
    from benchmark.score import score_submission
    from graspnet_planar.executors import make_executor
    from model_zoo.config import load_zoo_config, recipe_hash
    from model_zoo.predict import predict_shards
    from model_zoo.registry import build_model
    from model_zoo.train import train

    out = Path(out)
    root, shards = out / "graspnet", out / "shards"
    config = load_zoo_config(DEMO_RECIPE)
    run = out / "zoo" / config.name
    shutil.rmtree(run, ignore_errors=True)
    n_params = sum(p.numel() for p in build_model(config).parameters())
    yield ""
    yield (
        f"  zoo train: recipe {config.name} ({config.model.name}, {n_params:,} parameters, hash "
        f"{recipe_hash(config)}): {config.train.max_iters} iterations, batch {config.train.batch_size}, "
        f"views scaled by {config.data.scale:g}, scene {config.data.train_scenes}"
    )
    result = train(config, out=run, shards=shards, progress=False)
    losses = [m["loss"] for m in result.metrics]
    yield (
        f"  zoo train: loss {losses[0]:.3f} -> {losses[-1]:.3f} in {result.seconds:.1f} s; "
        f"weights {result.weights} (checkpoints, metrics.jsonl beside it)"
    )
    pred = out / "predictions" / config.name
    scenes = [100]
    predicted = predict_shards(result.weights, shards, pred, camera="realsense", scenes=scenes, root=root,
                               overwrite=True, progress=False)  # fmt: skip
    yield (
        f"  zoo predict: {predicted.views} views of scene 100, {predicted.grasps} grasps, "
        f"{1000 * predicted.seconds_per_view:.0f} ms/view; planar-v1 submission {pred} validates"
    )
    t0 = time.perf_counter()
    with make_executor("local", jobs=1) as pool:
        report = score_submission(root, pred, camera="realsense", scenes=scenes, split="custom",
                                  protocol=GRASPNET_PLANAR_V1, executor=pool)  # fmt: skip
    path = out / f"report_{config.name}.json"
    write_report(path, report)
    seconds = time.perf_counter() - t0
    yield f"  bench score: {config.name} scored with {GRASPNET_PLANAR_V1.name} in {seconds:.1f} s ({path})"
    reports = [load_report(p) for p in (out / "report_labels.json", out / "report_shuffled.json") if p.exists()]
    yield "  " + table_ii([*reports, report]).replace("\n", "\n  ")
