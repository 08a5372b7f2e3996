"""The model zoo's stage of ``graspnet-planar demo`` (a ``graspnet_planar.demo`` entry point): train
a tiny recipe briefly on the demo's shards, predict the test scene, score it with the benchmark.

It runs after the benchmark stage and puts the trained model beside that stage's reference rows
(the labels themselves, and the labels with random scores) in one Table II.

The run is made repeatable: one torch thread (a different thread count sums convolutions in another
order) and torch's deterministic algorithms while it trains and predicts, the recipe's seed for the
weights and the data order. A different CPU can still round differently, so the stage then checks
what matters — its AP is above 0 and its median jaw opening is within a factor of 2 of the labels'
— and raises :class:`DemoCheckError` (the CLI exits with status 2) when either fails. It draws its
predictions beside the labels on the first test view (``demo-output/zoo_demo_tiny_view.png``)."""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterator
from pathlib import Path

from graspnet_planar.errors import GraspnetPlanarError

__all__ = [
    "DEMO_RECIPE",
    "DemoCheckError",
    "check_demo_model",
    "draw_predictions_beside_labels",
    "median_jaw_openings",
    "run_demo_stage",
]

#: The packaged recipe the demo trains.
DEMO_RECIPE = "demo_tiny"

#: The demo model's median jaw opening must lie within this factor of the labels'.
WIDTH_FACTOR = 2.0

#: The jaw openings checked are those of each view's best-scored predictions, this many.
TOP_GRASPS = 10


class DemoCheckError(GraspnetPlanarError):
    """The demo's model does not do what the demo promises (AP > 0, jaws about as wide as the labels')."""


def check_demo_model(ap: float, median_width: float, label_median_width: float, *, recipe: str = DEMO_RECIPE) -> None:
    """Raise :class:`DemoCheckError` unless ``ap > 0`` and the median predicted jaw opening
    (:func:`median_jaw_openings`) is within :data:`WIDTH_FACTOR` of the labels' (original pixels)."""
    problems = []
    if not ap > 0:
        problems.append(f"AP {100 * ap:.2f} (want > 0)")
    if not (label_median_width / WIDTH_FACTOR <= median_width <= label_median_width * WIDTH_FACTOR):
        problems.append(
            f"median jaw opening {median_width:.1f} px against the labels' {label_median_width:.1f} px "
            f"(want within a factor of {WIDTH_FACTOR:g})"
        )
    if problems:
        raise DemoCheckError(f"demo check failed for {recipe}: " + "; ".join(problems))


def median_jaw_openings(
    pred: str | Path, shards: str | Path, scene: int, camera: str, *, top: int = TOP_GRASPS
) -> tuple[float, float, list[int]]:
    """Median jaw opening ``w`` (original pixels) of a submission's ``top`` best-scored rows per view
    and of the shard labels, over a scene's views; and the view ids.

    The best rows are the ones the AP's first P@k rest on; a dense model with no Q threshold also
    returns weak peaks on the background, whose widths say nothing about its grasps. A view without
    predictions counts as 0 px.
    """
    import numpy as np

    from benchmark.submission import Submission
    from graspnet_planar.shards import ShardReader, shard_name

    predicted, labels = [], []
    with Submission.open(pred) as submission, ShardReader(Path(shards) / shard_name(scene, camera)) as reader:
        views = reader.view_ids()
        for v in views:
            rows = np.asarray(submission.load_view(scene, camera, v), dtype=np.float64).reshape(-1, 7)
            best = rows[np.argsort(-rows[:, 6], kind="stable")[:top], 3]
            predicted.append(best if len(best) else np.zeros(1))
            labels.append(reader.read_view(v).grasps.w)
    return float(np.median(np.concatenate(predicted))), float(np.median(np.concatenate(labels))), views


