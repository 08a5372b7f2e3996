"""``graspnet-planar demo``: the main job as far as it exists, end to end on built-in data.

Today: ``synth`` writes a small GraspNet-layout dataset to disk (procedural objects on a table,
rendered RGB-D views, dense 6-DoF labels); the reader loads one view back (images, poses, the
view's positive labels as graspnetAPI's ``loadGrasp`` would return them); candidate top-down
grasps are scored with the collision engine (exact mesh backend) and the force-closure engine
(mesh ray casts, checked against the dataset's SDFs with dex-net's march); then the label
pipeline builds GraspNet-Planar shards from the dataset (``build``), summarises them as the
paper's Table I (``inspect``), checks them (``verify``) and draws a view (``show``).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from graspnet_planar.conversions import planar_from_grasps6d, top_down_rotation
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.scoring.contacts import label_score
from graspnet_planar.sources.graspnet import GraspNetDataset, ObjectModel

__all__ = ["DEMO_SYNTH", "run_demo"]


def _demo_config():  # type: ignore[no-untyped-def]
    from graspnet_planar.synth.generate import SynthConfig

    return SynthConfig(scenes=(0, 100), views=4, objects_per_scene=4, num_objects=5, label_density="tiny", seed=0,
                       cameras=("realsense",))  # fmt: skip


DEMO_SYNTH = "scenes 0 (train) and 100 (test_seen), 4 RealSense views each, 5 procedural objects, tiny labels"


def _candidate_grasps(models: list[ObjectModel], poses: np.ndarray, n: int, rng: np.random.Generator) -> Grasps6D:
    """Top-down grasps (approach = camera +z) with fingertips inside each object's footprint."""
    per_object = np.array_split(np.arange(n), len(models))
    batches = []
    for model, pose, idx in zip(models, poses, per_object, strict=True):
        world = model.vertices @ pose[:3, :3].T + pose[:3, 3]
        lo, hi = world.min(axis=0), world.max(axis=0)
        k = len(idx)
        depth = rng.choice([0.01, 0.02, 0.03, 0.04], k)
        fingertip = np.column_stack([
            rng.uniform(lo[0], hi[0], k), rng.uniform(lo[1], hi[1], k), lo[2] + rng.uniform(0.005, 0.05, k),
        ])  # fmt: skip
        batches.append(
            Grasps6D(
                rotation=top_down_rotation(rng.uniform(-np.pi / 2, np.pi / 2, k)),
                translation=fingertip - depth[:, None] * np.array([0.0, 0.0, 1.0]),
                width=rng.uniform(0.02, 0.1, k),
                depth=depth,
                object_id=np.full(k, model.object_id),
                source_index=idx,
            )
        )
    return Grasps6D.concatenate(batches)


