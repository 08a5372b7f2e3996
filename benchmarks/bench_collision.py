"""Benchmark of the collision backends on one core.

Scene: 10 watertight objects of 2–5k triangles each (convex and non-convex) standing on a
half-space table, in a tilted camera-like scene frame. Grasps: 50,000 placed like real labels
(see :func:`make_grasps`): mostly roughly antipodal across an object with a jaw opening near the
object's thickness, some at random near a surface (a mix of colliding, empty and free grasps).

Backends, measured in the same run on the same core:

* ``mesh``: :class:`MeshCollisionChecker` (exact: fcl surface tests + containment);
* ``points``: :class:`PointCollisionChecker.from_scene` (graspnetAPI's model: 8 mm voxels + slab);
* ``naive-fcl``: a straightforward per-grasp loop that builds fcl boxes and transforms for every
  grasp and part and asks an fcl broad-phase manager of the objects (surface contact only, no
  containment), timed on a subset and reported per grasp.

Usage::

    python benchmarks/bench_collision.py [--grasps 50000] [--naive 2000] [--seed 0]
"""

from __future__ import annotations

import os

# one core, one thread: set before numpy (and its BLAS) is imported
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import argparse
import datetime
import platform
import sys
import time

import numpy as np

from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.collision import (
    COLLISION_PARTS,
    CollisionResult,
    MeshCollisionChecker,
    PointCollisionChecker,
)
from graspnet_planar.scoring.scene import CollisionScene, PosedMesh, Table


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _rotation_about_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 2] *= -1
    return q


def make_scene(rng: np.random.Generator) -> tuple[CollisionScene, list]:
    """10 objects on a half-space table; returns the scene and the trimesh meshes (scene frame)."""
    import trimesh

    blob = trimesh.creation.icosphere(subdivisions=4, radius=0.035)
    direction = blob.vertices / np.linalg.norm(blob.vertices, axis=1, keepdims=True)
    bumps = 1.0 + 0.25 * np.sin(5 * direction[:, 0]) * np.cos(4 * direction[:, 1]) * np.sin(3 * direction[:, 2] + 1)
    blob = trimesh.Trimesh(blob.vertices * bumps[:, None], blob.faces)
    ellipsoid = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    ellipsoid.apply_scale([0.05, 0.03, 0.025])
    box = trimesh.creation.box([0.05, 0.08, 0.1])
    for _ in range(4):
        box = box.subdivide()
    capsule = trimesh.creation.capsule(height=0.08, radius=0.025, count=[40, 40])
    capsule.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    objects = [
        trimesh.creation.icosphere(subdivisions=4, radius=0.035),
        trimesh.creation.cylinder(radius=0.03, height=0.1, sections=800),
        box,
        trimesh.creation.torus(0.04, 0.015, major_sections=64, minor_sections=32),
        trimesh.creation.annulus(r_min=0.02, r_max=0.04, height=0.05, sections=400),
        capsule,
        trimesh.creation.cone(radius=0.04, height=0.08, sections=1000),
        blob,
        ellipsoid,
        trimesh.creation.cylinder(radius=0.02, height=0.15, sections=600),
    ]
    # the scene frame is a camera-like frame looking down at the table from ~0.6 m
    table_pose = np.eye(4)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # z down into the table
    table_pose[:3, :3] = (
        tilt
        @ _rotation_about_z(0.3)
        @ np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.2), -np.sin(0.2)], [0.0, np.sin(0.2), np.cos(0.2)]])
    )
    table_pose[:3, 3] = [0.0, 0.0, 0.6]
    posed, scene_meshes = [], []
    for k, obj in enumerate(objects):
        col, row = k % 5, k // 5
        lift = -obj.bounds[0, 2] + 0.001
        on_table = np.eye(4)
        on_table[:3, :3] = _rotation_about_z(rng.uniform(0, 2 * np.pi))
        on_table[:3, 3] = [(col - 2) * 0.16, (row - 0.5) * 0.16, lift]
        pose = table_pose @ on_table
        posed.append(PosedMesh(obj.vertices, obj.faces, pose, object_id=k))
        scene_meshes.append(obj.copy().apply_transform(pose))
    return CollisionScene(posed, Table(table_pose)), scene_meshes