def draw_predictions_beside_labels(
    pred: str | Path, shards: str | Path, scene: int, camera: str, view: int, *, max_grasps: int = 50
) -> object:
    """One picture: the view with its best ``max_grasps`` predicted rectangles (left) and best labels
    (right), coloured by score (:func:`graspnet_planar.visualize.draw_planar_grasps`). Returns a PIL image."""
    import numpy as np
    from PIL import Image, ImageDraw, ImageFont

    from benchmark.submission import Submission
    from graspnet_planar.grasps import PlanarGrasps
    from graspnet_planar.shards import ShardReader, shard_name
    from graspnet_planar.visualize import draw_planar_grasps

    with ShardReader(Path(shards) / shard_name(scene, camera)) as reader:
        shard_view = reader.read_view(view)
    with Submission.open(pred) as submission:
        rows = np.asarray(submission.load_view(scene, camera, view), dtype=np.float64).reshape(-1, 7)
    u, v, d, w, h, theta, score = rows.T
    predicted = PlanarGrasps(u=u, v=v, d=d, w=w, h=h, theta=theta, score=score)
    rgb = shard_view.rgb()
    left = draw_planar_grasps(rgb, predicted, max_grasps=max_grasps)
    right = draw_planar_grasps(rgb, shard_view.grasps, max_grasps=max_grasps)
    height, width = rgb.shape[:2]
    canvas = Image.new("RGB", (2 * width + 10, height + 40), "white")
    canvas.paste(Image.fromarray(left), (0, 40))
    canvas.paste(Image.fromarray(right), (width + 10, 40))
    draw = ImageDraw.Draw(canvas)
    try:
        font = ImageFont.load_default(size=24)
    except TypeError:  # Pillow < 10.1: one fixed-size bitmap font
        font = ImageFont.load_default()
    draw.text((10, 8), f"predictions: best {min(max_grasps, len(predicted))} of {len(predicted)}", fill="black",
              font=font)  # fmt: skip
    n_labels = len(shard_view.grasps)  # ASCII titles: the default font has no dashes or arrows
    title = f"labels: best {min(max_grasps, n_labels)} of {n_labels}, scene {scene} {camera} view {view}"
    draw.text((width + 20, 8), f"{title}; colour = score, blue 0 to red 1", fill="black", font=font)
    return canvas


class _Repeatable:
    """One torch thread and deterministic algorithms inside; the previous settings restored after."""

    def __enter__(self) -> None:
        import torch

        self.threads = torch.get_num_threads()
        self.deterministic = torch.are_deterministic_algorithms_enabled()
        torch.set_num_threads(1)
        torch.use_deterministic_algorithms(True)

    def __exit__(self, *exc: object) -> None:
        import torch

        torch.set_num_threads(self.threads)
        torch.use_deterministic_algorithms(self.deterministic)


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
    with _Repeatable():
        result = train(config, out=run, shards=shards, progress=False)
    losses = [m["loss"] for m in result.metrics]
    yield (
        f"  zoo train: loss {losses[0]:.3f} -> {losses[-1]:.3f} in {result.seconds:.1f} s; "
        f"weights {result.weights} (checkpoints, metrics.jsonl beside it)"
    )
    pred = out / "predictions" / config.name
    scenes = [100]
    with _Repeatable():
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
    median_w, label_w, views = median_jaw_openings(pred, shards, scenes[0], "realsense")
    picture = out / f"zoo_{config.name}_view.png"
    draw_predictions_beside_labels(pred, shards, scenes[0], "realsense", views[0]).save(picture)  # type: ignore[attr-defined]
    yield f"  zoo show: {picture} (scene {scenes[0]} view {views[0]}: predictions left, labels right)"
    ap = float(report["results"]["AP"])
    check_demo_model(ap, median_w, label_w, recipe=config.name)
    yield (
        f"  zoo check: OK — AP {100 * ap:.2f} > 0; median jaw opening of the best {TOP_GRASPS} per view "
        f"{median_w:.1f} px, the labels' "
        f"{label_w:.1f} px (within a factor of {WIDTH_FACTOR:g})"
    )
