"""The benchmark scene shared by the scoring benchmarks: 10 objects of ~2–5k triangles each
resting on a table under a camera, and grasps placed near their surfaces like real labels."""

from __future__ import annotations

import numpy as np
import trimesh

from graspnet_planar import Grasps6D
from graspnet_planar.scoring.scene import CollisionScene, PosedMesh, Table


def _meshes() -> list[tuple[str, trimesh.Trimesh]]:
    box = trimesh.creation.box(extents=(0.06, 0.04, 0.05))
    for _ in range(4):
        box = box.subdivide()
    flat = trimesh.creation.box(extents=(0.12, 0.08, 0.03))
    for _ in range(4):
        flat = flat.subdivide()
    ellipsoid = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    ellipsoid.apply_scale((0.05, 0.035, 0.03))
    hull = trimesh.convex.convex_hull(np.random.default_rng(5).normal(size=(4000, 3)) * [0.03, 0.025, 0.02])
    for _ in range(3):
        hull = hull.subdivide()
    return [
        ("box", box),
        ("flat box", flat),
        ("cylinder", trimesh.creation.cylinder(radius=0.03, height=0.1, sections=800)),
        ("can", trimesh.creation.cylinder(radius=0.045, height=0.06, sections=1000)),
        ("sphere", trimesh.creation.icosphere(subdivisions=4, radius=0.035)),
        ("ellipsoid", ellipsoid),
        ("capsule", trimesh.creation.capsule(radius=0.02, height=0.07, count=[40, 40])),
        ("cone", trimesh.creation.cone(radius=0.04, height=0.08, sections=1200)),
        ("torus", trimesh.creation.torus(major_radius=0.04, minor_radius=0.015, major_sections=64, minor_sections=32)),
        ("convex hull", hull),
    ]


def benchmark_scene(seed: int = 0) -> tuple[CollisionScene, list[tuple[str, trimesh.Trimesh]]]:
    """Ten objects on a 3×4 grid of a table, 0.6 m below a camera looking straight down."""
    rng = np.random.default_rng(seed)
    table = np.eye(4)
    table[:3, :3] = np.diag([1.0, -1.0, -1.0])
    table[:3, 3] = [0.0, 0.0, 0.6]
    posed = []
    meshes = _meshes()
    for i, (_, mesh) in enumerate(meshes):
        resting = np.eye(4)
        yaw = rng.uniform(-np.pi, np.pi)
        resting[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
        resting[:3, 3] = [-0.165 + 0.11 * (i % 4), -0.11 + 0.11 * (i // 4), -mesh.bounds[0, 2]]
        posed.append(PosedMesh(mesh.vertices, mesh.faces, table @ resting, i))
    return CollisionScene(posed, Table(table)), meshes


def surface_grasps(mesh: trimesh.Trimesh, n: int, rng: np.random.Generator, pose: np.ndarray | None = None) -> Grasps6D:
    """Grasps near a mesh's surface: closing axis within ~35° of a surface normal, fingertip centre
    0–2 cm inside the surface, widths 2–10 cm, GraspNet's four depths. Object frame unless ``pose``."""
    points, faces = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2**31)))
    normal = mesh.face_normals[faces]
    axis = normal + rng.normal(scale=0.35, size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    helper = rng.normal(size=(n, 3))
    approach = np.cross(axis, helper)
    approach /= np.linalg.norm(approach, axis=1, keepdims=True)
    rotation = np.stack([approach, axis, np.cross(approach, axis)], axis=2)
    depth = rng.choice([0.01, 0.02, 0.03, 0.04], n)
    center = points - normal * rng.uniform(0.0, 0.02, (n, 1))
    grasps = Grasps6D(
        rotation=rotation,
        translation=center - depth[:, None] * approach,
        width=rng.uniform(0.02, 0.1, n),
        depth=depth,
    )
    return grasps if pose is None else grasps.transformed(pose)
