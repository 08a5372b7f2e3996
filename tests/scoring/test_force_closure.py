"""Force closure with the mesh contact finder: hand-computed cases and a slow reference loop."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspnet_planar import Grasps6D, GripperSpec
from graspnet_planar.scoring.force_closure import ForceClosure, MeshContactFinder


def grasps_closing_along(
    axes: np.ndarray, centers: np.ndarray, width: float | np.ndarray, depth: float = 0.02
) -> Grasps6D:
    """Grasps whose closing axis is given; approach = any unit vector orthogonal to it."""
    axes = np.asarray(axes, dtype=float)
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    helper = np.where(np.abs(axes[:, [1]]) < 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    approach = np.cross(helper, axes)
    approach /= np.linalg.norm(approach, axis=1, keepdims=True)
    rot = np.stack([approach, axes, np.cross(approach, axes)], axis=2)
    n = len(axes)
    return Grasps6D(
        rotation=rot,
        translation=np.asarray(centers, dtype=float) - depth * approach,
        width=np.broadcast_to(width, (n,)),
        depth=np.full(n, depth),
    )


def box_finder(size: float = 0.04) -> MeshContactFinder:
    box = trimesh.creation.box(extents=(size, size, size))
    return MeshContactFinder(box.vertices, box.faces)


@pytest.mark.parametrize(
    ("angle_deg", "grid"),
    [(0, 0.2), (10, 0.2), (20, 0.4), (25, 0.6), (30, 0.6), (35, 0.8)],
)
def test_box_closed_at_angle_to_face_normal(angle_deg, grid):
    a = np.radians(angle_deg)
    g = grasps_closing_along([[np.cos(a), 0.0, np.sin(a)]], [[0.0, 0.0, 0.0]], 0.08)
    res = ForceClosure(box_finder()).evaluate(g)
    assert res.contacts.found.tolist() == [True]
    assert res.critical_friction[0] == pytest.approx(np.tan(a), abs=1e-5)
    assert res.score[0] == grid
    # the contacts lie on the two faces x = ±0.02, normals ±x
    np.testing.assert_allclose(np.sort(res.contacts.points[0, :, 0]), [-0.02, 0.02], atol=1e-6)
    np.testing.assert_allclose(np.abs(res.contacts.normals[0, :, 0]), [1.0, 1.0], atol=1e-6)


def test_posed_object_equals_object_frame():
    """Scoring in the camera frame with the object's pose equals scoring in the object frame."""
    rng = np.random.default_rng(3)
    a = np.radians(rng.uniform(0, 40, 30))
    g = grasps_closing_along(np.stack([np.cos(a), np.zeros(30), np.sin(a)], 1), rng.uniform(-0.01, 0.01, (30, 3)), 0.08)
    pose = np.eye(4)
    c, s = np.cos(0.7), np.sin(0.7)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = [0.1, -0.05, 0.6]
    fc = ForceClosure(box_finder())
    direct = fc.evaluate(g)
    posed = fc.evaluate(g.transformed(pose), object_pose=pose)
    np.testing.assert_allclose(posed.critical_friction, direct.critical_friction, atol=1e-5)
    np.testing.assert_array_equal(posed.score, direct.score)


def test_cylinder_hand_computed():
    r = 0.03
    cyl = trimesh.creation.cylinder(radius=r, height=0.1, sections=512)
    fc = ForceClosure(MeshContactFinder(cyl.vertices, cyl.faces))
    # through the axis: antipodal; offset b = r/2 along y: both normals 30° off the closing line
    g = grasps_closing_along([[1.0, 0, 0], [1.0, 0, 0]], [[0, 0, 0], [0, r / 2, 0]], 0.08)
    res = fc.evaluate(g)
    assert res.critical_friction[0] == pytest.approx(0.0, abs=0.01)
    assert res.critical_friction[1] == pytest.approx(np.tan(np.radians(30)), abs=0.02)
    assert res.score.tolist() == [0.2, 0.6]


