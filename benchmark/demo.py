"""The benchmark's stage of ``graspnet-planar demo`` (registered as a ``graspnet_planar.demo``
entry point): score the demo's labels as predictions, plus a shuffled-score baseline, and render
the leaderboard."""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["run_demo_stage"]


def run_demo_stage(out: str | Path) -> Iterator[str]:
    """Yields the lines to print. Expects ``out/graspnet`` (synth) and ``out/shards`` (build)."""
    from benchmark.label_submission import write_label_submission
    from benchmark.protocol import GRASPNET_PLANAR_V1
    from benchmark.report import leaderboard, table_ii, write_report
    from benchmark.score import score_submission
    from graspnet_planar.executors import make_executor

    out = Path(out)
    root, shards = out / "graspnet", out / "shards"
    scenes = [100]  # the demo's test_seen scene
    reports = []
    entries: list[tuple[str, dict[str, Any], str]] = [
        ("labels", {}, "GraspNet-Planar labels (upper bound)"),
        ("shuffled", {"shuffle_scores_seed": 0}, "labels, random scores"),
    ]
    yield ""
    t0 = time.perf_counter()
    for name, options, method in entries:
        pred = out / "predictions" / name
        shutil.rmtree(pred, ignore_errors=True)
        write_label_submission(shards, pred, camera="realsense", scenes=scenes, method=method, **options)
        with make_executor("local", jobs=1) as pool:
            report = score_submission(root, pred, camera="realsense", scenes=scenes, split="custom",
                                      protocol=GRASPNET_PLANAR_V1, executor=pool)  # fmt: skip
        path = out / f"report_{name}.json"
        write_report(path, report)
        reports.append(report)
    yield (
        f"  bench score: 2 submissions (planar-v1) scored with {GRASPNET_PLANAR_V1.name} on scene 100 "
        f"in {time.perf_counter() - t0:.1f} s; reports in {out}/report_*.json"
    )
    yield "  " + table_ii(reports).replace("\n", "\n  ")
    board = out / "leaderboard.md"
    board.write_text(leaderboard(reports, "md"))
    yield f"  leaderboard ({board}):"
    for line in leaderboard(reports, "md").splitlines():
        yield "    " + line
