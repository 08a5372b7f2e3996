"""The ``graspnet-planar`` command line. Library code logs; only this module prints."""

from __future__ import annotations

import logging
import sys

import click

from graspnet_planar import GraspnetPlanarError, __version__
from graspnet_planar.sources.graspnet import CAMERAS

#: Entry-point group through which other packages (``benchmark``, ``model_zoo``) add command
#: groups, so this package never imports them (the dependency runs the other way).
PLUGIN_GROUP = "graspnet_planar.commands"


def _plugins() -> dict[str, object]:
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=PLUGIN_GROUP)}


#: The optional extra each plugin command needs (``pip install 'graspnet-planar[EXTRA]'``).
_EXTRA_OF = {"bench": "scoring", "serve": "server", "worker": "server", "server": "server", "submit": "server",
             "zoo": "zoo"}  # fmt: skip


def _unavailable(name: str, exc: ImportError) -> click.Command:
    """A stand-in for a plugin command whose optional dependencies are missing: says which extra to install."""
    extra = _EXTRA_OF.get(name, "...")
    message = f"'{name}' needs optional dependencies: pip install 'graspnet-planar[{extra}]' ({exc})"

    def run() -> None:
        click.echo(f"error: {message}", err=True)
        sys.exit(2)

    return click.Command(name, callback=run, help=f"(unavailable: {message})", context_settings={
        "ignore_unknown_options": True, "allow_extra_args": True})  # fmt: skip


