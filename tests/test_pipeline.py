"""Pipeline stages: hand-computed cases and slow reference loops."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from helpers import random_grasps

from graspnet_planar import CameraIntrinsics, Grasps6D, PlanarGrasps
from graspnet_planar.config import RefineConfig, RescoreConfig
from graspnet_planar.pipeline import SceneGeometry, refine, reorient, rescore, select_grasps, select_views


def camera_at_tilt(deg: float) -> np.ndarray:
    """Camera → table pose looking down, tilted by ``deg`` about the table's x axis."""
    a = np.radians(deg)
    down = np.diag([1.0, -1.0, -1.0])
    tilt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    pose = np.eye(4)
    pose[:3, :3] = tilt @ down
    pose[:3, 3] = [0, 0, 0.5]
    return pose


def test_select_views():
    poses = np.stack([camera_at_tilt(d) for d in (0.0, 10.0, 14.9, 15.1, 30.0, 3.0)])
    assert select_views(poses, 15.0).tolist() == [0, 1, 2, 5]


def test_select_grasps_matches_loop(rng):
    g = random_grasps(rng, 500)
    axis = np.array([0.2, -0.1, 0.97])
    out = select_grasps(g, axis, 30.0)
    unit = axis / np.linalg.norm(axis)
    expected = [i for i in range(len(g)) if np.degrees(np.arccos(np.clip(g.rotation[i][:, 0] @ unit, -1, 1))) <= 30.0]
    assert out.source_index.tolist() == expected
    assert len(select_grasps(Grasps6D.empty(), axis, 30.0)) == 0


def test_reorient_hand_computed():
    # approach tilted 20° from -z toward +x; closing axis along +y
    a = np.radians(20)
    approach = np.array([np.sin(a), 0, -np.cos(a)])
    closing = np.array([0.0, 1.0, 0.0])
    rot = np.stack([approach, closing, np.cross(approach, closing)], axis=1)
    g = Grasps6D(rotation=rot[None], translation=[[0.1, 0.2, 0.3]], width=[0.05], depth=[0.03])
    out = reorient(g, [0, 0, -1.0])
    np.testing.assert_allclose(out.approach_axis[0], [0, 0, -1])
    np.testing.assert_allclose(out.closing_axis[0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(out.fingertip_center, g.fingertip_center, atol=1e-12)  # kept
    np.testing.assert_allclose(out.translation[0], g.fingertip_center[0] + [0, 0, 0.03], atol=1e-12)
    assert out.width[0] == 0.05 and out.depth[0] == 0.03
    # a closing axis with a component along the camera axis is projected
    tilted = np.array([0, np.cos(0.3), np.sin(0.3)])
    app2 = np.cross(tilted, [1.0, 0, 0])
    rot2 = np.stack([app2, tilted, np.cross(app2, tilted)], axis=1)
    g2 = Grasps6D(rotation=rot2[None], translation=[[0, 0, 0.0]], width=[0.05], depth=[0.02])
    np.testing.assert_allclose(reorient(g2, [0, 0, -1.0]).closing_axis[0], [0, 1, 0], atol=1e-12)


def test_reorient_random_is_top_down_and_keeps_fingertips(rng):
    g = random_grasps(rng, 300)
    axis = np.array([0.0, 0.0, 1.0])
    out = reorient(select_grasps(g, axis, 60), axis)
    np.testing.assert_allclose(out.approach_axis, np.broadcast_to(axis, (len(out), 3)), atol=1e-12)
    kept = {int(i): k for k, i in enumerate(out.source_index)}
    for i, k in kept.items():
        np.testing.assert_allclose(out.fingertip_center[k], g.fingertip_center[i], atol=1e-12)


@pytest.fixture(scope="module")
def box_scene():
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.06))
    pose = np.eye(4)
    pose[2, 3] = 0.03  # resting on the table
    return SceneGeometry([5], [(box.vertices, box.faces)], pose[None])


def test_rescore_box(box_scene):
    down = np.stack([[0, 0, -1.0], [1.0, 0, 0], [0, -1.0, 0]], axis=1)  # approach -z, closing +x
    g = Grasps6D(
        rotation=np.repeat(down[None], 4, axis=0),
        # good; too narrow (finger through the box); free space; fingertips below the table top
        translation=[[0, 0, 0.08], [0, 0, 0.08], [0.3, 0.3, 0.08], [0, 0, 0.025]],
        width=[0.06, 0.03, 0.06, 0.06],
        depth=[0.03, 0.03, 0.03, 0.03],
        object_id=[5, 5, 5, 5],
        source_index=[0, 1, 2, 3],
    )
    out = rescore(g, box_scene, RescoreConfig())
    assert out.source_index.tolist() == [0]
    assert out.friction_coefficient.tolist() == [0.2]
    assert out.score[0] == pytest.approx(0.9)


def planar(n, rng, score=None):
    return PlanarGrasps(u=rng.uniform(100, 200, n), v=rng.uniform(100, 200, n), d=np.full(n, 0.52), w=np.full(n, 50.0),
                        h=np.full(n, 20.0), theta=rng.uniform(-1, 1, n),
                        score=rng.uniform(0, 1, n) if score is None else score)  # fmt: skip


def test_refine_depth_sanity_top_fraction_nms(rng):
    cam = CameraIntrinsics(fx=500, fy=500, cx=160, cy=160, width=320, height=320)
    depth = np.full((320, 320), 500, dtype=np.uint16)
    depth[:, 150:] = 0  # no reading on the right
    p = PlanarGrasps(
        u=[100.0, 100.5, 100.0, 160.0, 40.0, 40.0], v=[100.0, 100.0, 100.0, 100.0, 40.0, 40.0],
        d=[0.52, 0.52, 0.52, 0.52, 0.60, 0.49], w=[50.0] * 6, h=[20.0] * 6,
        theta=[0.0, 0.05, 1.0, 0.0, 0.0, 0.0], score=[0.9, 0.8, 0.7, 0.95, 0.99, 0.98],
    )  # fmt: skip
    cfg = RefineConfig(enabled=True, top_fraction=1.0, nms_distance=0.02, nms_angle_deg=10.0)
    out = refine(p, depth, cam, cfg)
    # row 3: no depth; row 4: 10 cm below the surface; row 5: 1 cm above it; row 1: NMS'd by row 0
    # (0.5 px apart, 2.9° apart); row 2 survives (57° from row 0)
    assert out.u.tolist() == [100.0, 100.0] and out.theta.tolist() == [0.0, 1.0]
    top = refine(planar(40, rng), np.full((320, 320), 500, dtype=np.uint16), cam,
                 RefineConfig(enabled=True, top_fraction=0.25, nms_distance=0.0))  # fmt: skip
    assert len(top) == 10
    assert len(refine(PlanarGrasps.empty(), depth, cam, cfg)) == 0


def test_in_image_keeps_centres_inside():
    from graspnet_planar.pipeline import in_image

    cam = CameraIntrinsics(fx=500, fy=500, cx=160, cy=120, width=320, height=240)
    p = PlanarGrasps(u=[-0.6, -0.5, 319.4, 319.5, 10.0], v=[5.0, 5.0, 5.0, 5.0, 239.6], d=[0.5] * 5, w=[10.0] * 5,
                     h=[5.0] * 5, theta=[0.0] * 5)  # fmt: skip
    assert in_image(p, cam).u.tolist() == [-0.5, 319.4]
