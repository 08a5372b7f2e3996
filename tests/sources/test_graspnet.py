"""Reader and writer of the GraspNet layout: round trips, errors that name the file."""

from __future__ import annotations

import numpy as np
import pytest

from graspnet_planar import SourceDataError
from graspnet_planar.geometry.rotations import rigid_inverse
from graspnet_planar.sources.graspnet import (
    GraspLabels,
    GraspNetDataset,
    GraspNetWriter,
    label_grasps,
    read_annotation_xml,
    scene_ids,
    write_annotation_xml,
)


def test_splits():
    assert scene_ids("train") == list(range(100))
    assert scene_ids("test_seen")[0] == 100 and scene_ids("test_novel")[-1] == 189
    with pytest.raises(SourceDataError, match="unknown split 'val'"):
        scene_ids("val")


def test_annotation_xml_round_trip(tmp_path, rng):
    from helpers import random_rotations

    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, :3] = random_rotations(rng, 3)
    poses[:, :3, 3] = rng.uniform(-0.3, 0.7, (3, 3))
    write_annotation_xml(tmp_path / "0000.xml", [5, 0, 17], poses)
    ann = read_annotation_xml(tmp_path / "0000.xml")
    assert ann.object_ids.tolist() == [5, 0, 17]
    np.testing.assert_allclose(ann.poses, poses, atol=1e-14)
    (tmp_path / "bad.xml").write_text("<scene><obj><obj_id>x</obj_id></obj></scene>")
    with pytest.raises(SourceDataError, match=r"bad.xml: object 0 is malformed"):
        read_annotation_xml(tmp_path / "bad.xml")
    with pytest.raises(SourceDataError, match="missing.xml: annotation file is missing"):
        read_annotation_xml(tmp_path / "missing.xml")


def test_tree_reads_back(tiny_tree):
    ds = GraspNetDataset(tiny_tree)
    assert ds.scene_ids() == [0, 1]
    ids = ds.object_ids(0)
    assert len(ids) == 3
    for camera in ("realsense", "kinect"):
        assert ds.view_ids(0, camera) == [0, 1, 2, 3]
        k = ds.intrinsics(0, camera)
        assert (k.fx, k.cx) == (k.PRESETS[camera][0], k.PRESETS[camera][2])
        poses = ds.camera_poses(0, camera)
        np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
        rgb, depth, label = ds.rgb(0, camera, 1), ds.depth(0, camera, 1), ds.label(0, camera, 1)
        assert rgb.shape == (720, 1280, 3) and rgb.dtype == np.uint8
        assert depth.shape == (720, 1280) and depth.dtype == np.uint16
        assert set(np.unique(label)) <= {0, *(i + 1 for i in ids)}
        ann = ds.annotation(0, camera, 1)
        assert ann.object_ids.tolist() == ids
        meta = ds.meta(0, camera, 1)
        assert meta["cls_indexes"].ravel().tolist() == [i + 1 for i in ids]
        np.testing.assert_allclose(meta["poses"].transpose(2, 0, 1), ann.poses[:, :3, :4], atol=1e-6)
        # the objects rest on the table: their lowest model point is at the table top
        table = ds.table_pose(0, camera, 1)
        for object_id, pose in zip(ann.object_ids, ann.poses, strict=True):
            pts = ds.model(int(object_id)).points
            in_table = (pts @ pose[:3, :3].T + pose[:3, 3]) @ rigid_inverse(table)[:3, :3].T + rigid_inverse(table)[
                :3, 3
            ]
            assert abs(in_table[:, 2].min()) < 2e-3


