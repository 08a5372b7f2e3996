"""Tests of the collision backends against slow per-grasp references and hand-made cases."""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest

from graspnet_planar.errors import GeometryError, GraspArrayError
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.collision import (
    COLLISION_PARTS,
    CollisionChecker,
    CollisionResult,
    MeshCollisionChecker,
    PointCollisionChecker,
    table_slab_points,
    voxel_down_sample,
)
from graspnet_planar.scoring.scene import CollisionScene, PosedMesh, Table

trimesh = pytest.importorskip("trimesh")
fcl = pytest.importorskip("fcl")

GRIPPER = GripperSpec()

# top-down in the table frame: approach −z, closing +x, third axis = approach × closing = −y
TOP_DOWN = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
# bottom-up: approach +z, closing +x, third = +y
BOTTOM_UP = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def one_grasp(rotation, translation, width, depth) -> Grasps6D:
    return Grasps6D(
        rotation=np.asarray(rotation, dtype=float)[None],
        translation=np.asarray(translation, dtype=float)[None],
        width=[width],
        depth=[depth],
    )


def posed(mesh, pose=None, object_id=-1) -> PosedMesh:
    return PosedMesh(mesh.vertices, mesh.faces, np.eye(4) if pose is None else pose, object_id=object_id)


def translation(x, y, z) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = (x, y, z)
    return out


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 2] *= -1
    return q


# ---------------------------------------------------------------------------------------------
# slow references


def winding_number(vertices: np.ndarray, faces: np.ndarray, point: np.ndarray) -> float:
    """Generalised winding number of a closed mesh around a point (≈ 1 inside, ≈ 0 outside)."""
    a, b, c = (vertices[faces[:, k]] - point for k in range(3))
    la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
    numerator = np.einsum("ij,ij->i", a, np.cross(b, c))
    denominator = (
        la * lb * lc
        + np.einsum("ij,ij->i", a, b) * lc
        + np.einsum("ij,ij->i", a, c) * lb
        + np.einsum("ij,ij->i", b, c) * la
    )
    return float(np.sum(2.0 * np.arctan2(numerator, denominator)) / (4.0 * np.pi))


def part_box(rotation, translation_, boxes, name, i):
    """Centre (3,), axes (3, 3), half extents (3,) of one part of grasp i, scene frame."""
    b = boxes[name]
    return translation_ + rotation @ b.center[i], rotation, b.half_extent[i]


def box_corners(center, axes, half) -> np.ndarray:
    return np.array([center + axes @ (np.array(signs) * half) for signs in itertools.product((-1, 1), repeat=3)])


class ReferenceMeshChecker:
    """Per grasp and part: a freshly built fcl box against each object's BVH, the winding number of
    the box centre (containment), and the table from the box's eight corners (or an fcl box)."""

    def __init__(self, scene: CollisionScene, gripper=GRIPPER, approach_sweep=False):
        self.scene = scene
        self.gripper = gripper
        self.parts = COLLISION_PARTS + (("approach_sweep",) if approach_sweep else ())
        self.objects = []
        for mesh in scene.meshes:
            bvh = fcl.BVHModel()
            bvh.beginModel(len(mesh.vertices), len(mesh.faces))
            bvh.addSubModel(mesh.scene_vertices, mesh.faces)
            bvh.endModel()
            self.objects.append((fcl.CollisionObject(bvh, fcl.Transform()), mesh.scene_vertices, mesh.faces))

    def touches_object(self, center, axes, half) -> bool:
        for obj, vertices, faces in self.objects:
            box = fcl.CollisionObject(fcl.Box(*(2 * half)), fcl.Transform(axes, center))
            if fcl.collide(box, obj, fcl.CollisionRequest(), fcl.CollisionResult()) > 0:
                return True
            if winding_number(vertices, faces, center) > 0.5:
                return True
        return False

    def touches_table(self, center, axes, half) -> bool:
        table = self.scene.table
        if table is None:
            return False
        if table.size is None:
            heights = (box_corners(center, axes, half) - table.pose[:3, 3]) @ table.normal
            return bool(heights.min() <= 0.0)
        size = np.array(table.size)
        slab_pose = table.pose @ translation(0, 0, -size[2] / 2)
        slab = fcl.CollisionObject(fcl.Box(*size), fcl.Transform(slab_pose[:3, :3], slab_pose[:3, 3]))
        box = fcl.CollisionObject(fcl.Box(*(2 * half)), fcl.Transform(axes, center))
        return fcl.collide(box, slab, fcl.CollisionRequest(), fcl.CollisionResult()) > 0

    def check(self, grasps: Grasps6D) -> CollisionResult:
        n = len(grasps)
        collision = np.zeros(n, dtype=bool)
        empty = np.zeros(n, dtype=bool)
        boxes = self.gripper.boxes(grasps.width, grasps.depth)
        for i in range(n):
            r, t = grasps.rotation[i], grasps.translation[i]
            for name in self.parts:
                part = part_box(r, t, boxes, name, i)
                if self.touches_table(*part) or self.touches_object(*part):
                    collision[i] = True
                    break
            empty[i] = not self.touches_object(*part_box(r, t, boxes, "closing_region", i))
        return CollisionResult(collision, empty)


