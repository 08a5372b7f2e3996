"""``graspnet-planar demo``: the main job as far as it exists, end to end on built-in data.

Today: a small synthetic scene built in memory (four primitive objects resting on a table, a
RealSense camera above it), a batch of candidate top-down grasps, the collision engine (exact
mesh backend), the force-closure engine (mesh ray casts, checked against the SDF march), and the
surviving grasps as 6-D rectangles.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.conversions import planar_from_grasps6d, top_down_rotation
from graspnet_planar.grasps import Grasps6D

__all__ = ["DemoObject", "demo_scene", "run_demo"]


@dataclass(frozen=True)
class DemoObject:
    """One object of the demo scene: its mesh (object frame), pose (object → camera) and name."""

    name: str
    vertices: npt.NDArray[np.float64]
    faces: npt.NDArray[np.int64]
    pose: npt.NDArray[np.float64]
    object_id: int


def _table_to_camera(height: float) -> npt.NDArray[np.float64]:
    """Table frame (z up) → camera frame (z down onto the table), camera ``height`` m above it."""
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = [0.0, 0.0, height]
    return pose


def demo_scene(camera_height: float = 0.6) -> tuple[list[DemoObject], npt.NDArray[np.float64]]:
    """Four primitives resting on a table, seen from above.

    Returns
    -------
    objects : list of DemoObject
    table_pose : (4, 4) float64
        Table frame → camera frame.
    """
    import trimesh

    table = _table_to_camera(camera_height)
    shapes = [
        ("box 6x4x5 cm", trimesh.creation.box(extents=(0.06, 0.04, 0.05)), (-0.09, -0.05), 0.3),
        ("cylinder r3 h8 cm", trimesh.creation.cylinder(radius=0.03, height=0.08, sections=48), (0.06, -0.06), 0.0),
        ("sphere r3.5 cm", trimesh.creation.icosphere(subdivisions=3, radius=0.035), (-0.05, 0.08), 0.0),
        ("capsule r2 l9 cm", trimesh.creation.capsule(radius=0.02, height=0.05, count=[16, 16]), (0.09, 0.07), 1.1),
    ]
    objects = []
    for object_id, (name, mesh, (x, y), yaw) in enumerate(shapes):
        resting = np.eye(4)
        c, s = np.cos(yaw), np.sin(yaw)
        resting[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        resting[:3, 3] = [x, y, -mesh.bounds[0, 2]]  # lowest point on the table top
        objects.append(DemoObject(name, np.asarray(mesh.vertices), np.asarray(mesh.faces), table @ resting, object_id))
    return objects, table


def _candidate_grasps(objects: list[DemoObject], n: int, rng: np.random.Generator) -> Grasps6D:
    """Top-down grasps (approach = camera +z) with fingertips inside each object's footprint."""
    per_object = np.array_split(np.arange(n), len(objects))
    batches = []
    for obj, idx in zip(objects, per_object, strict=True):
        world = obj.vertices @ obj.pose[:3, :3].T + obj.pose[:3, 3]
        lo, hi = world.min(axis=0), world.max(axis=0)
        k = len(idx)
        depth = rng.choice([0.01, 0.02, 0.03, 0.04], k)
        fingertip = np.column_stack([
            rng.uniform(lo[0], hi[0], k), rng.uniform(lo[1], hi[1], k), lo[2] + rng.uniform(0.005, 0.05, k),
        ])  # fmt: skip
        theta = rng.uniform(-np.pi / 2, np.pi / 2, k)
        batches.append(
            Grasps6D(
                rotation=top_down_rotation(theta),
                translation=fingertip - depth[:, None] * np.array([0.0, 0.0, 1.0]),
                width=rng.uniform(0.02, 0.1, k),
                depth=depth,
                object_id=np.full(k, obj.object_id),
                source_index=idx,
            )
        )
    return Grasps6D.concatenate(batches)


