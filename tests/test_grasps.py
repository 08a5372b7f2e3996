from __future__ import annotations

import numpy as np
import pytest
from helpers import random_grasps, random_rotations

from graspnet_planar import (
    GraspArrayError,
    GraspnetPlanarError,
    Grasps6D,
    GripperSpec,
    NonFiniteError,
    PlanarGrasps,
    RotationError,
)
from graspnet_planar.grasps import canonical_angle


def planar(n: int = 3) -> PlanarGrasps:
    return PlanarGrasps(
        u=np.arange(n) + 100.0, v=np.arange(n) + 50.0, d=np.full(n, 0.5), w=np.full(n, 40.0),
        h=np.full(n, 20.0), theta=np.linspace(-1, 1, n),
    )  # fmt: skip


def test_defaults_and_shapes(rng):
    g = Grasps6D(rotation=np.eye(3)[None], translation=[[0, 0, 0.5]], width=[0.05], depth=[0.02])
    assert len(g) == 1
    assert g.height.tolist() == [GripperSpec().finger_height]
    assert g.score.tolist() == [0.0]
    assert np.isnan(g.friction_coefficient).all()
    assert g.object_id.dtype == np.int64 and g.object_id.tolist() == [-1]
    assert g.source_index.tolist() == [-1]
    np.testing.assert_allclose(g.fingertip_center, [[0.02, 0, 0.5]])


def test_immutable(rng):
    g = random_grasps(rng, 4)
    with pytest.raises(ValueError):
        g.width[0] = 1.0
    with pytest.raises(AttributeError):
        g.width = np.zeros(4)  # type: ignore[misc]
    src = np.full(4, 0.05)
    g2 = g.replace(width=src)
    src[0] = 9.0  # the batch copied its input
    assert g2.width[0] == 0.05


def test_empty_is_safe():
    for cls in (Grasps6D, PlanarGrasps):
        e = cls.empty()
        assert len(e) == 0
        for name, arr in e.fields().items():
            assert arr.shape[0] == 0, name
    e = Grasps6D.empty()
    assert e.rotation.shape == (0, 3, 3) and e.translation.shape == (0, 3)
    assert e.fingertip_center.shape == (0, 3)
    assert len(e[np.zeros(0, dtype=bool)]) == 0
    assert len(Grasps6D.concatenate([])) == 0
    built = Grasps6D(rotation=np.zeros((0, 3, 3)), translation=[], width=[], depth=[])
    assert built.translation.shape == (0, 3) and built.object_id.shape == (0,)


def test_indexing_returns_same_type(rng):
    g = random_grasps(rng, 10)
    assert isinstance(g[3], Grasps6D) and len(g[3]) == 1
    assert g[-1].source_index.tolist() == [9]
    assert g[2:5].source_index.tolist() == [2, 3, 4]
    mask = g.width > 0.05
    assert g[mask].source_index.tolist() == np.flatnonzero(mask).tolist()
    assert g[[7, 1]].source_index.tolist() == [7, 1]
    with pytest.raises(IndexError):
        g[10]
    with pytest.raises(IndexError):
        g[np.ones(3, dtype=bool)]


def test_concatenate_and_equality(rng):
    g = random_grasps(rng, 6)
    joined = Grasps6D.concatenate([g[:2], g[2:]])
    assert joined == g
    assert not (joined == g.replace(score=g.score + 1))
    with pytest.raises(GraspArrayError):
        Grasps6D.concatenate([g, planar()])  # type: ignore[list-item]


def test_bad_shapes():
    with pytest.raises(GraspArrayError, match="rotation must have shape"):
        Grasps6D(rotation=np.eye(3), translation=[[0, 0, 0]], width=[0.05], depth=[0.02])
    with pytest.raises(GraspArrayError, match="differ in length"):
        Grasps6D(rotation=np.eye(3)[None], translation=[[0, 0, 0]], width=[0.05, 0.06], depth=[0.02])
    with pytest.raises(GraspArrayError, match="differ in length"):
        PlanarGrasps(u=[1, 2], v=[1], d=[1], w=[1], h=[1], theta=[0])


def test_non_finite_and_negative():
    with pytest.raises(NonFiniteError, match="translation"):
        Grasps6D(rotation=np.eye(3)[None], translation=[[0, np.nan, 0]], width=[0.05], depth=[0.02])
    with pytest.raises(NonFiniteError, match="friction_coefficient"):
        Grasps6D(rotation=np.eye(3)[None], translation=[[0, 0, 0]], width=[0.05], depth=[0.02],
                 friction_coefficient=[np.inf])  # fmt: skip
    with pytest.raises(GraspArrayError, match="width must be non-negative"):
        Grasps6D(rotation=np.eye(3)[None], translation=[[0, 0, 0]], width=[-0.05], depth=[0.02])
    with pytest.raises(GraspArrayError, match="d must be positive"):
        PlanarGrasps(u=[1], v=[1], d=[0.0], w=[1], h=[1], theta=[0])
    # every typed error is catchable as the toolkit's base error and as ValueError
    with pytest.raises(GraspnetPlanarError):
        PlanarGrasps(u=[np.inf], v=[1], d=[1], w=[1], h=[1], theta=[0])