def reference_points_check(points, grasps, gripper=GRIPPER, approach_sweep=False, empty_threshold=10):
    """Per grasp, per point, graspnetAPI's scalar inequalities."""
    h = gripper.finger_height
    base = gripper.finger_base
    thick = gripper.finger_thickness
    palm = gripper.palm_thickness
    sweep = gripper.approach_sweep
    collision, empty = [], []
    for i in range(len(grasps)):
        r, t = grasps.rotation[i], grasps.translation[i]
        w, d = grasps.width[i], grasps.depth[i]
        hit, inner = False, 0
        for p in points:
            rel = p - t
            x = rel[0] * r[0, 0] + rel[1] * r[1, 0] + rel[2] * r[2, 0]
            y = rel[0] * r[0, 1] + rel[1] * r[1, 1] + rel[2] * r[2, 1]
            z = rel[0] * r[0, 2] + rel[1] * r[1, 2] + rel[2] * r[2, 2]
            if not (-h / 2 < z < h / 2):
                continue
            in_x = -base < x < d
            if in_x and -(w / 2 + thick) < y < -w / 2:
                hit = True  # left finger
            if in_x and w / 2 < y < w / 2 + thick:
                hit = True  # right finger
            if -(base + palm) < x < -base and -(w / 2 + thick) < y < w / 2 + thick:
                hit = True  # palm
            if approach_sweep and -(base + palm + sweep) < x < -(base + palm) and abs(y) < w / 2 + thick:
                hit = True
            if in_x and -w / 2 <= y <= w / 2:
                inner += 1
        collision.append(hit)
        empty.append(inner < empty_threshold)
    return CollisionResult(np.array(collision), np.array(empty))


# ---------------------------------------------------------------------------------------------
# a scene: a box, a cylinder and a non-convex annulus on a table, in a tilted scene frame


def scene_table_pose() -> np.ndarray:
    angle = 0.4
    tilt = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]) @ tilt
    pose[:3, 3] = (0.05, -0.02, 0.55)
    return pose


@pytest.fixture(scope="module")
def mixed_scene():
    table_pose = scene_table_pose()
    box = trimesh.creation.box([0.06, 0.04, 0.08])
    cylinder = trimesh.creation.cylinder(radius=0.025, height=0.1, sections=48)
    annulus = trimesh.creation.annulus(r_min=0.02, r_max=0.035, height=0.04, sections=48)
    meshes = [
        posed(box, table_pose @ translation(0.0, 0.0, 0.04), 0),
        posed(cylinder, table_pose @ translation(0.12, 0.02, 0.05), 1),
        posed(annulus, table_pose @ translation(-0.12, 0.0, 0.02), 2),
    ]
    return CollisionScene(meshes, Table(table_pose))


def grasps_near(scene: CollisionScene, rng: np.random.Generator, n: int) -> Grasps6D:
    centers = np.array([m.scene_vertices.mean(axis=0) for m in scene.meshes])
    t = centers[rng.integers(0, len(centers), n)] + rng.uniform(-0.07, 0.07, (n, 3))
    return Grasps6D(
        rotation=random_rotations(rng, n),
        translation=t,
        width=rng.uniform(0.0, 0.1, n),
        depth=rng.choice([0.01, 0.02, 0.03, 0.04], n),
    )


# ---------------------------------------------------------------------------------------------
# mesh backend


def test_mesh_matches_reference_on_random_grasps(mixed_scene, rng):
    grasps = grasps_near(mixed_scene, rng, 300)
    checker = MeshCollisionChecker(mixed_scene)
    got = checker.check(grasps)
    want = ReferenceMeshChecker(mixed_scene).check(grasps)
    assert np.array_equal(got.collision, want.collision)
    assert np.array_equal(got.empty, want.empty)
    # every stage did real work: occupancy decided some parts, fcl found contacts and misses
    stats = checker.last_stats
    assert stats["occupancy_queries"] > 0 and 0 < stats["fcl_hits"] < stats["fcl_calls"]
    # a realistic mix, not a trivial one
    assert 0.2 < got.collision.mean() < 0.95
    assert got.empty.any() and (~got.empty).any() and got.ok.any()