def run_demo(out: str | Path = "demo-output", n_grasps: int = 2000, seed: int = 0) -> Iterator[str]:
    """Run the demo; yields the lines to print."""
    import dataclasses
    import json
    import shutil

    from graspnet_planar.scoring.collision import MeshCollisionChecker
    from graspnet_planar.scoring.force_closure import ForceClosure, MeshContactFinder
    from graspnet_planar.scoring.scene import CollisionScene, PosedMesh, Table
    from graspnet_planar.scoring.sdf import SdfContactFinder
    from graspnet_planar.synth.generate import generate_dataset

    root = Path(out) / "graspnet"
    yield f"GraspNet-Planar demo — dataset: {root}"
    config = _demo_config()
    stamp = root / ".demo-synth-config.json"
    wanted = json.dumps(dataclasses.asdict(config), sort_keys=True, default=str)
    if stamp.exists() and stamp.read_text() == wanted:
        yield "  synth: dataset already on disk (delete the folder to regenerate)"
    else:
        if root.exists():
            shutil.rmtree(root)
        shutil.rmtree(Path(out) / "shards", ignore_errors=True)
        t0 = time.perf_counter()
        yield f"  synth: writing a GraspNet-layout dataset ({DEMO_SYNTH}) ..."
        summary = generate_dataset(root, config, jobs=2)
        stamp.write_text(wanted)
        yield (
            f"  synth: {summary['objects']} objects, {summary['label_points']} label points, "
            f"{summary['positive_slots']:,} force-closure label slots, {summary['views']} views "
            f"in {time.perf_counter() - t0:.1f} s"
        )

    ds = GraspNetDataset(root)
    scene, camera, view = 0, "realsense", 0
    camera_k = ds.intrinsics(scene, camera)
    ann = ds.annotation(scene, camera, view)
    rgb, depth = ds.rgb(scene, camera, view), ds.depth(scene, camera, view)
    models = [ds.model(int(i)) for i in ann.object_ids]
    labels = [len(g) for g in ds.view_grasps(scene, camera, view)]
    valid = depth > 0
    yield ""
    yield (
        f"  read scene {scene}, {camera} view {view}: RGB {rgb.shape[1]}x{rgb.shape[0]}, depth "
        f"{depth[valid].min() / 1000:.3f}–{depth[valid].max() / 1000:.3f} m ({100 * (~valid).mean():.1f} % holes), "
        f"{len(ann.object_ids)} objects"
    )
    yield f"  positive 6-DoF labels in this view (graspnetAPI loadGrasp, μ ≤ 0.4, collision-free): {sum(labels):,}"

    scene_geom = CollisionScene(
        [PosedMesh(m.vertices, m.faces, p, m.object_id) for m, p in zip(models, ann.poses, strict=True)],
        Table(ds.table_pose(scene, camera, view)),
    )
    grasps = _candidate_grasps(models, ann.poses, n_grasps, np.random.default_rng(seed))
    checker = MeshCollisionChecker(scene_geom)
    t0 = time.perf_counter()
    collision = checker.check(grasps)
    t_collision = time.perf_counter() - t0
    mu_mesh = np.full(len(grasps), -1.0)
    mu_sdf = np.full(len(grasps), -1.0)
    t_fc = 0.0
    for model, pose in zip(models, ann.poses, strict=True):
        sel = np.flatnonzero(grasps.object_id == model.object_id)
        fc = ForceClosure(MeshContactFinder(model.vertices, model.faces))
        t0 = time.perf_counter()
        mu_mesh[sel] = fc.evaluate(grasps[sel], pose).score
        t_fc += time.perf_counter() - t0
        mu_sdf[sel] = ForceClosure(SdfContactFinder(ds.model_sdf(model.object_id))).evaluate(grasps[sel], pose).score

    yield ""
    yield f"  scored {len(grasps)} candidate top-down grasps (fingertips inside each object's footprint):"
    yield (
        f"  {'object':>8} {'labels':>7} {'grasps':>7} {'collide':>8} {'empty':>6} {'force closure':>14} {'μ = 0.2':>8}"
    )
    for model, n_labels in zip(models, labels, strict=True):
        m = grasps.object_id == model.object_id
        fc = m & collision.ok & (mu_mesh > 0)
        yield (
            f"  {model.object_id:>8} {n_labels:>7} {m.sum():>7} {(m & collision.collision).sum():>8} "
            f"{(m & collision.empty & ~collision.collision).sum():>6} {fc.sum():>14} {(fc & (mu_mesh == 0.2)).sum():>8}"
        )
    yield (
        f"  collision (exact mesh backend): {len(grasps) / t_collision:,.0f} grasps/s; "
        f"force closure (mesh rays): {len(grasps) / max(t_fc, 1e-9):,.0f} grasps/s"
    )
    agree = np.mean(mu_mesh == mu_sdf)
    yield f"  force closure, mesh rays vs the dataset's SDF (dex-net march): same μ grid for {agree:.1%}"

    good = collision.ok & (mu_mesh > 0)
    best = grasps[good].replace(friction_coefficient=mu_mesh[good], score=label_score(mu_mesh[good]))
    planar = planar_from_grasps6d(best, camera_k)
    order = np.argsort(-planar.score, kind="stable")[:5]
    yield ""
    yield f"  {int(good.sum())} collision-free grasps in force closure; the best as 6-D rectangles (u, v, d, w, h, θ):"
    yield f"  {'u px':>8} {'v px':>8} {'d m':>7} {'w px':>7} {'h px':>6} {'θ deg':>7} {'μ':>5} {'object':>7}"
    for i in order:
        yield (
            f"  {planar.u[i]:8.1f} {planar.v[i]:8.1f} {planar.d[i]:7.3f} {planar.w[i]:7.1f} {planar.h[i]:6.1f} "
            f"{np.degrees(planar.theta[i]):7.1f} {planar.friction_coefficient[i]:5.1f} {planar.object_id[i]:>7}"
        )


