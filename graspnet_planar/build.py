"""``graspnet-planar build``: GraspNet tree → GraspNet-Planar shards, one per scene and camera.

The driver plans the shards (which views of which scene pass the view rule), skips shards already
complete for the same config hash (resume), runs the rest through the executor seam, and writes
``manifest.json`` last — only when every shard is complete, so a manifest always describes a
whole build. A scene that fails is reported with its cause; every finished shard stays valid, and
rerunning finishes the rest.
"""

from __future__ import annotations

import json
import logging
import os
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from graspnet_planar.config import PipelineConfig, config_hash
from graspnet_planar.errors import GraspnetPlanarError, SourceDataError
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.pipeline import SceneGeometry, ViewPoses, build_view_labels, select_views, source_grasps
from graspnet_planar.protocol import get_protocol
from graspnet_planar.scoring.evaluator import EvaluatorScene
from graspnet_planar.sources.graspnet import GraspNetDataset

__all__ = [
    "BuildResult",
    "ShardPlan",
    "build_shard",
    "evaluator_poses",
    "plan_shards",
    "run_build",
    "scene_models",
    "summarize_shards",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ShardPlan:
    """One shard to build: a scene, a camera and the views that pass the view rule."""

    scene: int
    camera: str
    views: tuple[int, ...]


@dataclass
class BuildResult:
    """What a build did."""

    built: list = field(default_factory=list)  # ShardSummary
    skipped: list = field(default_factory=list)  # ShardSummary (complete, same config hash)
    failed: list[tuple[ShardPlan, str]] = field(default_factory=list)
    manifest: Path | None = None


def plan_shards(
    root: str | os.PathLike[str], camera: str, scenes: Sequence[int], config: PipelineConfig
) -> list[ShardPlan]:
    """The shards of a build, with each scene's selected views (reads only the camera poses)."""
    ds = GraspNetDataset(Path(root))
    plans = []
    for scene in scenes:
        views = select_views(ds.camera_to_table(scene, camera), config.views.max_tilt_deg)
        plans.append(ShardPlan(scene, camera, tuple(int(v) for v in views)))
    return plans


def scene_models(
    ds: GraspNetDataset,
    object_ids: Sequence[int],
    object_to_table: npt.NDArray[np.float64],
    config: PipelineConfig,
) -> SceneGeometry | EvaluatorScene:
    """The models that judge a scene's labels: the evaluator's (``rescore.model = "benchmark"``:
    ``nontextured.ply`` points and ``textured.sdf``, as the benchmark loads them) or the exact
    meshes (``"exact"``: ``textured.obj``)."""
    if config.rescore.model == "benchmark":
        return EvaluatorScene.build(
            object_ids, [ds.model(int(i)).points for i in object_ids], [ds.model_sdf(int(i)) for i in object_ids],
            get_protocol(config.rescore.protocol),
        )  # fmt: skip
    models = [ds.model(int(i)) for i in object_ids]
    return SceneGeometry(
        list(object_ids), [(m.vertices, m.faces) for m in models], object_to_table,
        approach_sweep=config.rescore.approach_sweep,
    )  # fmt: skip


def evaluator_poses(
    object_poses: npt.NDArray[np.float64],
    align: npt.NDArray[np.float64],
    camera_poses: npt.NDArray[np.float64],
    num_objects: int,
    scene: int,
    view: int,
) -> ViewPoses:
    """A view's poses as the benchmark reads them (``SceneGroundTruth.load``): the view XML's first
    ``num_objects`` poses, paired by position, and ``np.linalg.inv(np.matmul(align, camera_poses[view]))``."""
    if len(object_poses) < num_objects:
        raise SourceDataError(f"scene {scene} view {view}: the XML lists {len(object_poses)} objects, "
                              f"annotation 0 lists {num_objects}")  # fmt: skip
    if view >= len(camera_poses):
        raise SourceDataError(f"scene {scene}: view {view} has no camera pose ({len(camera_poses)} poses)")
    return ViewPoses(np.asarray(object_poses[:num_objects]), np.linalg.inv(np.matmul(align, camera_poses[view])))


def build_shard(root: str, out: str, plan: ShardPlan, config: PipelineConfig):  # type: ignore[no-untyped-def]
    """Build one shard (runs in a worker). Returns its ``ShardSummary``.

    All of a scene's source labels are selected once (they do not depend on the view), one object
    at a time, so at most one object's dense label grid is in memory.
    """
    from graspnet_planar.shards import ShardView, ShardWriter, shard_name

    ds = GraspNetDataset(Path(root))
    scene, camera = plan.scene, plan.camera
    cam_to_table = ds.camera_to_table(scene, camera)
    intrinsics = ds.intrinsics(scene, camera)
    first = plan.views[0] if plan.views else 0
    ann = ds.annotation(scene, camera, first)
    object_to_table = cam_to_table[first][None] @ ann.poses
    candidates = []
    for i, (object_id, mask) in enumerate(zip(ann.object_ids.tolist(), ds.collision_labels(scene), strict=False)):
        labels = ds.grasp_labels(object_id)
        try:
            candidates.append(source_grasps(labels, mask, object_to_table[i], object_id, config.grasps))
        except ValueError as exc:
            raise SourceDataError(f"scene {scene}: {exc}") from exc
        del labels
    if len(candidates) != len(ann.object_ids):
        raise SourceDataError(
            f"scene {scene}: collision_labels.npz has {len(candidates)} arrays for {len(ann.object_ids)} objects"
        )
    pool = Grasps6D.concatenate(candidates)
    # the benchmark takes the object list from annotation 0 and pairs each view's poses by position
    judged_ids = ds.annotation(scene, camera, 0).object_ids if config.rescore.model == "benchmark" else ann.object_ids
    geometry = scene_models(ds, judged_ids.tolist(), object_to_table, config)
    align, camera_poses = ds.cam0_wrt_table(scene, camera), ds.camera_poses(scene, camera)
    path = Path(out) / shard_name(scene, camera)
    writer = ShardWriter(
        path, scene=scene, camera=camera,
        metadata={"config_hash": config_hash(config), "config": json.dumps(config.to_dict(), sort_keys=True)},
    )  # fmt: skip
    try:
        for view in plan.views:
            depth = ds.depth(scene, camera, view) if config.refine.enabled else None
            view_ann = ds.annotation(scene, camera, view)
            poses = None
            if config.rescore.model == "benchmark":
                poses = evaluator_poses(view_ann.poses, align, camera_poses, len(judged_ids), scene, view)
            planar = build_view_labels(pool, cam_to_table[view], intrinsics, geometry, config, depth, poses=poses)
            writer.write_view(
                ShardView(
                    scene=scene,
                    camera=camera,
                    view=view,
                    rgb_png=ds.image_bytes(scene, camera, view, "rgb"),
                    depth_png=ds.image_bytes(scene, camera, view, "depth"),
                    intrinsics=intrinsics,
                    camera_pose=cam_to_table[view],
                    object_ids=view_ann.object_ids,
                    object_poses=view_ann.poses,
                    grasps=planar,
                )
            )
        return writer.close()
    except BaseException:
        writer.abort()
        raise


def _complete_shard(path: Path, plan: ShardPlan, digest: str):  # type: ignore[no-untyped-def]
    """The summary of an existing shard built with the same config and views, else None."""
    from graspnet_planar.shards import ShardReader, ShardSummary, sha256_file

    if not path.exists():
        return None
    try:
        with ShardReader(path) as reader:
            if reader.metadata.get("config_hash") != digest or tuple(reader.view_ids()) != plan.views:
                return None
            grasps = sum(len(v.grasps) for v in reader)
    except GraspnetPlanarError as exc:
        log.warning("%s: unreadable, rebuilding (%s)", path, exc)
        return None
    return ShardSummary(
        path=path, scene=plan.scene, camera=plan.camera, views=len(plan.views), grasps=grasps,
        sha256=sha256_file(path), bytes=path.stat().st_size, view_ids=plan.views,
    )  # fmt: skip


def run_build(
    root: str | os.PathLike[str],
    out: str | os.PathLike[str],
    plans: Sequence[ShardPlan],
    config: PipelineConfig,
    executor: Executor,
    *,
    on_shard: Callable[[ShardPlan, object | None, str | None], None] | None = None,
    extra: dict | None = None,
) -> BuildResult:
    """Build every planned shard (resuming), then the manifest if all succeeded.

    ``on_shard(plan, summary, error)`` is called in this process as each shard finishes (or is
    skipped, or fails).
    """
    from graspnet_planar.shards import MANIFEST_NAME, shard_name, write_manifest

    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = config_hash(config)
    result = BuildResult()
    stale = out_dir / MANIFEST_NAME
    todo = []
    for plan in plans:
        done = _complete_shard(out_dir / shard_name(plan.scene, plan.camera), plan, digest)
        if done is not None:
            result.skipped.append(done)
            if on_shard:
                on_shard(plan, done, None)
        else:
            todo.append(plan)
    if todo and stale.exists():
        stale.unlink()  # the old manifest no longer describes the folder
    futures = {executor.submit(build_shard, str(root), str(out_dir), plan, config): plan for plan in todo}
    for fut in as_completed(futures):
        plan = futures[fut]
        try:
            summary = fut.result()
        except Exception as exc:  # report every failure with its cause, keep going
            message = f"{type(exc).__name__}: {exc}"
            if not isinstance(exc, GraspnetPlanarError):
                log.debug("scene %d failed:\n%s", plan.scene, "".join(traceback.format_exception(exc)))
            result.failed.append((plan, message))
            if on_shard:
                on_shard(plan, None, message)
            continue
        result.built.append(summary)
        if on_shard:
            on_shard(plan, summary, None)
    if not result.failed:
        shards = sorted(result.built + result.skipped, key=lambda s: (s.scene, s.camera))
        result.manifest = write_manifest(out_dir, config=config.to_dict(), config_hash=digest, shards=shards,
                                         extra=extra)  # fmt: skip
    return result


def summarize_shards(out: str | os.PathLike[str]) -> list[dict[str, object]]:
    """Per split and camera: scenes, images, objects per image, grasps per image, total grasps
    (the GraspNet-Planar row of the DGCAN paper's Table I), from a finished build."""
    from graspnet_planar.shards import ShardReader, read_manifest
    from graspnet_planar.sources.graspnet import SPLITS

    manifest = read_manifest(out)
    rows: dict[tuple[str, str], dict[str, float]] = {}
    order = ["train", "test_seen", "test_similar", "test_novel", "other"]
    for entry in manifest["shards"]:
        scene = int(entry["scene"])
        split = next((s for s in order[:4] if scene in SPLITS[s]), "other")
        row = rows.setdefault((split, entry["camera"]), {"scenes": 0, "images": 0, "objects": 0, "grasps": 0})
        row["scenes"] += 1
        with ShardReader(Path(out) / entry["file"]) as reader:
            for view in reader:
                row["images"] += 1
                row["objects"] += len(view.object_ids)
                row["grasps"] += len(view.grasps)
    table = []
    for (split, camera), r in sorted(rows.items(), key=lambda kv: (order.index(kv[0][0]), kv[0][1])):
        images = max(r["images"], 1)
        table.append({
            "split": split, "camera": camera, "scenes": int(r["scenes"]), "images": int(r["images"]),
            "objects_per_image": r["objects"] / images, "grasps_per_image": r["grasps"] / images,
            "total_grasps": int(r["grasps"]),
        })  # fmt: skip
    return table
