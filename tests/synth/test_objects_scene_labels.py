"""Synthetic objects, scene layout, camera arcs and dense labels."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspnet_planar import Grasps6D, SourceDataError
from graspnet_planar.geometry.views import camera_tilt_deg, fibonacci_views, viewpoint_rotations
from graspnet_planar.scoring.collision import MeshCollisionChecker
from graspnet_planar.scoring.force_closure import ForceClosure, MeshContactFinder
from graspnet_planar.scoring.scene import CollisionScene, PosedMesh
from graspnet_planar.synth.labels import LabelConfig, object_grasp_labels
from graspnet_planar.synth.objects import FAMILIES, load_mesh_folder, procedural_objects
from graspnet_planar.synth.scene import camera_trajectory, compose_scene, meshes_overlap


@pytest.fixture(scope="module")
def objects():
    return procedural_objects(len(FAMILIES), seed=1)


def test_procedural_set(objects):
    assert len(objects) == len(FAMILIES)
    for obj in objects:
        mesh = trimesh.Trimesh(obj.vertices, obj.faces, process=False)
        assert mesh.is_watertight, obj.name
        assert mesh.volume > 0, obj.name  # outward winding
        assert 0.03 <= obj.extents.max() <= 0.2, (obj.name, obj.extents)
        np.testing.assert_allclose((obj.vertices.max(0) + obj.vertices.min(0)) / 2, 0, atol=1e-12)
    # object i does not depend on how many objects were asked for
    again = procedural_objects(3, seed=1)
    np.testing.assert_array_equal(again[2].vertices, objects[2].vertices)
    # non-convex families are really non-convex
    mug = objects[FAMILIES.index("mug")]
    hull = trimesh.Trimesh(mug.vertices, mug.faces).convex_hull
    assert trimesh.Trimesh(mug.vertices, mug.faces).volume < 0.8 * hull.volume


def test_user_meshes(tmp_path):
    mm = tmp_path / "mm"
    mm.mkdir()
    trimesh.creation.box(extents=(40, 50, 60)).export(mm / "a_box.stl")  # millimetres
    with pytest.raises(SourceDataError, match=r"a_box.stl: largest extent 60 m .*--scale"):
        load_mesh_folder(mm)
    objs = load_mesh_folder(mm, scale=0.001)
    np.testing.assert_allclose(sorted(objs[0].extents), [0.04, 0.05, 0.06])
    holed = tmp_path / "holed"
    holed.mkdir()
    open_mesh = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    open_mesh.update_faces(np.arange(len(open_mesh.faces) - 1))
    open_mesh.export(holed / "b_open.obj")
    with pytest.raises(SourceDataError, match=r"b_open.obj: mesh is not watertight"):
        load_mesh_folder(holed)
    (holed / "b_open.obj").write_text("this is not a mesh")
    with pytest.raises(SourceDataError, match="b_open.obj"):
        load_mesh_folder(holed)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SourceDataError, match="no .obj/.stl/.ply meshes"):
        load_mesh_folder(empty)
    with pytest.raises(SourceDataError, match="models folder does not exist"):
        load_mesh_folder(tmp_path / "missing")


def test_scene_layout_rests_without_overlap(objects):
    chosen = objects[:6]
    layout = compose_scene(chosen, list(range(6)), np.random.default_rng(4))
    assert layout.object_ids == tuple(range(6))
    for obj, pose in zip(chosen, layout.poses, strict=True):
        z = (obj.vertices @ pose[:3, :3].T + pose[:3, 3])[:, 2]
        assert z.min() == pytest.approx(0.0, abs=1e-9), obj.name
    for i in range(6):
        for j in range(i + 1, 6):
            assert not meshes_overlap(chosen[i], layout.poses[i], chosen[j], layout.poses[j])
    # the overlap test itself can fail: two boxes in the same spot, one box inside another
    box = objects[0]
    assert meshes_overlap(box, np.eye(4), box, np.eye(4))
    small = procedural_objects(1, seed=1)[0]
    inner = np.eye(4)
    assert meshes_overlap(box, inner, type(small)(small.name, small.vertices * 0.2, small.faces, small.color), inner)


def test_camera_trajectory():
    poses = camera_trajectory(256)
    assert poses.shape == (256, 4, 4)
    rot = poses[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", rot, rot), np.broadcast_to(np.eye(3), (256, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0)
    tilt = camera_tilt_deg(poses)
    assert tilt[0] == pytest.approx(0.0, abs=1e-9)
    assert 0.4 <= np.mean(tilt < 15.0) <= 0.5
    # every camera looks at the target and sits above the table
    target = np.array([0.0, 0.0, 0.02])
    to_target = target - poses[:, :3, 3]
    to_target /= np.linalg.norm(to_target, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("ni,ni->n", to_target, poses[:, :3, 2]), 1.0, atol=1e-12)
    assert np.all(poses[:, 2, 3] > 0.3)


def test_labels_match_a_slow_per_slot_evaluation(objects):
    obj = objects[FAMILIES.index("cylinder")]
    labels = object_grasp_labels(obj, np.random.default_rng(0), LabelConfig("tiny"))
    n = len(labels.points)
    assert n >= 5
    assert labels.offsets.shape == (n, 300, 12, 4, 3)
    assert (labels.scores > 0).any() and (labels.scores == -1).any()
    views = fibonacci_views()
    fc = ForceClosure(MeshContactFinder(obj.vertices, obj.faces))
    checker = MeshCollisionChecker(CollisionScene([PosedMesh(obj.vertices, obj.faces, np.eye(4))]))
    rng = np.random.default_rng(1)
    positives = np.argwhere(labels.scores > 0)
    slots = np.concatenate([positives[rng.choice(len(positives), 40)], np.argwhere(labels.scores <= 0)[:20]])
    for p, v, a, d in slots:
        angle, depth, width = labels.offsets[p, v, a, d]
        assert angle == pytest.approx(a * np.pi / 12) and depth == pytest.approx((d + 1) * 0.01)
        rot = viewpoint_rotations(-views[v][None], [a * np.pi / 12])[0]
        probe = Grasps6D(rotation=rot[None], translation=labels.points[p][None].astype(float), width=[0.1],
                         depth=[(d + 1) * 0.01])  # fmt: skip
        res = fc.evaluate(probe)
        mu = labels.scores[p, v, a, d]
        if mu > 0:
            gap = np.linalg.norm(res.contacts.points[0, 1] - res.contacts.points[0, 0])
            assert width == pytest.approx(gap + 0.01, abs=1e-5)
            assert res.score[0] == pytest.approx(float(mu))
            hit = checker.check(probe.replace(width=[float(width)])).collision[0]
            assert labels.collision[p, v, a, d] == hit
        else:
            # failed slots: no two contacts, too wide for the gripper, or not in force closure
            gap = np.linalg.norm(res.contacts.points[0, 1] - res.contacts.points[0, 0])
            assert (not res.contacts.found[0]) or gap + 0.01 > 0.1 or res.score[0] == -1
            assert not labels.collision[p, v, a, d]