def test_mesh_matches_reference_with_sweep_and_finite_table(mixed_scene, rng):
    scene = CollisionScene(mixed_scene.meshes, Table(mixed_scene.table.pose, size=(0.3, 0.2, 0.03)))
    grasps = grasps_near(scene, rng, 200)
    got = MeshCollisionChecker(scene, approach_sweep=True).check(grasps)
    want = ReferenceMeshChecker(scene, approach_sweep=True).check(grasps)
    assert np.array_equal(got.collision, want.collision)
    assert np.array_equal(got.empty, want.empty)


def test_mesh_agrees_with_fcl_free_evidence(mixed_scene, rng):
    """Independent of fcl: a box point inside a mesh, or a mesh vertex inside a box, is a contact."""
    grasps = grasps_near(mixed_scene, rng, 120)
    result = MeshCollisionChecker(mixed_scene).check(grasps)
    boxes = GRIPPER.boxes(grasps.width, grasps.depth)
    grid = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=3)))
    checked = 0
    for i in range(len(grasps)):
        r, t = grasps.rotation[i], grasps.translation[i]
        for name in (*COLLISION_PARTS, "closing_region"):
            center, axes, half = part_box(r, t, boxes, name, i)
            samples = center + (grid * half) @ axes.T
            evidence = False
            for mesh in mixed_scene.meshes:
                local = (mesh.scene_vertices - center) @ axes
                if np.any(np.all(np.abs(local) <= half, axis=1)):
                    evidence = True
                if any(winding_number(mesh.scene_vertices, mesh.faces, s) > 0.5 for s in samples):
                    evidence = True
            if evidence:
                checked += 1
                if name == "closing_region":
                    assert not result.empty[i]
                else:
                    assert result.collision[i]
    assert checked > 20


def test_batch_composition_does_not_matter(mixed_scene, rng):
    grasps = grasps_near(mixed_scene, rng, 150)
    checker = MeshCollisionChecker(mixed_scene)
    whole = checker.check(grasps)
    order = rng.permutation(len(grasps))
    shuffled = checker.check(grasps[order])
    assert np.array_equal(shuffled.collision, whole.collision[order])
    assert np.array_equal(shuffled.empty, whole.empty[order])
    single = checker.check(grasps[7])
    assert single.collision[0] == whole.collision[7] and single.empty[0] == whole.empty[7]


@pytest.fixture(scope="module")
def box_scene():
    """A 4 × 6 × 8 cm box standing on a table at z = 0 (scene frame = table frame)."""
    box = trimesh.creation.box([0.04, 0.06, 0.08])
    return CollisionScene([posed(box, translation(0, 0, 0.04))], Table(np.eye(4)))


def test_free_space_grasp_is_empty_not_colliding(box_scene):
    result = MeshCollisionChecker(box_scene).check(one_grasp(TOP_DOWN, (0.5, 0.5, 0.3), 0.05, 0.02))
    assert result.collision.tolist() == [False]
    assert result.empty.tolist() == [True]
    assert result.ok.tolist() == [False]


def test_grasp_around_box_with_a_good_width_is_ok(box_scene):
    # fingers from z = 0.10 down to 0.05, at |x| in (0.03, 0.04); the box spans |x| <= 0.02
    result = MeshCollisionChecker(box_scene).check(one_grasp(TOP_DOWN, (0, 0, 0.08), 0.06, 0.03))
    assert result.collision.tolist() == [False]
    assert result.empty.tolist() == [False]
    assert result.ok.tolist() == [True]


def test_finger_through_a_wall_collides(box_scene):
    # width 0.03: fingers at |x| in (0.015, 0.025) cut the box's faces at |x| = 0.02
    result = MeshCollisionChecker(box_scene).check(one_grasp(TOP_DOWN, (0, 0, 0.08), 0.03, 0.03))
    assert result.collision.tolist() == [True]
    assert result.empty.tolist() == [False]


def test_part_entirely_inside_a_big_box_collides():
    big = trimesh.creation.box([0.4, 0.4, 0.4])
    scene = CollisionScene([posed(big, translation(0, 0, 0.2))])
    grasp = one_grasp(TOP_DOWN, (0, 0, 0.2), 0.05, 0.02)
    result = MeshCollisionChecker(scene).check(grasp)
    assert result.collision.tolist() == [True]
    assert result.empty.tolist() == [False]
    # a surface-only test misses it: no part meets a face of the big box
    bvh = fcl.BVHModel()
    bvh.beginModel(len(big.vertices), len(big.faces))
    bvh.addSubModel(scene.meshes[0].scene_vertices, big.faces)
    bvh.endModel()
    boxes = GRIPPER.boxes(grasp.width, grasp.depth)
    for name in (*COLLISION_PARTS, "closing_region"):
        center, axes, half = part_box(TOP_DOWN, grasp.translation[0], boxes, name, 0)
        box = fcl.CollisionObject(fcl.Box(*(2 * half)), fcl.Transform(axes, center))
        obj = fcl.CollisionObject(bvh, fcl.Transform())
        assert fcl.collide(box, obj, fcl.CollisionRequest(), fcl.CollisionResult()) == 0


