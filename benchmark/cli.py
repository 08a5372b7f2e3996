"""The ``bench`` command group of ``graspnet-planar`` (wired into the main CLI by ``graspnet_planar.cli``).

Library code logs; only this module prints.
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import click

from benchmark.protocol import PROTOCOLS
from graspnet_planar.errors import GraspnetPlanarError
from graspnet_planar.sources.graspnet import CAMERAS

__all__ = ["bench", "validate_command"]

bench = click.Group(
    "bench",
    help="The GraspNet AP benchmark: validate and score prediction submissions (docs/submissions.md).",
)

_SPLITS = ("test_seen", "test_similar", "test_novel", "test", "custom")


@click.command("validate")
@click.argument("pred", type=click.Path(exists=True, path_type=Path))
@click.option(
    "--root",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="GraspNet-1Billion tree: view ids, camK intrinsics and depth images (graspnetapi-rect widths). "
    "Without it: views 0-255 and the preset intrinsics.",
)
@click.option("--camera", type=click.Choice(CAMERAS), required=True)
@click.option(
    "--split",
    type=click.Choice(_SPLITS),
    default=None,
    help="Scenes to require: test = 100-189 (default), or custom with --scenes.",
)
@click.option("--scenes", default=None, help="Scene ids for --split custom, e.g. 100-129 or 100,105,160-189.")
@click.option(
    "--protocol",
    "protocol_name",
    type=click.Choice(sorted(PROTOCOLS)),
    default=None,
    help="Require only the views this protocol scores (graspnet-planar-v1: camera tilt < 15°; needs --root). "
    "Default: every view.",
)
def validate_command(
    pred: Path, root: Path | None, camera: str, split: str | None, scenes: str | None, protocol_name: str | None
) -> None:
    """Check a submission folder or zip PRED and print every problem at once (exit 1 if any)."""
    from benchmark.submission import Submission, validate
    from graspnet_planar.ranges import parse_id_ranges
    from graspnet_planar.sources.graspnet import GraspNetDataset, scene_ids

    split = split or ("custom" if scenes is not None else "test")
    if split == "custom" and scenes is None:
        raise click.UsageError("--split custom needs --scenes")
    if split != "custom" and scenes is not None:
        raise click.UsageError(f"--scenes goes with --split custom (split {split} fixes its scenes)")
    try:
        ids = parse_id_ranges(scenes, what="--scenes") if scenes is not None else scene_ids(split)
        dataset = GraspNetDataset(root) if root is not None else None
        protocol = PROTOCOLS[protocol_name] if protocol_name else None
        with Submission.open(pred) as submission:
            report = validate(submission, dataset=dataset, scenes=ids, camera=camera, protocol=protocol)
            digest = submission.sha256 if not report else None
            fmt = submission.format
    except GraspnetPlanarError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    for warning in report.warnings:
        click.echo(str(warning))
    if report:
        for problem in report:
            click.echo(str(problem))
        files = len({p.file for p in report})
        click.echo(f"FAILED: {len(report)} problem{'s' * (len(report) != 1)} in {files} file{'s' * (files != 1)} "
                   f"of {pred}")  # fmt: skip
        sys.exit(1)
    warned = f", {len(report.warnings)} warnings (scored as graspnetAPI scores them)" if report.warnings else ""
    click.echo(f"OK: {report.views} views, {report.grasps} grasps{warned}")
    click.echo(f"format {fmt}, camera {camera}, sha256 {digest}")


bench.add_command(validate_command)


@click.command("score")
@click.option("--root", type=click.Path(exists=True, file_okay=False, path_type=Path), required=True,
              help="GraspNet-1Billion tree with the ground truth (real or synthetic).")  # fmt: skip
@click.option("--camera", type=click.Choice(CAMERAS), required=True)
@click.option(
    "--split", type=click.Choice(_SPLITS), default=None, help="test_seen | test_similar | test_novel | test | custom"
)
@click.option("--scenes", default=None, help="Scene ids with --split custom, e.g. 100-102.")
@click.option("--pred", type=click.Path(exists=True, path_type=Path), required=True, multiple=True,
              help="Submission folder or .zip; repeat to score several in one run (each scene's ground "
                   "truth is then loaded once).")  # fmt: skip
@click.option("--protocol", "protocol_name", type=click.Choice(sorted(PROTOCOLS)), default="graspnet-planar-v1",
              show_default=True)  # fmt: skip
@click.option("--json", "json_paths", type=click.Path(dir_okay=False, path_type=Path), multiple=True,
              help="Write the report JSON here (once per --pred, in the same order).")  # fmt: skip
@click.option("--jobs", "-j", default=1, show_default=True, help="Scenes scored in parallel.")
@click.option("--executor", type=click.Choice(["local", "dask"]), default="local", show_default=True)
@click.option("--scheduler", default=None, help="Dask scheduler address (default: a LocalCluster on 127.0.0.1).")
@click.option("--explain", "explain_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write a Foxglove file: each scored view with the grasps coloured by verdict.")  # fmt: skip
@click.option("--cache-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Keep parsed SDF grids here between runs (default: $GRASPNET_PLANAR_CACHE_DIR or "
                   "~/.cache/graspnet-planar).")  # fmt: skip
@click.option("--no-cache", is_flag=True, help="Parse the text SDF files every time; write no cache.")
@click.option("--gt-cache-mb", type=click.IntRange(min=0), default=None,
              help="Memory bound of the scenes' ground truth kept between submissions, MiB "
                   "(default 2048; 0: load it for each submission).")  # fmt: skip
@click.option("--explain-shards", type=click.Path(exists=True, file_okay=False, path_type=Path), default=None,
              help="Shard folder whose labels --explain draws beside the submission.")  # fmt: skip
def score_command(root: Path, camera: str, split: str | None, scenes: str | None, pred: tuple[Path, ...],
                  protocol_name: str, json_paths: tuple[Path, ...], jobs: int, executor: str, scheduler: str | None,
                  explain_path: Path | None, cache_dir: Path | None, no_cache: bool, gt_cache_mb: int | None,
                  explain_shards: Path | None) -> None:  # fmt: skip
    """Validate and score a submission with the GraspNet AP protocol; print Table II, write the report."""
    from tqdm import tqdm

    from benchmark.evaluate import DEFAULT_GT_CACHE_MB
    from benchmark.report import table_ii, write_report
    from benchmark.score import score_submission
    from graspnet_planar.cache import ArrayCache, default_cache
    from graspnet_planar.errors import SubmissionError
    from graspnet_planar.executors import InlineExecutor, make_executor
    from graspnet_planar.ranges import parse_id_ranges
    from graspnet_planar.sources.graspnet import scene_ids

    split = split or ("custom" if scenes is not None else "test")
    if split == "custom" and scenes is None:
        raise click.UsageError("--split custom needs --scenes")
    ids = parse_id_ranges(scenes, what="--scenes") if scenes is not None and split == "custom" else scene_ids(split)
    protocol = PROTOCOLS[protocol_name]
    if no_cache and cache_dir is not None:
        raise click.UsageError("--cache-dir and --no-cache exclude each other")
    if json_paths and len(json_paths) != len(pred):
        raise click.UsageError(f"give --json once per --pred ({len(pred)} submissions, {len(json_paths)} --json)")
    if explain_path is not None and len(pred) != 1:
        raise click.UsageError("--explain takes one --pred")
    cache = None if no_cache else ArrayCache(cache_dir) if cache_dir is not None else default_cache()
    gt_mb = DEFAULT_GT_CACHE_MB if gt_cache_mb is None else gt_cache_mb
    failed = 0
    # one job at a time on this machine: in this process (no pool to start; the ground truth stays here)
    pool_context = (contextlib.nullcontext(InlineExecutor()) if executor == "local" and jobs == 1
                    else make_executor(executor, jobs=jobs, scheduler=scheduler))  # fmt: skip
    with pool_context as pool:
        for i, one in enumerate(pred):
            json_path = json_paths[i] if json_paths else None
            try:
                with tqdm(total=len(ids), desc="scenes", unit="scene") as bar:
                    report = score_submission(root, one, camera=camera, scenes=ids, split=split, protocol=protocol,
                                              executor=pool, on_scene=lambda _: bar.update(), cache=cache,
                                              gt_cache_mb=gt_mb)  # fmt: skip
            except SubmissionError as exc:
                for problem in getattr(exc, "problems", []):
                    click.echo(str(problem), err=True)
                click.echo(f"error: {exc}", err=True)
                failed += 1
                continue
            if json_path is not None:
                write_report(json_path, report)
            click.echo(table_ii([report]))
            res = report["results"]
            click.echo(
                f"AP {100 * res['AP']:.2f}  AP0.8 {100 * res.get('AP0.8', 0):.2f}  "
                f"AP0.4 {100 * res.get('AP0.4', 0):.2f}  ({res['views']} views, protocol {protocol.name})"
                + (f"; report: {json_path}" if json_path else "")
                + (f"  [{one}]" if len(pred) > 1 else "")
            )
    if failed:
        sys.exit(1)
    if explain_path is not None:
        from benchmark.explain import write_explanation

        with tqdm(total=res["views"], desc="explain", unit="view") as bar:
            totals = write_explanation(root, pred[0], explain_path, camera=camera, scenes=ids, protocol=protocol,
                                       shards=explain_shards, on_view=bar.update)  # fmt: skip
        verdicts = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in totals.items() if k != "views" and v)
        click.echo(f"explanation: {explain_path} ({totals['views']} views; {verdicts}); open it in Foxglove")


@click.command("leaderboard")
@click.argument("reports", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--format", "fmt", type=click.Choice(["md", "html", "csv", "table"]), default="md", show_default=True,
              help="table = the paper's Table II text layout.")  # fmt: skip
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None, help="Write here, not stdout.")
@click.option(
    "--fail-under",
    "fail_under",
    multiple=True,
    metavar="METRIC=PERCENT",
    help="CI gate, e.g. AP=40 or test_seen:AP0.8=50 (repeatable); exit 1 when any report is below.",
)
def leaderboard_command(reports: tuple[Path, ...], fmt: str, out: Path | None, fail_under: tuple[str, ...]) -> None:
    """Render a leaderboard from report JSON files (for CI), optionally failing under thresholds."""
    from benchmark.report import check_fail_under, leaderboard, load_report, table_ii

    loaded = [load_report(p) for p in reports]
    text = table_ii(loaded) + "\n" if fmt == "table" else leaderboard(loaded, fmt)
    if out is not None:
        out.write_text(text)
        click.echo(f"wrote {out}")
    else:
        click.echo(text, nl=False)
    failures = check_fail_under(loaded, fail_under)
    for failure in failures:
        click.echo(f"fail-under: {failure}", err=True)
    if failures:
        sys.exit(1)


bench.add_command(score_command)
bench.add_command(leaderboard_command)