def test_view_grasps_are_label_slots(tiny_tree):
    ds = GraspNetDataset(tiny_tree)
    ann = ds.annotation(0, "kinect", 0)
    per_object = list(ds.view_grasps(0, "kinect", 0))
    assert len(per_object) == len(ann.object_ids)
    masks = list(ds.collision_labels(0))
    for object_id, pose, grasps, mask in zip(ann.object_ids, ann.poses, per_object, masks, strict=True):
        labels = ds.grasp_labels(int(object_id))
        mu = labels.scores.reshape(-1)[grasps.source_index]
        assert np.all((mu > 0) & (mu <= 0.4))
        assert not mask.reshape(-1)[grasps.source_index].any()
        np.testing.assert_allclose(grasps.score, 1.1 - mu, atol=1e-6)
        assert np.all(grasps.object_id == object_id)
        # slow path: one slot at a time, by the grid's definition
        from graspnet_planar.geometry.views import fibonacci_views, viewpoint_rotations

        views = fibonacci_views()
        for k in range(0, len(grasps), max(1, len(grasps) // 20)):
            p, v, a, d = np.unravel_index(grasps.source_index[k], labels.scores.shape)
            angle, depth, width = labels.offsets[p, v, a, d]
            r = pose[:3, :3] @ viewpoint_rotations(-views[v][None], [angle])[0]
            np.testing.assert_allclose(grasps.rotation[k], r, atol=1e-6)
            np.testing.assert_allclose(grasps.translation[k], pose[:3, :3] @ labels.points[p] + pose[:3, 3], atol=1e-7)
            assert grasps.width[k] == pytest.approx(width) and grasps.depth[k] == pytest.approx(depth)


def test_writer_round_trip_exact(tmp_path, rng):
    from graspnet_planar.camera import CameraIntrinsics
    from graspnet_planar.scoring.sdf import SignedDistanceField

    w = GraspNetWriter(tmp_path)
    cam = CameraIntrinsics.realsense()
    rgb = rng.integers(0, 256, (720, 1280, 3), dtype=np.uint8)
    depth = rng.integers(0, 65535, (720, 1280), dtype=np.uint16)
    label = rng.integers(0, 4, (720, 1280), dtype=np.uint8)
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[:, :3, 3] = [[0.1, 0.0, 0.5], [-0.1, 0.05, 0.6]]
    w.object_list(3, [2, 7])
    cam_poses = np.tile(np.eye(4), (1, 1, 1))
    w.camera(3, "realsense", cam, cam_poses, np.eye(4))
    w.view(3, "realsense", 0, rgb=rgb, depth=depth, label=label, object_ids=[2, 7], poses=poses, intrinsics=cam)
    n = 2
    labels = GraspLabels(
        points=rng.normal(size=(n, 3)).astype(np.float32),
        offsets=rng.uniform(0, 0.1, (n, 300, 12, 4, 3)).astype(np.float32),
        scores=rng.choice([-1.0, 0.2, 0.4], (n, 300, 12, 4)).astype(np.float32),
        collision=rng.random((n, 300, 12, 4)) < 0.3,
    )
    w.grasp_labels(2, labels)
    w.collision_labels(3, [labels.collision, ~labels.collision])
    sdf = SignedDistanceField(values=rng.normal(size=(4, 5, 6)), origin=np.zeros(3), resolution=0.01)
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]) * 0.05
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    w.model(2, verts, faces, sdf)

    ds = GraspNetDataset(tmp_path)
    assert ds.object_ids(3) == [2, 7]
    np.testing.assert_array_equal(ds.rgb(3, "realsense", 0), rgb)
    np.testing.assert_array_equal(ds.depth(3, "realsense", 0), depth)
    np.testing.assert_array_equal(ds.label(3, "realsense", 0), label)
    np.testing.assert_allclose(ds.annotation(3, "realsense", 0).poses, poses, atol=1e-15)
    back = ds.grasp_labels(2)
    for name in ("points", "offsets", "scores", "collision"):
        np.testing.assert_array_equal(getattr(back, name), getattr(labels, name))
    masks = list(ds.collision_labels(3))
    np.testing.assert_array_equal(masks[1], ~labels.collision)
    model = ds.model(2)
    np.testing.assert_array_equal(model.vertices, verts)
    np.testing.assert_array_equal(model.faces, faces)
    np.testing.assert_array_equal(model.points, verts)
    dense = np.concatenate([verts, verts.mean(axis=0, keepdims=True)])
    w.model(2, verts, faces, sdf, cloud_mesh=(dense, faces))
    np.testing.assert_array_equal(ds.model(2).points, dense)
    np.testing.assert_array_equal(ds.model(2).vertices, verts)
    np.testing.assert_array_equal(ds.model_sdf(2).values, sdf.values)
    # positive labels of a hand-set slot
    one = label_grasps(labels, np.eye(4), 2)
    assert len(one) == int(((labels.scores > 0) & (labels.scores <= 0.4)).sum())


def test_errors_name_the_file(tmp_path, tiny_tree):
    with pytest.raises(SourceDataError, match="not a GraspNet tree"):
        GraspNetDataset(tmp_path)
    ds = GraspNetDataset(tiny_tree)
    with pytest.raises(SourceDataError, match=r"scene_0000/kinect/depth/0099.png: depth image is missing"):
        ds.depth(0, "kinect", 99)
    with pytest.raises(SourceDataError, match="unknown camera 'zed'"):
        ds.rgb(0, "zed", 0)
    with pytest.raises(SourceDataError, match=r"grasp_label/042_labels.npz: grasp labels of object 42 are missing"):
        ds.grasp_labels(42)
    broken = tmp_path / "tree"
    GraspNetWriter(broken)
    (broken / "grasp_label").mkdir()
    (broken / "grasp_label" / "000_labels.npz").write_bytes(b"not a zip")
    with pytest.raises(SourceDataError, match="000_labels.npz: cannot read grasp labels"):
        GraspNetDataset(broken).grasp_labels(0)


def test_same_seed_same_bytes(tmp_path):
    from graspnet_planar.synth.generate import SynthConfig, generate_dataset

    cfg = SynthConfig(scenes=(1,), views=1, objects_per_scene=2, num_objects=2, label_density="tiny", seed=3,
                      cameras=("kinect",))  # fmt: skip
    generate_dataset(tmp_path / "a", cfg, jobs=1)
    generate_dataset(tmp_path / "b", cfg, jobs=2)
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) > 10
    for rel in files_a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