def test_non_convex_hole_is_free_space():
    # a ring (inner radius 3 cm, outer 4.5 cm, 4 cm tall) on the table, grasped top-down at its axis
    ring = trimesh.creation.annulus(r_min=0.03, r_max=0.045, height=0.04, sections=64)
    scene = CollisionScene([posed(ring, translation(0, 0, 0.02))], Table(np.eye(4)))
    checker = MeshCollisionChecker(scene)
    grasps = Grasps6D.concatenate(
        [
            one_grasp(TOP_DOWN, (0, 0, 0.04), 0.02, 0.03),  # fingers inside the hole: free, empty
            one_grasp(TOP_DOWN, (0, 0, 0.04), 0.05, 0.03),  # fingers cut the inner wall
            one_grasp(TOP_DOWN, (0, 0, 0.04), 0.1, 0.03),  # around the whole ring: ok
        ]
    )
    result = checker.check(grasps)
    assert result.collision.tolist() == [False, True, False]
    assert result.empty.tolist() == [True, True, False]
    want = ReferenceMeshChecker(scene).check(grasps)
    assert np.array_equal(want.collision, result.collision) and np.array_equal(want.empty, result.empty)


def test_zero_width_closing_region(box_scene):
    checker = MeshCollisionChecker(box_scene)
    # a closed jaw: the closing region is the plane y = 0 of the gripper
    through_box = one_grasp(TOP_DOWN, (0, 0, 0.12), 0.0, 0.05)  # fingertips reach z = 0.07
    above_box = one_grasp(TOP_DOWN, (0, 0, 0.2), 0.0, 0.02)
    result = checker.check(Grasps6D.concatenate([through_box, above_box]))
    assert result.empty.tolist() == [False, True]
    assert result.collision.tolist() == [True, False]


def test_bounding_box_holds_every_vertex(rng):
    from graspnet_planar.scoring.collision.mesh import _bounding_box

    for _ in range(5):
        stretch = random_rotations(rng, 1)[0] * rng.uniform(0.01, 0.1, 3)
        vertices = rng.normal(size=(500, 3)) @ stretch.T + rng.uniform(-1, 1, 3)
        pose, half = _bounding_box(vertices)
        local = (vertices - pose[:3, 3]) @ pose[:3, :3]
        assert np.all(np.abs(local) <= half)
        aabb_volume = np.prod(vertices.max(axis=0) - vertices.min(axis=0))
        assert np.prod(2 * half) <= aabb_volume * (1 + 1e-6)


def test_palm_hitting_the_table_collides():
    scene = CollisionScene([], Table(np.eye(4)))
    checker = MeshCollisionChecker(scene)
    # approach up from below: the palm spans z in (t - 0.03, t - 0.02), the fingers start above it
    assert checker.check(one_grasp(BOTTOM_UP, (0, 0, 0.025), 0.05, 0.02)).collision.tolist() == [True]
    assert checker.check(one_grasp(BOTTOM_UP, (0, 0, 0.03 + 1e-6), 0.05, 0.02)).collision.tolist() == [False]
    assert checker.check(one_grasp(BOTTOM_UP, (0, 0, 0.03 - 1e-6), 0.05, 0.02)).collision.tolist() == [True]
    # top-down just above the table: the fingertips (lowest point) at z = t - depth
    assert checker.check(one_grasp(TOP_DOWN, (0, 0, 0.02 + 1e-6), 0.05, 0.02)).collision.tolist() == [False]
    assert checker.check(one_grasp(TOP_DOWN, (0, 0, 0.02 - 1e-6), 0.05, 0.02)).collision.tolist() == [True]


def test_finite_table_has_edges():
    finite = CollisionScene([], Table(np.eye(4), size=(1.0, 1.0, 0.05)))
    infinite = CollisionScene([], Table(np.eye(4)))
    beyond_edge = one_grasp(BOTTOM_UP, (0.6, 0.0, 0.0), 0.05, 0.02)
    below_slab = one_grasp(BOTTOM_UP, (0.0, 0.0, -0.1), 0.05, 0.02)
    in_slab = one_grasp(BOTTOM_UP, (0.0, 0.0, 0.0), 0.05, 0.02)
    batch = Grasps6D.concatenate([beyond_edge, below_slab, in_slab])
    assert MeshCollisionChecker(finite).check(batch).collision.tolist() == [False, False, True]
    assert MeshCollisionChecker(infinite).check(batch).collision.tolist() == [True, True, True]


