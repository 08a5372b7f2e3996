"""Scoring a submission: validate it, score every scene through the executor seam, build the report.

Per scene (one job): the scene's ground truth is loaded once (:class:`SceneGroundTruth`), then each
scored view's rows are read, converted to camera-frame 6-DoF grasps (:func:`to_grasps6d`) and
scored (:func:`evaluate_view`). The planar track scores only the views with camera tilt under the
protocol's limit. Nothing is scored before the whole submission validates.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, as_completed
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from benchmark.protocol import Protocol
from benchmark.report import build_report
from benchmark.submission import FORMATS, Submission, to_grasps6d, validate
from graspnet_planar.cache import ArrayCache, default_cache
from graspnet_planar.errors import SubmissionError
from graspnet_planar.geometry.views import camera_tilt_deg
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.sources.graspnet import GraspNetDataset

__all__ = ["process_gt_cache", "score_scene", "score_submission", "scored_views"]


def scored_views(dataset: GraspNetDataset, scene: int, camera: str, protocol: Protocol) -> list[int]:
    """The views of a scene the protocol scores (all, or those with camera tilt under its limit)."""
    views = dataset.view_ids(scene, camera)
    if protocol.max_view_tilt_deg is None:
        return views
    tilt = camera_tilt_deg(dataset.camera_to_table(scene, camera))
    return [v for v in views if tilt[v] < protocol.max_view_tilt_deg]


def scene_view_grasps(
    dataset: GraspNetDataset, submission: Submission, scene: int, camera: str, protocol: Protocol
) -> Iterator[tuple[int, npt.NDArray[Any], Grasps6D]]:
    """``(view, rows, grasps)`` for each scored view of a scene: the rows as stored and the camera-frame
    6-DoF grasps the evaluator scores (the one place a submission's rows become grasps to score)."""
    fmt = submission.format
    if fmt is None:  # validation refuses such a submission before scoring starts
        raise SubmissionError(f"{submission.path}: submission.json names no known format")
    intrinsics = dataset.intrinsics(scene, camera)
    for view in scored_views(dataset, scene, camera, protocol):
        rows = submission.load_view(scene, camera, view)
        depth = dataset.depth(scene, camera, view) if FORMATS[fmt].needs_depth_image else None
        grasps = to_grasps6d(
            rows, fmt, camera_intrinsics=intrinsics, depth_image=depth, grasp_depth=protocol.grasp_depth
        )
        yield view, rows, grasps


CacheChoice = ArrayCache | None | Literal["default"]


def _cache(cache: CacheChoice) -> ArrayCache | None:
    return default_cache() if cache == "default" else cache


_PROCESS_GT_CACHE: list[Any] = []  # this process's GroundTruthCache (made on first use)


def process_gt_cache(max_mb: int) -> Any:
    """This process's :class:`~benchmark.evaluate.GroundTruthCache`, bounded to ``max_mb`` MiB.

    Workers (a process pool's, Dask's, a server's scoring process) keep it between jobs, so a
    scene's ground truth is loaded once per process while its files are unchanged.
    """
    from benchmark.evaluate import GroundTruthCache

    if not _PROCESS_GT_CACHE:
        _PROCESS_GT_CACHE.append(GroundTruthCache(max_mb * 2**20))
    cache = _PROCESS_GT_CACHE[0]
    cache.max_bytes = max_mb * 2**20
    return cache


def score_scene(
    root: str, pred: str, scene: int, camera: str, protocol: Protocol, cache: CacheChoice = "default",
    gt_cache_mb: int = 0,
) -> dict[int, npt.NDArray[np.float64]]:  # fmt: skip
    """P@k arrays ``{view: (top_k, n_mu)}`` of one scene (runs in a worker).

    ``cache``: where parsed SDFs are kept (:mod:`graspnet_planar.cache`); ``"default"`` =
    :func:`~graspnet_planar.cache.default_cache`, ``None`` = parse the text files.
    ``gt_cache_mb``: keep scenes' ground truth in this process between calls, up to this many MiB
    (:func:`process_gt_cache`); 0 loads it on every call.
    """
    from benchmark.evaluate import SceneGroundTruth, evaluate_view

    dataset = GraspNetDataset(Path(root), cache=_cache(cache))
    if gt_cache_mb > 0:
        gt = process_gt_cache(gt_cache_mb).get(dataset, scene, camera, protocol)
    else:
        gt = SceneGroundTruth.load(dataset, scene, camera, protocol)
    with Submission.open(pred) as submission:
        return {
            view: evaluate_view(grasps, gt, view, protocol, stored_dtype=rows.dtype).precision
            for view, rows, grasps in scene_view_grasps(dataset, submission, scene, camera, protocol)
        }


def score_submission(
    root: str | os.PathLike[str],
    pred: str | os.PathLike[str],
    *,
    camera: str,
    scenes: Sequence[int],
    split: str,
    protocol: Protocol,
    executor: Executor,
    on_scene: Callable[[int], None] | None = None,
    cache: CacheChoice = "default",
    gt_cache_mb: int = 0,
) -> dict[str, Any]:
    """Validate, score every scene, and return the report JSON.

    ``cache``: as :func:`score_scene` (resolved here, so workers use the caller's folder);
    ``gt_cache_mb``: as :func:`score_scene` (each worker process keeps its own).

    Raises
    ------
    SubmissionError
        The submission does not validate; ``.problems`` holds every problem (file, row, message).
    """
    dataset = GraspNetDataset(Path(root))
    with Submission.open(pred) as submission:
        views = {s: scored_views(dataset, s, camera, protocol) for s in scenes}
        problems = validate(submission, dataset=dataset, scenes=list(scenes), camera=camera, views=views,
                            protocol=protocol)  # fmt: skip
        if problems:
            error = SubmissionError(f"{pred}: {len(problems)} problems; nothing was scored")
            error.problems = list(problems)  # type: ignore[attr-defined]
            raise error
        meta = {"sha256": submission.sha256, **{k: v for k, v in submission.meta.items() if k != "schema"}}
        warnings = [str(w) for w in problems.warnings]
    resolved = _cache(cache)
    futures = {executor.submit(score_scene, str(root), str(pred), s, camera, protocol, resolved, gt_cache_mb): s
               for s in scenes}  # fmt: skip
    precision = {}
    for fut in as_completed(futures):
        precision[futures[fut]] = fut.result()
        if on_scene:
            on_scene(futures[fut])
    return build_report(
        protocol=protocol, precision=precision, camera=camera, split=split, submission=meta, warnings=warnings
    )
