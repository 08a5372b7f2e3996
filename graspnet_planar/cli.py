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
@click.option("--grasps", "n_grasps", default=2000, show_default=True, help="Candidate grasps to score.")
@click.option("--seed", default=0, show_default=True, help="Random seed (same seed, same result).")
def demo(n_grasps: int, seed: int) -> None:
    """Build a small synthetic scene in memory, score candidate grasps, print what happened."""
    from graspnet_planar.demo import run_demo

    for line in run_demo(n_grasps=n_grasps, seed=seed):
        click.echo(line)


if __name__ == "__main__":
    main()