def test_approach_sweep_catches_only_what_is_behind_the_palm():
    # top-down grasp at t = (0, 0, 0.1): palm z in (0.12, 0.13), sweep z in (0.13, 0.18)
    cube = trimesh.creation.box([0.01, 0.01, 0.01])
    scene = CollisionScene([posed(cube, translation(0, 0, 0.16))])
    grasp = one_grasp(TOP_DOWN, (0, 0, 0.1), 0.05, 0.02)
    without = MeshCollisionChecker(scene).check(grasp)
    with_sweep = MeshCollisionChecker(scene, approach_sweep=True).check(grasp)
    assert without.collision.tolist() == [False]
    assert with_sweep.collision.tolist() == [True]
    assert without.empty.tolist() == [True] and with_sweep.empty.tolist() == [True]


def test_mesh_empty_batch_and_empty_scene(box_scene):
    result = MeshCollisionChecker(box_scene).check(Grasps6D.empty())
    assert result.collision.shape == (0,) and result.empty.shape == (0,) and result.ok.shape == (0,)
    assert result.collision.dtype == bool
    nothing = MeshCollisionChecker(CollisionScene([])).check(one_grasp(TOP_DOWN, (0, 0, 0), 0.05, 0.02))
    assert nothing.collision.tolist() == [False] and nothing.empty.tolist() == [True]


def test_mesh_bad_inputs(box_scene):
    with pytest.raises(GeometryError, match="CollisionScene"):
        MeshCollisionChecker([box_scene.meshes[0]])  # type: ignore[arg-type]
    with pytest.raises(GeometryError, match="GripperSpec"):
        MeshCollisionChecker(box_scene, gripper={"finger_height": 0.02})  # type: ignore[arg-type]
    checker = MeshCollisionChecker(box_scene)
    with pytest.raises(GraspArrayError, match="Grasps6D"):
        checker.check(np.zeros((3, 17)))  # type: ignore[arg-type]


def test_open_mesh_logs_a_warning(caplog):
    open_box = trimesh.creation.box([0.1, 0.1, 0.1])
    mesh = PosedMesh(open_box.vertices, open_box.faces[:-1], np.eye(4), object_id=7)
    with caplog.at_level("WARNING", logger="graspnet_planar.scoring.collision"):
        MeshCollisionChecker(CollisionScene([mesh]))
    assert "object 7 is not watertight" in caplog.text


def test_results_are_read_only_and_typed(box_scene):
    result = MeshCollisionChecker(box_scene).check(one_grasp(TOP_DOWN, (0, 0, 0.08), 0.06, 0.03))
    assert isinstance(result, CollisionResult)
    with pytest.raises(ValueError):
        result.collision[0] = True
    with pytest.raises(GraspArrayError):
        CollisionResult(np.zeros(2, bool), np.zeros(3, bool))


def test_both_backends_are_collision_checkers(box_scene):
    assert isinstance(MeshCollisionChecker(box_scene), CollisionChecker)
    assert isinstance(PointCollisionChecker(np.zeros((1, 3))), CollisionChecker)


def test_quaternions_match_fcl(rng):
    from graspnet_planar.geometry.rotations import matrix_to_quaternion

    rotations = random_rotations(rng, 200)
    # include the branches of Shepperd's method: near-identity and half-turns about each axis
    rotations[:4] = [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]
    quats = matrix_to_quaternion(rotations)
    obj = fcl.CollisionObject(fcl.Box(1, 1, 1), fcl.Transform())
    for r, q in zip(rotations, quats, strict=True):
        obj.setQuatRotation(q.tolist())
        np.testing.assert_allclose(obj.getRotation(), r, atol=1e-12)


def test_box_box_separating_axis_test_matches_fcl(rng):
    from graspnet_planar.scoring.collision.mesh import _boxes_touch_box

    n = 400
    rotations = random_rotations(rng, n)
    centers = rng.uniform(-0.15, 0.15, (n, 3))
    halves = rng.uniform(0.005, 0.05, (n, 3))
    pose = np.eye(4)
    pose[:3, :3] = random_rotations(rng, 1)[0]
    pose[:3, 3] = (0.01, -0.02, 0.03)
    fixed_half = np.array([0.1, 0.05, 0.02])
    got = _boxes_touch_box(centers, rotations, halves, pose, fixed_half)
    fixed = fcl.CollisionObject(fcl.Box(*(2 * fixed_half)), fcl.Transform(pose[:3, :3], pose[:3, 3]))
    want = [
        fcl.collide(fcl.CollisionObject(fcl.Box(*(2 * h)), fcl.Transform(r, c)), fixed) > 0
        for c, r, h in zip(centers, rotations, halves, strict=True)
    ]
    assert np.array_equal(got, want)
    assert 0.1 < got.mean() < 0.9