def _first_hits(mesh, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(n, 3) first ray–mesh intersections (NaN where a ray hits nothing), with open3d."""
    import open3d as o3d

    raycaster = o3d.t.geometry.RaycastingScene()
    raycaster.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),
    )
    rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
    distance = raycaster.cast_rays(o3d.core.Tensor(rays), nthreads=1)["t_hit"].numpy().astype(np.float64)
    distance[~np.isfinite(distance)] = np.nan
    return origins + distance[:, None] * directions


def make_grasps(meshes: list, up: np.ndarray, n: int, rng: np.random.Generator, gripper: GripperSpec) -> Grasps6D:
    """Label-like grasps: 80 % roughly antipodal across an object, 20 % near a surface at random.

    Antipodal-ish: a surface point ``p``, the ray from ``p`` into the object along the inward
    normal (tilted up to 10°) finds the far side ``q``; the closing axis is ``q − p``, the jaw
    opening ``|q − p|`` plus 0…2.5 cm, the approach a random direction across the closing axis
    pointing down toward the table (``up`` is the table normal), the grasp point where the
    approach line through the midpoint enters the object (± 5 mm). Random: a point 0–4 cm
    outside a surface, a random rotation, width and depth.
    """
    import trimesh

    union = trimesh.util.concatenate(meshes)
    points, faces = trimesh.sample.sample_surface(union, n, seed=int(rng.integers(2**31)))
    inward = -union.face_normals[faces]

    def unit(v: np.ndarray) -> np.ndarray:
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    tilt = np.radians(10.0) * np.sqrt(rng.random(n))
    sideways = unit(np.cross(inward, rng.normal(size=(n, 3))))
    closing = unit(np.cos(tilt)[:, None] * inward + np.sin(tilt)[:, None] * sideways)
    far = _first_hits(union, points + 1e-5 * closing, closing)
    found = np.all(np.isfinite(far), axis=1)
    span = np.where(found, np.linalg.norm(far - points, axis=1), 0.0)
    middle = np.where(found[:, None], (points + far) / 2.0, points)
    approach = unit(np.cross(closing, rng.normal(size=(n, 3))))
    approach *= np.where(approach @ up > 0.0, -1.0, 1.0)[:, None]  # from above the table
    depth = rng.choice([0.01, 0.02, 0.03, 0.04], n)
    width = np.clip(span + rng.uniform(0.0, 0.025, n), 0.0, gripper.max_width)
    # the grasp point sits where the approach line enters the object (GraspNet's labels put it on
    # the surface): the first surface hit looking back from the middle along −approach
    entry = _first_hits(union, middle, -approach)
    entry = np.where(np.isfinite(entry), entry, middle - 0.05 * approach)
    translation = entry + approach * rng.uniform(-0.005, 0.005, n)[:, None]

    random = ~found | (rng.random(n) < 0.2)
    k = int(random.sum())
    q, r = np.linalg.qr(rng.normal(size=(k, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 2] *= -1
    approach[random] = q[:, :, 0]
    closing[random] = q[:, :, 1]
    translation[random] = points[random] - inward[random] * rng.uniform(0.0, 0.04, k)[:, None]
    width[random] = rng.uniform(0.01, gripper.max_width, k)
    rotation = np.stack([approach, closing, np.cross(approach, closing)], axis=2)
    return Grasps6D(rotation=rotation, translation=translation, width=width, depth=depth)


class NaiveFclChecker:
    """What a straightforward implementation does: new fcl boxes and transforms per grasp and part."""

    def __init__(self, scene: CollisionScene, gripper: GripperSpec) -> None:
        import fcl

        self.fcl = fcl
        self.gripper = gripper
        self.manager = fcl.DynamicAABBTreeCollisionManager()
        self.objects = []
        for mesh in scene.meshes:
            bvh = fcl.BVHModel()
            bvh.beginModel(len(mesh.vertices), len(mesh.faces))
            bvh.addSubModel(mesh.scene_vertices, mesh.faces)
            bvh.endModel()
            self.objects.append(fcl.CollisionObject(bvh, fcl.Transform()))
        self.manager.registerObjects(self.objects)
        self.manager.setup()
        normal = scene.table.normal
        self.table = fcl.CollisionObject(fcl.Halfspace(normal, float(normal @ scene.table.pose[:3, 3])))

    def _hits(self, box: object, against_table: bool) -> bool:
        fcl = self.fcl
        data = fcl.CollisionData(request=fcl.CollisionRequest())
        self.manager.collide(box, data, fcl.defaultCollisionCallback)
        if data.result.is_collision:
            return True
        return against_table and fcl.collide(box, self.table, fcl.CollisionRequest(), fcl.CollisionResult()) > 0

    def check(self, grasps: Grasps6D) -> CollisionResult:
        fcl = self.fcl
        n = len(grasps)
        collision = np.zeros(n, dtype=bool)
        empty = np.zeros(n, dtype=bool)
        for i in range(n):
            rotation, translation = grasps.rotation[i], grasps.translation[i]
            boxes = self.gripper.boxes(grasps.width[i : i + 1], grasps.depth[i : i + 1])
            for name in (*COLLISION_PARTS, "closing_region"):
                b = boxes[name]
                geometry = fcl.Box(*(2.0 * b.half_extent[0]))
                obj = fcl.CollisionObject(geometry, fcl.Transform(rotation, translation + rotation @ b.center[0]))
                if name == "closing_region":
                    empty[i] = not self._hits(obj, against_table=False)
                elif not collision[i]:
                    collision[i] = self._hits(obj, against_table=True)
        return CollisionResult(collision, empty)


def _best_of(repeat: int, fn, *args):  # type: ignore[no-untyped-def]
    """(result, least process CPU seconds over ``repeat`` runs)."""
    best = float("inf")
    out = None
    for _ in range(repeat):
        start = time.process_time()
        out = fn(*args)
        best = min(best, time.process_time() - start)
    return out, best


def fcl_costs(scene: CollisionScene, grasps: Grasps6D, gripper: GripperSpec) -> list[tuple[str, float]]:
    """Microseconds per python-fcl operation, on the left fingers of the given grasps."""
    import fcl

    from graspnet_planar.geometry.rotations import matrix_to_quaternion

    objects, centres = [], []
    for mesh in scene.meshes:
        bvh = fcl.BVHModel()
        bvh.beginModel(len(mesh.vertices), len(mesh.faces))
        bvh.addSubModel(mesh.scene_vertices, mesh.faces)
        bvh.endModel()
        objects.append(fcl.CollisionObject(bvh, fcl.Transform()))
        centres.append(mesh.scene_vertices.mean(axis=0))
    finger = gripper.boxes(grasps.width, grasps.depth)["left_finger"]
    centre = grasps.translation + np.einsum("nij,nj->ni", grasps.rotation, finger.center)
    nearest = np.argmin(np.linalg.norm(centre[:, None] - np.array(centres)[None], axis=2), axis=1).tolist()
    sides = (2.0 * finger.half_extent).tolist()
    quats = matrix_to_quaternion(grasps.rotation).tolist()
    rows = list(centre)
    box = fcl.Box(1.0, 1.0, 1.0)
    obj = fcl.CollisionObject(box, fcl.Transform())
    request, result = fcl.CollisionRequest(num_max_contacts=1, enable_contact=False), fcl.CollisionResult()
    n = len(grasps)

    def per_call(loop) -> float:  # type: ignore[no-untyped-def]
        start = time.process_time()
        loop()
        return (time.process_time() - start) / n * 1e6

    def setters() -> None:
        for i in range(n):
            box.side = sides[i]
            obj.setQuatRotation(quats[i])
            obj.setTranslation(rows[i])

    hit = np.zeros(n, dtype=bool)

    def collide_near() -> None:
        for i in range(n):
            box.side = sides[i]
            obj.setQuatRotation(quats[i])
            obj.setTranslation(rows[i])
            hit[i] = fcl.collide(obj, objects[nearest[i]], request, result) > 0
            result.contacts.clear()

    def collide_far() -> None:
        obj.setTranslation(np.array([10.0, 10.0, 10.0]))
        for i in range(n):
            fcl.collide(obj, objects[nearest[i]], request, result)

    def build() -> None:
        for i in range(n):
            fcl.CollisionObject(fcl.Box(*sides[i]), fcl.Transform(grasps.rotation[i], rows[i]))

    set_cost = per_call(setters)
    near_cost = per_call(collide_near) - set_cost
    return [
        ("set box sides + quaternion + translation", set_cost),
        ("fcl.collide, box far from the object (call overhead)", per_call(collide_far)),
        (f"fcl.collide, finger vs nearest object ({hit.mean():.0%} hits)", near_cost),
        ("fcl.Box + fcl.Transform + fcl.CollisionObject (naive per-query build)", per_call(build)),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--grasps", type=int, default=50_000)
    parser.add_argument("--naive", type=int, default=2_000, help="grasps for the naive loop (reported per grasp)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per backend; the fastest is reported")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    gripper = GripperSpec()
    scene, meshes = make_scene(rng)
    grasps = make_grasps(meshes, scene.table.normal, args.grasps, rng, gripper)
    triangles = [len(m.faces) for m in scene.meshes]

    print(f"machine : {_cpu_model()} (affinity {sorted(os.sched_getaffinity(0))}, 1 thread)")
    print(f"date    : {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}")
    print(f"command : {' '.join([os.path.basename(sys.executable), *sys.argv])}")
    print(f"python  : {platform.python_version()}, numpy {np.__version__}")
    print(
        f"scene   : {len(triangles)} objects, {min(triangles)}-{max(triangles)} triangles each "
        f"({sum(triangles)} total), half-space table; {len(grasps)} grasps"
    )

    mesh_checker, build_mesh = _best_of(1, MeshCollisionChecker, scene, gripper)
    point_checker, build_points = _best_of(1, PointCollisionChecker.from_scene, scene)
    naive_checker = NaiveFclChecker(scene, gripper)
    mesh_checker.check(grasps[:200])  # warm-up (lazy imports, caches)
    point_checker.check(grasps[:200])
    naive_checker.check(grasps[:20])

    mesh_result, mesh_cpu = _best_of(args.repeat, mesh_checker.check, grasps)
    stats = dict(mesh_checker.last_stats)
    point_result, point_cpu = _best_of(args.repeat, point_checker.check, grasps)
    subset = grasps[: args.naive]
    naive_result, naive_cpu = _best_of(args.repeat, naive_checker.check, subset)

    rows = [
        ("mesh (exact, fcl)", len(grasps), mesh_cpu, mesh_result),
        ("points (graspnetAPI)", len(grasps), point_cpu, point_result),
        ("naive per-grasp fcl", len(subset), naive_cpu, naive_result),
    ]
    print(
        f"setup   : mesh checker {build_mesh:.3f} s, point checker {build_points:.3f} s "
        f"({point_checker.points.shape[0]} points)"
    )
    print(
        f"mesh    : {stats['fcl_calls']} fcl calls ({stats['fcl_calls'] / len(grasps):.2f} per grasp, "
        f"{stats['fcl_hits']} hits), {stats['occupancy_queries']} occupancy queries"
    )
    print()
    print(
        f"| {'backend':<22} | {'grasps':>7} | {'seconds':>8} | {'grasps/s/core':>13} | "
        f"{'collision':>9} | {'empty':>6} | {'ok':>6} |"
    )
    print(f"|{'-' * 24}|{'-' * 9}|{'-' * 10}|{'-' * 15}|{'-' * 11}|{'-' * 8}|{'-' * 8}|")
    for name, count, cpu, result in rows:
        print(
            f"| {name:<22} | {count:>7} | {cpu:>8.3f} | {count / cpu:>13,.0f} | "
            f"{result.collision.mean():>9.1%} | {result.empty.mean():>6.1%} | {result.ok.mean():>6.1%} |"
        )
    print()
    print(
        f"seconds: least process CPU time of check() over {args.repeat} runs on one pinned core; the naive "
        f"loop ran on the first {len(subset)} grasps (its rate is per grasp)."
    )
    agree_c = (mesh_result.collision[: len(subset)] == naive_result.collision).mean()
    agree_e = (mesh_result.empty[: len(subset)] == naive_result.empty).mean()
    print(
        f"mesh vs naive on those grasps: collision agrees {agree_c:.2%}, empty {agree_e:.2%} (the naive loop "
        "is surface-only: it misses parts entirely inside an object)"
    )
    print(
        f"mesh vs points (a different model): collision agrees "
        f"{(mesh_result.collision == point_result.collision).mean():.2%}, "
        f"empty {(mesh_result.empty == point_result.empty).mean():.2%}"
    )
    print()
    print("python-fcl costs on this machine, per call:")
    for what, micros in fcl_costs(scene, grasps[:5000], gripper):
        print(f"  {micros:6.2f} us  {what}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