def run_pipeline_demo(out: str | Path = "demo-output") -> Iterator[str]:
    """build → inspect → verify → show on the demo dataset; yields the lines to print."""
    from PIL import Image

    from graspnet_planar.build import plan_shards, run_build, summarize_shards
    from graspnet_planar.config import config_hash, load_config
    from graspnet_planar.executors import make_executor
    from graspnet_planar.shards import ShardReader, shard_name, verify_shards
    from graspnet_planar.visualize import draw_planar_grasps

    root = Path(out) / "graspnet"
    shard_dir = Path(out) / "shards"
    config = load_config()
    plans = plan_shards(root, "realsense", [0, 100], config)
    t0 = time.perf_counter()
    with make_executor("local", jobs=2) as pool:
        result = run_build(root, shard_dir, plans, config, pool)
    views = sum(len(p.views) for p in plans)
    yield ""
    yield (
        f"  build: {len(result.built)} shards built, {len(result.skipped)} already complete, "
        f"{len(result.failed)} failed "
        f"({views} views with camera tilt < {config.views.max_tilt_deg:g}°, config {config_hash(config)}) "
        f"in {time.perf_counter() - t0:.1f} s -> {shard_dir}"
    )
    for plan, message in result.failed:
        yield f"  build failed: scene {plan.scene}: {message}"
    if result.failed:
        return
    yield "  inspect (the GraspNet-Planar row of the DGCAN paper's Table I, on the demo data):"
    yield f"    {'split':<13} {'images':>7} {'objects/image':>14} {'grasps/image':>13} {'total grasps':>13}"
    for row in summarize_shards(shard_dir):
        yield (
            f"    {row['split']:<13} {row['images']:>7} {row['objects_per_image']:>14.1f} "
            f"{row['grasps_per_image']:>13.1f} {row['total_grasps']:>13,}"
        )
    problems = verify_shards(shard_dir)
    yield f"  verify: {'OK' if not problems else f'{len(problems)} problems: ' + '; '.join(problems[:3])}"
    with ShardReader(shard_dir / shard_name(0, "realsense")) as reader:
        view = reader.read_view(reader.view_ids()[0])
    picture = Path(out) / "scene_0000_realsense_view.png"
    Image.fromarray(draw_planar_grasps(view.rgb(), view.grasps, max_grasps=150)).save(picture)
    best = view.grasps[int(view.grasps.score.argmax())] if len(view.grasps) else None
    yield f"  show: {picture} (scene 0 view {view.view}: {len(view.grasps)} rectangles, blue = score 0 → red = 1)"
    if best is not None:
        yield (
            f"  best label: u {best.u[0]:.1f} v {best.v[0]:.1f} px, d {best.d[0]:.3f} m, w {best.w[0]:.1f} px, "
            f"h {best.h[0]:.1f} px, θ {np.degrees(best.theta[0]):.1f}°, μ {best.friction_coefficient[0]:.1f}, "
            f"object {best.object_id[0]}"
        )