def test_importing_the_module_does_not_import_fcl_or_open3d():
    code = (
        "import sys, graspnet_planar, graspnet_planar.scoring.collision; "
        "print('fcl' in sys.modules, 'open3d' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


# ---------------------------------------------------------------------------------------------
# point backend


@pytest.mark.parametrize("exhaustive", [False, True])
def test_points_match_scalar_reference(rng, exhaustive):
    grasps = Grasps6D(
        rotation=random_rotations(rng, 120),
        translation=rng.uniform(-0.03, 0.03, (120, 3)),
        width=rng.uniform(0.0, 0.1, 120),
        depth=rng.choice([0.01, 0.02, 0.03, 0.04], 120),
    )
    points = rng.uniform(-0.1, 0.1, (600, 3))
    for sweep in (False, True):
        checker = PointCollisionChecker(
            points, approach_sweep=sweep, empty_threshold=2, chunk_size=17, exhaustive=exhaustive
        )
        got = checker.check(grasps)
        want = reference_points_check(points, grasps, approach_sweep=sweep, empty_threshold=2)
        assert np.array_equal(got.collision, want.collision)
        assert np.array_equal(got.empty, want.empty)
        assert 0.2 < got.collision.mean() < 1.0 and got.empty.any() and (~got.empty).any()


def axis_aligned(width, depth) -> Grasps6D:
    """Gripper frame = scene frame: (p − t) @ R is p itself, so boundary values are exact."""
    return one_grasp(np.eye(3), (0, 0, 0), width, depth)


@pytest.mark.parametrize(
    ("point", "collision", "inner"),
    [
        ((0.01, 0.0, 0.0), False, True),  # between the fingers
        ((0.01, 0.025, 0.0), False, True),  # y = w/2: inner (≤), not the right finger (>)
        ((0.01, -0.025, 0.0), False, True),  # y = −w/2: inner (≥), not the left finger (<)
        ((0.01, 0.03, 0.0), True, False),  # inside the right finger
        ((0.01, -0.03, 0.0), True, False),  # inside the left finger
        ((0.01, 0.035, 0.0), False, False),  # y = w/2 + thickness: outside (strict)
        ((0.01, 0.0, 0.01), False, False),  # z = height/2: outside every region (strict)
        ((0.01, 0.03, -0.01), False, False),  # z = −height/2, in a finger's y range
        ((0.03, 0.0, 0.0), False, False),  # x = depth: past the fingertips (strict)
        ((0.03, 0.03, 0.0), False, False),  # x = depth in a finger's y range
        ((-0.02, 0.0, 0.0), False, False),  # x = −base: neither inner nor palm (both strict)
        ((-0.02, 0.03, 0.0), False, False),  # x = −base in a finger's y range: not a finger
        ((-0.025, 0.0, 0.0), True, False),  # inside the palm
        ((-0.025, 0.034, 0.0), True, False),  # palm reaches to w/2 + thickness
        ((-0.03, 0.0, 0.0), False, False),  # x = −(base + palm): behind the palm (strict)
        ((-0.05, 0.0, 0.0), False, False),  # in the approach sweep, which is off
    ],
)
def test_points_boundaries_follow_graspnetapi(point, collision, inner):
    for exhaustive in (False, True):
        checker = PointCollisionChecker(np.array([point]), empty_threshold=1, exhaustive=exhaustive)
        result = checker.check(axis_aligned(0.05, 0.03))
        assert result.collision.tolist() == [collision]
        assert result.empty.tolist() == [not inner]
    want = reference_points_check(np.array([point]), axis_aligned(0.05, 0.03), empty_threshold=1)
    assert want.collision.tolist() == [collision] and want.empty.tolist() == [not inner]


def test_points_uses_gripper_height_not_the_grasp_height():
    grasp = one_grasp(np.eye(3), (0, 0, 0), 0.05, 0.03).replace(height=[0.2])
    checker = PointCollisionChecker(np.array([[0.01, 0.03, 0.05]]))  # z beyond 0.01, within 0.1
    assert checker.check(grasp).collision.tolist() == [False]
    tall = PointCollisionChecker(np.array([[0.01, 0.03, 0.05]]), GripperSpec(finger_height=0.2))
    assert tall.check(grasp).collision.tolist() == [True]


def test_points_empty_threshold_counts_inner_points():
    inner = np.column_stack([np.linspace(0.0, 0.02, 10), np.zeros(10), np.zeros(10)])
    grasp = axis_aligned(0.05, 0.03)
    assert PointCollisionChecker(inner, empty_threshold=10).check(grasp).empty.tolist() == [False]
    assert PointCollisionChecker(inner[:9], empty_threshold=10).check(grasp).empty.tolist() == [True]
    assert PointCollisionChecker(inner[:0], empty_threshold=0).check(grasp).empty.tolist() == [False]


@pytest.mark.parametrize("exhaustive", [False, True])
def test_points_sweep_only_when_enabled(exhaustive):
    behind = np.array([[-0.05, 0.0, 0.0]])
    plain = PointCollisionChecker(behind, exhaustive=exhaustive).check(axis_aligned(0.05, 0.03))
    assert plain.collision.tolist() == [False]
    swept = PointCollisionChecker(behind, approach_sweep=True, exhaustive=exhaustive).check(axis_aligned(0.05, 0.03))
    assert swept.collision.tolist() == [True]


def test_points_exhaustive_equals_tree_on_near_ties(rng):
    """Points on the region boundaries (to the last bit) and grasps sharing them: the exhaustive
    pairs and the KD-tree candidates give the same counts."""
    grasps = Grasps6D(
        rotation=np.repeat(random_rotations(rng, 30), 2, axis=0),
        translation=np.repeat(rng.uniform(-0.2, 0.2, (30, 3)), 2, axis=0),
        width=np.tile([0.05, 0.05 + 1e-17], 30),
        depth=rng.choice([0.01, 0.02, 0.03], 60),
    )
    local = np.stack(np.meshgrid([-0.03, -0.02, 0.0, 0.01, 0.02, 0.03], [-0.035, -0.025, 0.0, 0.025, 0.035],
                                 [-0.01, 0.0, 0.01], indexing="ij"), axis=-1).reshape(-1, 3)  # fmt: skip
    points = np.concatenate([(local @ grasps.rotation[i].T) + grasps.translation[i] for i in range(0, 60, 7)])
    points = np.concatenate([points, rng.uniform(-0.25, 0.25, (3000, 3))])
    for sweep in (False, True):
        tree = PointCollisionChecker(points, approach_sweep=sweep, empty_threshold=3).check(grasps)
        every = PointCollisionChecker(points, approach_sweep=sweep, empty_threshold=3, exhaustive=True).check(grasps)
        assert np.array_equal(tree.collision, every.collision) and np.array_equal(tree.empty, every.empty)
        assert tree.collision.any() and (~tree.collision).any() and (~tree.empty).any()


def test_points_chunking_is_invisible(rng):
    grasps = Grasps6D(
        rotation=random_rotations(rng, 300),
        translation=rng.uniform(-0.05, 0.05, (300, 3)),
        width=rng.uniform(0.0, 0.1, 300),
        depth=rng.choice([0.01, 0.04], 300),
    )
    points = rng.uniform(-0.1, 0.1, (3000, 3))
    a = PointCollisionChecker(points, chunk_size=1).check(grasps)
    b = PointCollisionChecker(points, chunk_size=10_000).check(grasps)
    assert np.array_equal(a.collision, b.collision) and np.array_equal(a.empty, b.empty)


def test_points_empty_inputs():
    checker = PointCollisionChecker(np.zeros((0, 3)))
    result = checker.check(axis_aligned(0.05, 0.03))
    assert result.collision.tolist() == [False] and result.empty.tolist() == [True]
    none = PointCollisionChecker(np.zeros((5, 3))).check(Grasps6D.empty())
    assert none.collision.shape == (0,) and none.empty.shape == (0,)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"points": np.zeros((4, 2))}, "shape"),
        ({"points": np.array([[0.0, np.nan, 0.0]])}, "NaN"),
        ({"points": np.zeros((4, 3)), "empty_threshold": -1}, "empty_threshold"),
        ({"points": np.zeros((4, 3)), "empty_threshold": 2.5}, "empty_threshold"),
        ({"points": np.zeros((4, 3)), "chunk_size": 0}, "chunk_size"),
        ({"points": np.zeros((4, 3)), "gripper": "default"}, "GripperSpec"),
    ],
)
def test_points_bad_inputs(kwargs, match):
    with pytest.raises(GeometryError, match=match):
        PointCollisionChecker(**kwargs)


