"""The ``graspnet-planar`` command line. Library code logs; only this module prints."""

from __future__ import annotations

import logging
import sys

import click

from graspnet_planar import GraspnetPlanarError, __version__


class _Group(click.Group):
    """Turns the toolkit's typed errors into one-line messages and exit status 2."""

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
    from graspnet_planar.demo import run_demo

    for line in run_demo(out, n_grasps=n_grasps, seed=seed):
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
@click.option("--label-density", type=click.Choice(["tiny", "small", "full"]), default="small", show_default=True)
@click.option(
    "--camera",
    "cameras",
    type=click.Choice(["realsense", "kinect"]),
    multiple=True,
    help="Cameras to render (repeatable; default both).",
)
@click.option("--no-noise", is_flag=True, help="Write noise-free depth.")
@click.option("--seed", default=0, show_default=True, help="Same seed, same bytes.")
@click.option("--jobs", "-j", default=1, show_default=True, help="Worker processes.")
def synth(out: str, scenes: str, views: int, objects_per_scene: int, num_objects: int, models_dir: str | None,
          model_scale: float | None, label_density: str, cameras: tuple[str, ...], no_noise: bool, seed: int,
          jobs: int) -> None:  # fmt: skip
    """Write a complete synthetic GraspNet-1Billion-layout dataset to OUT."""
    import time

    from tqdm import tqdm

    from graspnet_planar.ranges import parse_id_ranges
    from graspnet_planar.synth.generate import SynthConfig, generate_dataset, load_objects

    config = SynthConfig(
        scenes=tuple(parse_id_ranges(scenes, what="--scenes")), views=views, objects_per_scene=objects_per_scene,
        num_objects=num_objects, label_density=label_density, seed=seed,
        cameras=tuple(cameras) or ("realsense", "kinect"), models_dir=models_dir, model_scale=model_scale,
        noise=not no_noise,
    )  # fmt: skip
    n_objects = len(load_objects(config))
    t0 = time.perf_counter()
    with (
        tqdm(total=n_objects, desc="objects", unit="obj") as bar_o,
        tqdm(total=len(config.scenes), desc="scenes", unit="scene") as bar_s,
    ):
        summary = generate_dataset(
            out, config, jobs=jobs, on_object=lambda _: bar_o.update(), on_scene=lambda _: bar_s.update()
        )
    click.echo(
        f"wrote {out}: {summary['objects']} objects ({summary['label_points']:,} label points, "
        f"{summary['positive_slots']:,} force-closure slots), {summary['scenes']} scenes, "
        f"{summary['views']} views in {time.perf_counter() - t0:.1f} s"
    )


if __name__ == "__main__":
    main()