def test_free_space_too_wide_and_narrow():
    fc = ForceClosure(box_finder())
    g = grasps_closing_along(
        [[1.0, 0, 0]] * 3,
        [[0.5, 0.5, 0.5], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        np.array([0.08, 0.12, 0.03]),
    )
    res = fc.evaluate(g)
    # free space: no contact; too wide for the gripper (max 0.1 m); narrower than the box: the jaws
    # start inside it and close toward the centre without meeting a surface (as dex-net's march)
    assert res.contacts.found.tolist() == [False, True, False]
    assert res.score.tolist() == [-1.0, -1.0, -1.0]
    assert np.isinf(res.critical_friction[:2]).all()
    assert ForceClosure(box_finder(), gripper=GripperSpec(max_width=0.2)).evaluate(g[1]).score[0] == 0.2


def test_empty_batch():
    res = ForceClosure(box_finder()).evaluate(Grasps6D.empty())
    assert res.score.shape == (0,) and res.critical_friction.shape == (0,)
    assert res.contacts.points.shape == (0, 2, 3)


def _slow_first_hit(origin, direction, limit, tris):
    """Möller–Trumbore against every triangle, one ray at a time: the nearest hit within limit."""
    best, best_normal = np.inf, None
    for a, b, c in tris:
        e1, e2 = b - a, c - a
        p = np.cross(direction, e2)
        det = e1 @ p
        if abs(det) < 1e-15:
            continue
        s = origin - a
        u = (s @ p) / det
        q = np.cross(s, e1)
        v = (direction @ q) / det
        t = (e2 @ q) / det
        if u < 0 or v < 0 or u + v > 1 or t < 0 or t > limit:
            continue
        if t < best:
            normal = np.cross(e1, e2)
            best, best_normal = t, normal / np.linalg.norm(normal)
    return best, best_normal


def test_mesh_finder_matches_slow_loop():
    rng = np.random.default_rng(11)
    mesh = trimesh.creation.capsule(radius=0.025, height=0.05, count=[12, 12])
    mesh = mesh.union(trimesh.creation.box(extents=(0.02, 0.08, 0.02)))  # non-convex
    tris = mesh.vertices[mesh.faces]
    n = 120
    axes = rng.normal(size=(n, 3))
    g = grasps_closing_along(axes, rng.uniform(-0.02, 0.02, (n, 3)), rng.uniform(0.01, 0.1, n))
    fc = ForceClosure(MeshContactFinder(mesh.vertices, mesh.faces))
    res = fc.evaluate(g)
    for i in range(n):
        c, y, half = g.fingertip_center[i], g.closing_axis[i], g.width[i] / 2
        hits = [_slow_first_hit(c + sign * half * y, -sign * y, half, tris) for sign in (-1, 1)]
        found = all(np.isfinite(t) for t, _ in hits)
        assert res.contacts.found[i] == found, i
        if not found:
            assert res.score[i] == -1
            continue
        p0 = c - half * y + hits[0][0] * y
        p1 = c + half * y - hits[1][0] * y
        np.testing.assert_allclose(res.contacts.points[i], [p0, p1], atol=1e-6)
        line = p1 - p0
        if np.linalg.norm(line) < 1e-9:
            continue
        line /= np.linalg.norm(line)
        alpha = max(np.arccos(min(1.0, abs(nrm @ line))) for _, nrm in hits)
        assert res.critical_friction[i] == pytest.approx(np.tan(alpha), rel=1e-4, abs=1e-5)
        expected = min((m for m in (0.2, 0.4, 0.6, 0.8, 1.0, 1.2) if alpha <= np.arctan(m)), default=-1.0)
        # away from grid boundaries the grid score must agree exactly
        if min(abs(np.tan(alpha) - m) for m in (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)) > 1e-4:
            assert res.score[i] == expected, i