def test_points_check_rejects_non_grasps():
    with pytest.raises(GraspArrayError):
        PointCollisionChecker(np.zeros((2, 3))).check([[0.0] * 17])  # type: ignore[arg-type]


def test_table_slab_matches_graspnetapi_layout():
    slab = table_slab_points()  # graspnetAPI: create_table_points(1, 1, 0.05, -0.5, -0.5, -0.05, 0.008)
    assert slab.shape == (125 * 125 * 6, 3)
    xs, ys, zs = np.linspace(0, 1, 125) - 0.5, np.linspace(0, 1, 125) - 0.5, np.linspace(0, 0.05, 6) - 0.05
    gx, gy, gz = np.meshgrid(xs, ys, zs, indexing="xy")
    np.testing.assert_array_equal(slab, np.stack([gx, gy, gz], axis=-1).reshape(-1, 3))
    assert slab[:, 2].max() == 0.0 and slab[:, 2].min() == pytest.approx(-0.05)
    # z fastest, then x, then y
    np.testing.assert_allclose(slab[1] - slab[0], (0, 0, 0.01))
    np.testing.assert_allclose(slab[6] - slab[0], (1 / 124, 0, 0))
    np.testing.assert_allclose(slab[6 * 125] - slab[0], (0, 1 / 124, 0))
    pose = scene_table_pose()
    np.testing.assert_allclose(table_slab_points(pose=pose), slab @ pose[:3, :3].T + pose[:3, 3])
    with pytest.raises(GeometryError):
        table_slab_points(grid_size=0.0)