def run_demo(n_grasps: int = 2000, seed: int = 0) -> Iterator[str]:
    """Run the demo; yields the lines to print."""
    from graspnet_planar.scoring.collision import MeshCollisionChecker
    from graspnet_planar.scoring.force_closure import ForceClosure, MeshContactFinder
    from graspnet_planar.scoring.scene import CollisionScene, PosedMesh, Table
    from graspnet_planar.scoring.sdf import SdfContactFinder, SignedDistanceField

    rng = np.random.default_rng(seed)
    camera = CameraIntrinsics.realsense()
    objects, table_pose = demo_scene()
    yield f"GraspNet-Planar demo (seed {seed}): {len(objects)} objects on a table, {camera.name} camera 0.60 m above it"
    scene = CollisionScene(
        [PosedMesh(o.vertices, o.faces, o.pose, o.object_id) for o in objects], Table(table_pose)
    )
    grasps = _candidate_grasps(objects, n_grasps, rng)
    yield f"  {len(grasps)} candidate top-down grasps (fingertips inside each object's footprint)"

    t0 = time.perf_counter()
    collision = MeshCollisionChecker(scene).check(grasps)
    t_collision = time.perf_counter() - t0

    mu_mesh = np.full(len(grasps), -1.0)
    mu_sdf = np.full(len(grasps), -1.0)
    t_fc = t_sdf = 0.0
    for obj in objects:
        sel = np.flatnonzero(grasps.object_id == obj.object_id)
        t0 = time.perf_counter()
        mu_mesh[sel] = ForceClosure(MeshContactFinder(obj.vertices, obj.faces)).evaluate(grasps[sel], obj.pose).score
        t_fc += time.perf_counter() - t0
        sdf = SignedDistanceField.from_mesh(obj.vertices, obj.faces)
        t0 = time.perf_counter()
        mu_sdf[sel] = ForceClosure(SdfContactFinder(sdf)).evaluate(grasps[sel], obj.pose).score
        t_sdf += time.perf_counter() - t0

    good = collision.ok & (mu_mesh > 0)
    yield ""
    yield f"  {'object':<20} {'grasps':>7} {'collide':>8} {'empty':>6} {'force closure':>14} {'μ = 0.2':>8}"
    for obj in objects:
        m = grasps.object_id == obj.object_id
        fc = m & collision.ok & (mu_mesh > 0)
        yield (
            f"  {obj.name:<20} {m.sum():>7} {(m & collision.collision).sum():>8} "
            f"{(m & collision.empty & ~collision.collision).sum():>6} {fc.sum():>14} {(fc & (mu_mesh == 0.2)).sum():>8}"
        )
    yield ""
    yield (
        f"  collision (fcl mesh backend): {len(grasps) / t_collision:,.0f} grasps/s;"
        f" force closure (mesh rays): {len(grasps) / max(t_fc, 1e-9):,.0f} grasps/s"
    )
    agree = np.mean(mu_mesh == mu_sdf)
    yield f"  force closure, mesh vs SDF contact finder: same μ grid score for {agree:.1%} of grasps"

    best = grasps[good]
    best = best.replace(friction_coefficient=mu_mesh[good], score=1.1 - mu_mesh[good])
    planar = planar_from_grasps6d(best, camera)
    order = np.argsort(-planar.score, kind="stable")[:5]
    yield ""
    yield f"  {good.sum()} collision-free grasps in force closure; the best as 6-D rectangles (u, v, d, w, h, θ):"
    yield f"  {'u px':>8} {'v px':>8} {'d m':>7} {'w px':>7} {'h px':>6} {'θ deg':>7} {'μ':>5}  object"
    for i in order:
        yield (
            f"  {planar.u[i]:8.1f} {planar.v[i]:8.1f} {planar.d[i]:7.3f} {planar.w[i]:7.1f} {planar.h[i]:6.1f} "
            f"{np.degrees(planar.theta[i]):7.1f} {planar.friction_coefficient[i]:5.1f}  {objects[planar.object_id[i]].name}"
        )