def test_rotations_checked(rng):
    r = random_rotations(rng, 5)
    Grasps6D(rotation=r, translation=np.zeros((5, 3)), width=np.full(5, 0.05), depth=np.full(5, 0.02))
    bad = r.copy()
    bad[3] *= 1.001  # not orthonormal
    with pytest.raises(RotationError, match="rows 3"):
        Grasps6D(rotation=bad, translation=np.zeros((5, 3)), width=np.full(5, 0.05), depth=np.full(5, 0.02))
    mirror = r.copy()
    mirror[1, :, 2] *= -1  # reflection: orthonormal but det = -1
    with pytest.raises(RotationError, match="rows 1"):
        Grasps6D(rotation=mirror, translation=np.zeros((5, 3)), width=np.full(5, 0.05), depth=np.full(5, 0.02))
    # float32 storage is fine
    Grasps6D(
        rotation=r.astype(np.float32), translation=np.zeros((5, 3)), width=np.full(5, 0.05), depth=np.full(5, 0.02)
    )
    # float16 storage is not (graspnetAPI's evaluation would crash on it)
    with pytest.raises(RotationError):
        Grasps6D(rotation=r.astype(np.float16), translation=np.zeros((5, 3)), width=np.full(5, 0.05),
                 depth=np.full(5, 0.02))  # fmt: skip


def test_transformed(rng):
    g = random_grasps(rng, 20)
    t = np.eye(4)
    t[:3, :3] = random_rotations(rng, 1)[0]
    t[:3, 3] = [0.1, -0.2, 0.3]
    moved = g.transformed(t)
    back = moved.transformed(np.linalg.inv(t))
    np.testing.assert_allclose(back.rotation, g.rotation, atol=1e-12)
    np.testing.assert_allclose(back.translation, g.translation, atol=1e-12)
    # the fingertip centre moves like a point
    np.testing.assert_allclose(moved.fingertip_center, g.fingertip_center @ t[:3, :3].T + t[:3, 3], atol=1e-12)


@pytest.mark.parametrize(
    ("theta", "expected"),
    [(0.0, 0.0), (np.pi / 2, -np.pi / 2), (-np.pi / 2, -np.pi / 2), (np.pi, 0.0), (3.0, 3.0 - np.pi),
     (-2.0, -2.0 + np.pi), (1e-17 - np.pi / 2, -np.pi / 2), (7 * np.pi / 4, -np.pi / 4)],
)  # fmt: skip
def test_canonical_angle(theta, expected):
    out = canonical_angle(np.array([theta]))[0]
    assert -np.pi / 2 <= out < np.pi / 2
    assert out == pytest.approx(expected, abs=1e-12)


def test_planar_theta_folded_and_corners():
    p = PlanarGrasps(u=[10.0], v=[20.0], d=[0.5], w=[8.0], h=[2.0], theta=[np.pi])
    assert p.theta[0] == pytest.approx(0.0)
    np.testing.assert_allclose(p.corners()[0], [[6, 19], [14, 19], [14, 21], [6, 21]])
    q = PlanarGrasps(u=[0.0], v=[0.0], d=[0.5], w=[4.0], h=[2.0], theta=[np.pi / 2])  # folded to -π/2
    np.testing.assert_allclose(q.corners()[0], [[-1, 2], [-1, -2], [1, -2], [1, 2]], atol=1e-12)


def test_gripper_boxes():
    spec = GripperSpec()
    boxes = spec.boxes([0.06], [0.03])
    lo = {k: b.center[0] - b.half_extent[0] for k, b in boxes.items()}
    hi = {k: b.center[0] + b.half_extent[0] for k, b in boxes.items()}
    np.testing.assert_allclose(lo["left_finger"], [-0.02, -0.04, -0.01])
    np.testing.assert_allclose(hi["left_finger"], [0.03, -0.03, 0.01])
    np.testing.assert_allclose(lo["right_finger"], [-0.02, 0.03, -0.01])
    np.testing.assert_allclose(hi["right_finger"], [0.03, 0.04, 0.01])
    np.testing.assert_allclose(lo["palm"], [-0.03, -0.04, -0.01])
    np.testing.assert_allclose(hi["palm"], [-0.02, 0.04, 0.01])
    np.testing.assert_allclose(lo["approach_sweep"], [-0.08, -0.04, -0.01])
    np.testing.assert_allclose(hi["approach_sweep"], [-0.03, 0.04, 0.01])
    np.testing.assert_allclose(lo["closing_region"], [-0.02, -0.03, -0.01])
    np.testing.assert_allclose(hi["closing_region"], [0.03, 0.03, 0.01])
    assert spec.boxes([], [])["palm"].center.shape == (0, 3)
    with pytest.raises(GraspArrayError):
        GripperSpec(finger_thickness=-1)