def test_voxel_down_sample_matches_open3d(rng):
    o3d = pytest.importorskip("open3d")
    points = rng.normal(0.0, 0.05, (5000, 3))
    ours = voxel_down_sample(points, 0.008)
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points)
    theirs = np.asarray(cloud.voxel_down_sample(0.008).points)
    assert ours.shape == theirs.shape
    np.testing.assert_allclose(ours[np.lexsort(ours.T)], theirs[np.lexsort(theirs.T)], rtol=0, atol=1e-15)
    assert voxel_down_sample(np.zeros((0, 3)), 0.01).shape == (0, 3)


def _voxel_down_sample_loop(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Obviously correct: group the points by voxel in a dict, average, sort by voxel index."""
    origin = points.min(axis=0) - voxel_size * 0.5
    groups: dict[tuple[int, ...], list[np.ndarray]] = {}
    for p in points:
        groups.setdefault(tuple(int(i) for i in np.floor((p - origin) / voxel_size)), []).append(p)
    return np.array([np.sum(groups[k], axis=0) / len(groups[k]) for k in sorted(groups)])


def test_voxel_down_sample_equals_a_loop_and_is_ordered_by_voxel(rng):
    points = rng.uniform(-0.3, 0.3, (4000, 3)) + np.array([0.0, 0.0, 0.6])
    for size in (0.01, 0.037, 0.2):
        np.testing.assert_allclose(voxel_down_sample(points, size), _voxel_down_sample_loop(points, size),
                                   rtol=0, atol=1e-15)  # fmt: skip
    # a cloud so spread out that packed voxel keys would overflow int64 takes the row-sorting path
    far = np.array([[0.0, 0.0, 0.0], [1e7, 1e7, 1e7], [1e7, 1e7, 1e7 + 1e-4], [5.0, -3.0, 2.0]])
    np.testing.assert_allclose(voxel_down_sample(far, 1e-3), _voxel_down_sample_loop(far, 1e-3), rtol=0, atol=1e-9)
    with pytest.raises(GeometryError):
        voxel_down_sample(points, 0.0)


def test_from_scene_builds_voxelised_objects_and_the_slab(mixed_scene):
    checker = PointCollisionChecker.from_scene(mixed_scene)
    no_table = PointCollisionChecker.from_scene(mixed_scene, table_points=False)
    assert checker.points.shape[0] == no_table.points.shape[0] + 125 * 125 * 6
    pts = no_table.points
    # object points lie on the surfaces (within a voxel) and are ~one per occupied voxel
    for mesh in mixed_scene.meshes:
        local = (pts - mesh.pose[:3, 3]) @ mesh.pose[:3, :3]
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        near = np.all((local > lo - 0.008) & (local < hi + 0.008), axis=1)
        assert near.sum() > 50
    # the slab sits below the table top, in the table's frame
    table = mixed_scene.table
    heights = (checker.points[no_table.points.shape[0] :] - table.pose[:3, 3]) @ table.normal
    assert heights.max() == pytest.approx(0.0, abs=1e-12) and heights.min() == pytest.approx(-0.05)
    # deterministic for a seed
    again = PointCollisionChecker.from_scene(mixed_scene, rng=0)
    np.testing.assert_array_equal(again.points, checker.points)


def test_points_from_scene_agrees_with_mesh_on_clear_cases(box_scene):
    points = PointCollisionChecker.from_scene(box_scene)
    mesh = MeshCollisionChecker(box_scene)
    grasps = Grasps6D.concatenate(
        [
            one_grasp(TOP_DOWN, (0, 0, 0.08), 0.06, 0.03),  # ok
            one_grasp(TOP_DOWN, (0, 0, 0.08), 0.03, 0.03),  # finger through a wall
            one_grasp(TOP_DOWN, (0.5, 0.5, 0.3), 0.05, 0.02),  # free space
        ]
    )
    for result in (points.check(grasps), mesh.check(grasps)):
        assert result.collision.tolist() == [False, True, False]
        assert result.empty.tolist() == [False, False, True]
