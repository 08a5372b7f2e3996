"""The ``zoo`` command group of ``graspnet-planar`` (wired into the main CLI through an entry point).

Library code logs; only this module prints.
"""

from __future__ import annotations

from pathlib import Path

import click

from graspnet_planar.sources.graspnet import CAMERAS

__all__ = ["zoo"]

zoo = click.Group(
    "zoo",
    help="Reference models (DGCAN, its ablations, baselines): train from shards, predict submissions (docs/zoo.md).",
)

_CONFIG_HELP = "A recipe: a TOML path, or a packaged name (graspnet-planar zoo list), e.g. configs/dgcan_r50.toml."


@zoo.command("list")
def list_command() -> None:
    """The registered models and the packaged recipes."""
    from graspnet_planar.errors import GraspnetPlanarError
    from model_zoo.config import load_zoo_config, packaged_configs
    from model_zoo.registry import MODELS, LazyBuilder, describe

    click.echo("models (model_zoo.registry.MODELS):")
    for name in sorted(MODELS):
        builder = MODELS[name]
        try:
            if isinstance(builder, LazyBuilder):
                builder.load()
            state = "available"
        except GraspnetPlanarError as exc:
            state = f"unavailable: {exc}"
        click.echo(f"  {name:<11} {describe(name)} [{state}]")
    click.echo("")
    click.echo("recipes (model_zoo/configs, --config NAME):")
    for name, path in packaged_configs().items():
        try:
            cfg = load_zoo_config(path, check_model=False)
            click.echo(f"  {name:<17} {cfg.model.name:<10} {cfg.description}")
        except GraspnetPlanarError as exc:
            click.echo(f"  {name:<17} (invalid: {exc})")


@zoo.command("config")
@click.option("--config", "config_spec", required=True, help=_CONFIG_HELP)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override a recipe key (repeatable).")
def config_command(config_spec: str, overrides: tuple[str, ...]) -> None:
    """Print a recipe as resolved (extends, overrides, defaults) and its hash."""
    from model_zoo.config import load_zoo_config, recipe_hash

    cfg = load_zoo_config(config_spec, overrides)
    click.echo(f"# recipe {cfg.name}, hash {recipe_hash(cfg)}")
    click.echo(cfg.to_toml(), nl=False)


@zoo.command("train")
@click.option("--config", "config_spec", required=True, help=_CONFIG_HELP)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a recipe key, e.g. train.max_iters=1000 (repeatable).")  # fmt: skip
@click.option("--shards", type=click.Path(exists=True, file_okay=False, path_type=Path), default=None,
              help="Shard folder (default: the recipe's data.shards).")  # fmt: skip
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Run folder (default: runs/<recipe name>).")  # fmt: skip
@click.option("--resume", is_flag=True, help="Continue the run in --out from its newest checkpoint.")
@click.option("--device", default=None, help="auto | cpu | cuda | cuda:N (default: the recipe's train.device).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def train_command(config_spec: str, overrides: tuple[str, ...], shards: Path | None, out: Path | None, resume: bool,
                  device: str | None, quiet: bool) -> None:  # fmt: skip
    """Train a recipe's model from shards: checkpoints, metrics.jsonl and model.pt in the run folder."""
    from model_zoo.config import load_zoo_config, recipe_hash
    from model_zoo.train import train

    extra = [f"train.device={device}"] if device else []
    cfg = load_zoo_config(config_spec, [*overrides, *extra])
    out = out or Path("runs") / cfg.name
    shards = shards or Path(cfg.data.shards)
    click.echo(f"training {cfg.name} ({cfg.model.name}, recipe {recipe_hash(cfg)}) on {shards} -> {out}")
    result = train(cfg, out=out, shards=shards, resume=resume, progress=not quiet)
    last = result.metrics[-1] if result.metrics else {}
    losses = ", ".join(f"{k} {v:.4f}" for k, v in last.items() if k.startswith("loss") and isinstance(v, float))
    click.echo(f"{result.step} iterations in {result.seconds:.1f} s; last: {losses or 'n/a'}")
    click.echo(f"weights: {result.weights}")


@zoo.command("predict")
@click.option("--weights", required=True, type=click.Path(exists=True, path_type=Path),
              help="A checkpoint (model.pt, checkpoints/step_*.pt) or a run folder.")  # fmt: skip
@click.option("--shards", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Shard folder with the views to predict.")  # fmt: skip
@click.option("--out", required=True, type=click.Path(path_type=Path), help="Submission folder or .zip to write.")
@click.option("--camera", type=click.Choice(CAMERAS), default=None,
              help="Needed when the shards hold both cameras.")  # fmt: skip
@click.option("--scenes", default=None, help="Scene ids, e.g. 100-129 (default: every scene in the shards).")
@click.option("--collision-filter/--no-collision-filter", "collision_filter", default=None,
              help="DGCAN-CD: drop grasps colliding with the observed depth (default: the recipe's).")  # fmt: skip
@click.option("--root", type=click.Path(exists=True, file_okay=False, path_type=Path), default=None,
              help="GraspNet tree to validate against (intrinsics, view lists).")  # fmt: skip
@click.option("--device", default="auto", show_default=True)
@click.option("--max-per-view", type=int, default=None, help="Keep the best N grasps per view.")
@click.option("--overwrite", is_flag=True, help="Replace an existing --out.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def predict_command(weights: Path, shards: Path, out: Path, camera: str | None, scenes: str | None,
                    collision_filter: bool | None, root: Path | None, device: str, max_per_view: int | None,
                    overwrite: bool, quiet: bool) -> None:  # fmt: skip
    """Predict the views of SHARDS and write a validated planar-v1 submission."""
    from graspnet_planar.ranges import parse_id_ranges
    from model_zoo.predict import predict_shards

    ids = parse_id_ranges(scenes, what="--scenes") if scenes is not None else None
    result = predict_shards(weights, shards, out, camera=camera, scenes=ids, collision_filter=collision_filter,
                            root=root, device=device, max_per_view=max_per_view, overwrite=overwrite,
                            progress=not quiet)  # fmt: skip
    click.echo(
        f"wrote {result.path}: {result.views} views, {result.grasps} grasps ({result.camera}, scenes "
        f"{','.join(map(str, result.scenes))}); validated OK; {1000 * result.seconds_per_view:.0f} ms/view forward"
    )
    if result.collisions:
        click.echo(f"collision filter removed {result.collisions} grasps")
    if result.dropped:
        click.echo(
            "dropped rows the benchmark would reject: " + ", ".join(f"{k} {v}" for k, v in result.dropped.items())
        )