class _Group(click.Group):
    """Turns the toolkit's typed errors into one-line messages and exit status 2, and loads the
    plugin command groups (``bench``, ``zoo``) on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *_plugins()})

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        command = super().get_command(ctx, name)
        if command is None and name in (plugins := _plugins()):
            try:
                command = plugins[name].load()  # type: ignore[attr-defined]
            except ImportError as exc:  # an optional extra is not installed
                command = _unavailable(name, exc)
        return command

    def invoke(self, ctx: click.Context):  # type: ignore[no-untyped-def]
        try:
            return super().invoke(ctx)
        except GraspnetPlanarError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="graspnet-planar")
@click.option("-v", "--verbose", count=True, help="More log output (-v info, -vv debug).")
def main(verbose: int) -> None:
    """GraspNet-Planar: planar RGB-D grasp labels, benchmark and reference models."""
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


@main.command()
@click.option(
    "--out",
    default="demo-output",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Folder for the demo's dataset and outputs.",
)
@click.option("--grasps", "n_grasps", default=2000, show_default=True, help="Candidate grasps to score.")
@click.option("--seed", default=0, show_default=True, help="Random seed (same seed, same result).")
def demo(out: str, n_grasps: int, seed: int) -> None:
    """Write a small synthetic dataset, read a view back, score grasps, print what happened."""
    from graspnet_planar.demo import run_demo, run_pipeline_demo

    for line in run_demo(out, n_grasps=n_grasps, seed=seed):
        click.echo(line)
    for line in run_pipeline_demo(out):
        click.echo(line)
    from importlib.metadata import entry_points

    for stage in sorted(entry_points(group="graspnet_planar.demo"), key=lambda ep: ep.name):  # benchmark, zoo
        for line in stage.load()(out):
            click.echo(line)


@main.command()
@click.argument("out", type=click.Path(file_okay=False, path_type=str))
@click.option("--scenes", default="0", show_default=True, help="Scene ids to write, e.g. 0-99 or 0,5,7-9.")
@click.option("--views", default=256, show_default=True, help="Views per scene and camera (GraspNet: 256).")
@click.option("--objects-per-scene", default=6, show_default=True)
@click.option("--num-objects", default=12, show_default=True, help="Size of the procedural object set.")
@click.option(
    "--models",
    "models_dir",
    type=click.Path(exists=True, file_okay=False),
    default=None,
    help="Use the .obj/.stl/.ply meshes of this folder instead of the procedural set.",
)
@click.option("--scale", "model_scale", type=float, default=None, help="Scale for --models meshes (0.001 for mm).")
@click.option(
    "--repair",
    "repair_models",
    is_flag=True,
    help="Close open or non-manifold --models meshes with a watertight remesh (prints what changed per file).",
)
@click.option(
    "--repair-resolution",
    default=64,
    show_default=True,
    help="Grid cells along a repaired mesh's longest side.",
)
@click.option("--label-density", type=click.Choice(["tiny", "small", "full"]), default="small", show_default=True)
@click.option(
    "--camera",
    "cameras",
    type=click.Choice(CAMERAS),
    multiple=True,
    help="Cameras to render (repeatable; default both).",
)
@click.option("--no-noise", is_flag=True, help="Write noise-free depth.")
@click.option("--seed", default=0, show_default=True, help="Same seed, same bytes.")
@click.option("--jobs", "-j", default=1, show_default=True, help="Worker processes.")
def synth(out: str, scenes: str, views: int, objects_per_scene: int, num_objects: int, models_dir: str | None,
          model_scale: float | None, repair_models: bool, repair_resolution: int, label_density: str,
          cameras: tuple[str, ...], no_noise: bool, seed: int, jobs: int) -> None:  # fmt: skip
    """Write a complete synthetic GraspNet-1Billion-layout dataset to OUT."""
    import time

    from tqdm import tqdm

    from graspnet_planar.executors import make_executor
    from graspnet_planar.ranges import parse_id_ranges
    from graspnet_planar.synth.generate import SynthConfig, generate_dataset, load_objects

    config = SynthConfig(
        scenes=tuple(parse_id_ranges(scenes, what="--scenes")), views=views, objects_per_scene=objects_per_scene,
        num_objects=num_objects, label_density=label_density, seed=seed,
        cameras=tuple(cameras) or CAMERAS, models_dir=models_dir, model_scale=model_scale,
        repair_models=repair_models, repair_resolution=repair_resolution, noise=not no_noise,
    )  # fmt: skip
    if repair_models and models_dir is None:
        raise click.UsageError("--repair applies to --models meshes")
    objects = load_objects(config)
    if repair_models:
        for obj in objects:
            click.echo(f"{obj.name}: {obj.repair.describe() if obj.repair else 'closed, used as it is'}")
    n_objects = len(objects)
    t0 = time.perf_counter()
    with (
        make_executor("local", jobs=jobs) as pool,  # its workers end with this command, however it ends
        tqdm(total=n_objects, desc="objects", unit="obj") as bar_o,
        tqdm(total=len(config.scenes), desc="scenes", unit="scene") as bar_s,
    ):
        summary = generate_dataset(
            out,
            config,
            executor=pool,
            on_object=lambda _: bar_o.update(),
            on_scene=lambda _: bar_s.update(),
            objects=objects,
        )
    click.echo(
        f"wrote {out}: {summary['objects']} objects ({summary['label_points']:,} label points, "
        f"{summary['positive_slots']:,} force-closure slots), {summary['scenes']} scenes, "
        f"{summary['views']} views in {time.perf_counter() - t0:.1f} s"
    )


def _print_table(rows: list[dict[str, object]]) -> None:
    click.echo(
        f"{'split':<13} {'camera':<10} {'scenes':>6} {'images':>7} {'objects/image':>14} "
        f"{'grasps/image':>13} {'total grasps':>13}"
    )
    for r in rows:
        click.echo(
            f"{r['split']:<13} {r['camera']:<10} {r['scenes']:>6} {r['images']:>7} {r['objects_per_image']:>14.1f} "
            f"{r['grasps_per_image']:>13.1f} {r['total_grasps']:>13,}"
        )


@main.command()
@click.argument("root", type=click.Path(exists=True, file_okay=False))
@click.option("--camera", type=click.Choice(CAMERAS), required=True)
@click.option("--scenes", default="0-99", show_default=True, help="Scene ids, e.g. 0-99 or 0,5,7-9.")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Shard folder.")
@click.option("--config", "config_path", type=click.Path(exists=True, dir_okay=False), help="TOML build config.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override a config key (repeatable).")
@click.option("--jobs", "-j", default=1, show_default=True, help="Parallel scene jobs.")
@click.option("--executor", type=click.Choice(["local", "dask"]), default="local", show_default=True)
@click.option("--scheduler", default=None, help="Dask scheduler address (default: a LocalCluster on 127.0.0.1).")
def build(root: str, camera: str, scenes: str, out: str, config_path: str | None, overrides: tuple[str, ...],
          jobs: int, executor: str, scheduler: str | None) -> None:  # fmt: skip
    """Build GraspNet-Planar shards (MCAP + manifest) from the GraspNet tree at ROOT."""
    import time

    from tqdm import tqdm

    from graspnet_planar.build import plan_shards, run_build
    from graspnet_planar.config import config_hash, load_config
    from graspnet_planar.executors import make_executor
    from graspnet_planar.ranges import parse_id_ranges

    config = load_config(config_path, overrides)
    plans = plan_shards(root, camera, parse_id_ranges(scenes, what="--scenes"), config)
    n_views = sum(len(p.views) for p in plans)
    click.echo(
        f"building {len(plans)} shards ({n_views} views with camera tilt < {config.views.max_tilt_deg:g}°) "
        f"from {root} into {out}, config {config_hash(config)}"
    )
    t0 = time.perf_counter()
    with (
        tqdm(total=len(plans), desc="scenes", unit="scene") as bar_s,
        tqdm(total=n_views, desc="views", unit="view") as bar_v,
        make_executor(executor, jobs=jobs, scheduler=scheduler) as pool,
    ):

        def on_shard(plan, summary, error):  # type: ignore[no-untyped-def]
            bar_s.update()
            bar_v.update(len(plan.views))
            if error:
                tqdm.write(f"scene {plan.scene} ({plan.camera}) failed: {error}")

        result = run_build(root, out, plans, config, pool, on_shard=on_shard,
                           extra={"source": str(root), "command": "build"})  # fmt: skip
    seconds = time.perf_counter() - t0
    grasps = sum(s.grasps for s in result.built + result.skipped)
    click.echo(
        f"{len(result.built)} shards built, {len(result.skipped)} already complete (skipped), "
        f"{len(result.failed)} failed; {grasps:,} grasps; {seconds:.1f} s"
    )
    if result.failed:
        for plan, message in result.failed:
            click.echo(f"  failed: scene {plan.scene} {plan.camera}: {message}", err=True)
        click.echo("no manifest written; fix the causes above and rerun the same command to finish", err=True)
        sys.exit(1)
    click.echo(f"manifest: {result.manifest}")


@main.command()
@click.argument("shards", type=click.Path(exists=True, file_okay=False))
def inspect(shards: str) -> None:
    """Per split: images, objects/image, grasps/image, total grasps (the paper's Table I row)."""
    from graspnet_planar.build import summarize_shards

    _print_table(summarize_shards(shards))


@main.command()
@click.argument("shards", type=click.Path(exists=True, file_okay=False))
@click.option("--root", required=True, type=click.Path(exists=True, file_okay=False),
              help="The GraspNet tree the shards were built from (models, SDFs, poses).")  # fmt: skip
@click.option("--sample", type=click.IntRange(min=1), default=None, help="Labels to re-judge (default: all).")
@click.option("--seed", default=0, show_default=True, help="Seed of the sample.")
@click.option("--min-agreement", type=click.FloatRange(0.0, 1.0), default=0.97, show_default=True,
              help="Exit 1 if the share of labels at the evaluator's μ is below this.")  # fmt: skip
@click.option("--json", "json_path", type=click.Path(dir_okay=False), default=None, help="Also write the figures here.")
def audit(shards: str, root: str, sample: int | None, seed: int, min_agreement: float, json_path: str | None) -> None:
    """Re-judge stored labels with the evaluator's own models, through the planar round trip.

    Prints, per object and overall, the share of labels the benchmark finds collision-free (and not
    empty) and the share it scores at the label's μ; exits 1 when the μ-equal share is below
    --min-agreement.
    """
    import json
    from pathlib import Path

    from tqdm import tqdm

    from graspnet_planar.audit import audit_shards
    from graspnet_planar.shards import read_manifest

    total = sum(int(e["grasps"]) for e in read_manifest(shards)["shards"])
    with tqdm(total=min(sample or total, total), desc="labels", unit="label") as bar:
        result = audit_shards(shards, root, sample=sample, seed=seed, on_view=bar.update)
    click.echo(f"{result.overall.labels:,} of {result.total_labels:,} labels re-judged with {result.protocol}")
    click.echo(f"{'object':>8} {'labels':>8} {'collision-free':>15} {'same μ':>8} {'μ ±1 step':>10}")
    rows = [(str(k), v) for k, v in sorted(result.per_object.items())] + [("all", result.overall)]
    for name, a in rows:
        click.echo(f"{name:>8} {a.labels:>8} {a.collision_free_share:>15.1%} {a.mu_equal_share:>8.1%} "
                   f"{a.mu_within_one_step_share:>10.1%}")  # fmt: skip
    if json_path:
        Path(json_path).write_text(json.dumps(result.to_dict(), indent=2) + "\n", encoding="utf-8")
    if result.overall.mu_equal_share < min_agreement:
        share = result.overall.mu_equal_share
        click.echo(f"agreement {share:.4f} is below --min-agreement {min_agreement:g}", err=True)
        sys.exit(1)


@main.command()
@click.argument("shards", type=click.Path(exists=True, file_okay=False))
def verify(shards: str) -> None:
    """Check a shard folder: manifest vs files, sizes and SHA-256, every view decodes."""
    from graspnet_planar.shards import verify_shards

    problems = verify_shards(shards)
    if problems:
        for p in problems:
            click.echo(f"problem: {p}", err=True)
        click.echo(f"{len(problems)} problems in {shards}", err=True)
        sys.exit(1)
    click.echo(f"{shards}: OK")


@main.command()
@click.argument("shards", type=click.Path(exists=True, file_okay=False))
@click.option("--scene", type=int, required=True)
@click.option("--view", type=int, required=True)
@click.option(
    "--camera",
    type=click.Choice(CAMERAS),
    default=None,
    help="Which camera's shard (needed when the folder holds both).",
)
@click.option("--out", "out_path", default=None, type=click.Path(dir_okay=False), help="PNG to write.")
@click.option(
    "--mcap",
    "mcap_path",
    default=None,
    type=click.Path(dir_okay=False),
    help="Foxglove file to write: image, depth, rectangles, transforms and every label's gripper.",
)
@click.option("--max-grasps", default=200, show_default=True, help="Draw the best N grasps in the PNG (0 = all).")
def show(
    shards: str, scene: int, view: int, camera: str | None, out_path: str | None, mcap_path: str | None, max_grasps: int
) -> None:
    """Draw a view's rectangles on its RGB image, coloured by score (blue 0 → red 1): a PNG (--out)
    and/or a file to open in Foxglove (--mcap)."""
    from pathlib import Path

    from PIL import Image

    from graspnet_planar.errors import SourceDataError
    from graspnet_planar.shards import ShardReader, shard_name
    from graspnet_planar.visualize import draw_planar_grasps

    if out_path is None and mcap_path is None:
        raise click.UsageError("pass --out PNG, --mcap OUT.mcap, or both")
    cameras = [camera] if camera else list(CAMERAS)
    found = [Path(shards) / shard_name(scene, c) for c in cameras if (Path(shards) / shard_name(scene, c)).exists()]
    if not found:
        raise SourceDataError(f"{shards}: no shard for scene {scene} ({', '.join(cameras)})")
    if len(found) > 1:
        raise SourceDataError(f"{shards}: scene {scene} has shards for both cameras; pass --camera")
    with ShardReader(found[0]) as reader:
        if view not in reader.view_ids():
            raise SourceDataError(f"{found[0]}: no view {view}; views: {reader.view_ids()}")
        v = reader.read_view(view)
    if out_path is not None:
        image = draw_planar_grasps(v.rgb(), v.grasps, max_grasps=max_grasps or None)
        Image.fromarray(image).save(out_path)
        drawn = min(len(v.grasps), max_grasps or len(v.grasps))
        click.echo(f"wrote {out_path}: scene {scene} view {view}, {len(v.grasps)} grasps ({drawn} drawn)")
    if mcap_path is not None:
        from graspnet_planar.shards.foxglove import write_view_file

        write_view_file(mcap_path, v)
        click.echo(f"wrote {mcap_path}: scene {scene} view {view}, {len(v.grasps)} grasps (open it in Foxglove)")


if __name__ == "__main__":
    main()
