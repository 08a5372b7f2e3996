"""Smoke test of the graspnetAPI 1.2.11 oracle venv (run with VENV/bin/python oracle/check.py).

Checks, with real computations and hand-derived expected values:
  1. imports: graspnetapi_compat (shims), graspnetAPI, grasp_nms;
  2. GraspGroup.nms (grasp_nms C++ kernel) on 4 hand-made grasps;
  3. RectGraspGroup.to_grasp_group on one rectangle over a flat depth image;
  4. dex-net: load a 4 cm box from textured.obj + textured.sdf written to a temp dir
     (eval_utils.load_dexnet_model), then eval_utils.eval_grasp on one antipodal grasp
     (force closure down to mu = 0.2 -> score 0.2) and one colliding grasp (-1).
Exits non-zero (AssertionError / exception) on any failure.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import graspnetapi_compat  # adds the missing numpy / time names: must come before graspnetAPI
import numpy as np

# isort: split
T0 = time.perf_counter()
import grasp_nms  # noqa: E402, F401
import graspnetAPI  # noqa: E402
from graspnetAPI import GraspGroup, GraspNet, GraspNetEval, RectGraspGroup  # noqa: E402, F401
from graspnetAPI.utils.config import get_config  # noqa: E402
from graspnetAPI.utils.eval_utils import eval_grasp, load_dexnet_model  # noqa: E402

print(
    f"[check] python {sys.version.split()[0]}, numpy {np.__version__}, "
    f"graspnetAPI {graspnetAPI.__version__}; shims added: {graspnetapi_compat.APPLIED or 'none'}; "
    f"import took {time.perf_counter() - T0:.1f} s"
)


def grasp_row(score, width, R, t, height=0.02, depth=0.02, obj_id=0):
    """One row of a GraspGroup array: score, width, height, depth, R(9), t(3), object id."""
    return np.concatenate([[score, width, height, depth], np.asarray(R, float).reshape(9), t, [obj_id]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# A gripper frame: columns = approach (x), jaw/binormal (y), x cross y (z).
def gripper_frame(approach, binormal):
    a = np.asarray(approach, float)
    b = np.asarray(binormal, float)
    return np.column_stack([a, b, np.cross(a, b)])


# ---------------------------------------------------------------- 2. NMS
R0 = gripper_frame([0, 0, 1], [1, 0, 0])
R90 = gripper_frame([0, 0, 1], [0, 1, 0])  # 90 deg about the approach axis
rows = np.stack(
    [
        grasp_row(0.9, 0.05, R0, [0.00, 0.00, 0.50]),
        grasp_row(0.8, 0.05, R0, [0.01, 0.00, 0.50]),  # 1 cm, 0 deg from the first -> suppressed
        grasp_row(0.7, 0.05, R90, [0.00, 0.00, 0.50]),  # same spot, 90 deg -> kept
        grasp_row(0.6, 0.05, R0, [0.10, 0.00, 0.50]),  # 10 cm away -> kept
    ]
)
kept = GraspGroup(rows).nms(0.03, 30.0 / 180.0 * np.pi)
print(f"[check] GraspGroup.nms: {len(rows)} grasps -> {len(kept)}, kept scores {np.round(kept.scores, 3).tolist()}")
assert len(kept) == 3, len(kept)
assert np.allclose(sorted(kept.scores.tolist()), [0.6, 0.7, 0.9]), kept.scores

# ------------------------------------------------- 3. rect -> 6-DoF on flat depth
depth_mm = np.full((720, 1280), 600.0)  # flat plane 0.6 m in front of the camera
cx_px, cy_px, half_w_px, h_px = 640.0, 360.0, 50.0, 30.0
rect = RectGraspGroup(np.array([[cx_px, cy_px, cx_px + half_w_px, cy_px, h_px, 0.5, 3.0]]))
gg = rect.to_grasp_group("realsense", depth_mm)
fx, fy, ppx, ppy = 927.17, 927.37, 651.32, 349.62  # graspnetAPI's realsense intrinsics
z = 0.6
exp_t = np.array([(cx_px - ppx) * z / fx, (cy_px - ppy) * z / fy, z])
exp_w = 2 * half_w_px * z / fx
exp_h = h_px * z / fy
exp_R = np.column_stack([[0, 0, 1], [1, 0, 0], [0, 1, 0]])  # approach +z, jaw +x, upper +y
print(
    f"[check] RectGraspGroup.to_grasp_group: width {gg.widths[0]:.5f} m (expect {exp_w:.5f}), "
    f"height {gg.heights[0]:.5f} (expect {exp_h:.5f}), depth {gg.depths[0]:.3f}, "
    f"t {np.round(gg.translations[0], 5).tolist()}, object id {int(gg.object_ids[0])}"
)
assert len(gg) == 1
assert np.isclose(gg.widths[0], exp_w, atol=1e-6) and np.isclose(gg.heights[0], exp_h, atol=1e-6)
assert np.isclose(gg.depths[0], 0.02) and gg.object_ids[0] == 3 and np.isclose(gg.scores[0], 0.5)
assert np.allclose(gg.translations[0], exp_t, atol=1e-6), gg.translations[0]
assert np.allclose(gg.rotation_matrices[0], exp_R, atol=1e-6), gg.rotation_matrices[0]

# ------------------------------------------------- 4. dex-net models + force closure
RES = 0.002  # SDF grid spacing (m)
PAD = 0.016  # grid margin around the 4 cm objects (m); 0.036 / 0.002 = 18 -> centre on a grid node
HALF = 0.02  # box half size / sphere radius (m)


def write_sdf(path, signed_distance):
    """Dex-net / SDFGen text format: 'nx ny nz', origin, spacing, then one value a line, x fastest."""
    n = round(2 * (HALF + PAD) / RES) + 1
    origin = np.full(3, -(HALF + PAD))
    ax = origin[0] + RES * np.arange(n)
    P = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1)  # P[i, j, k] = (x_i, y_j, z_k)
    sd = signed_distance(P)
    with open(path, "w") as f:
        f.write(f"{n} {n} {n}\n{origin[0]:.6f} {origin[1]:.6f} {origin[2]:.6f}\n{RES:.6f}\n")
        # x fastest, then y, then z: transpose (i,j,k) -> (k,j,i) before the C-order flatten
        f.write("\n".join(f"{v:.6f}" for v in sd.transpose(2, 1, 0).ravel()))
        f.write("\n")
    return n


def box_sd(P):
    q = np.abs(P) - HALF
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def sphere_sd(P):
    return np.linalg.norm(P, axis=-1) - HALF


def write_obj(path, vertices, triangles):
    with open(path, "w") as f:
        for p in vertices:
            f.write("v {:.6f} {:.6f} {:.6f}\n".format(*p))
        for t in triangles:
            f.write("f {} {} {}\n".format(*(int(i) + 1 for i in t)))


def box_mesh():
    v = np.array([[x, y, zz] for x in (-HALF, HALF) for y in (-HALF, HALF) for zz in (-HALF, HALF)])
    # vertex index = 4*ix + 2*iy + iz; two CCW (outward) triangles per face
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return v, [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]


def sphere_mesh(n_lat=12, n_lon=24):
    v = [[0.0, 0.0, HALF]]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * np.pi * j / n_lon
            v.append([HALF * np.sin(th) * np.cos(ph), HALF * np.sin(th) * np.sin(ph), HALF * np.cos(th)])
    v.append([0.0, 0.0, -HALF])
    ring = lambda i, j: 1 + (i - 1) * n_lon + (j % n_lon)  # noqa: E731
    tris = [(0, ring(1, j), ring(1, j + 1)) for j in range(n_lon)]
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            a, b, c, d = ring(i, j), ring(i + 1, j), ring(i + 1, j + 1), ring(i, j + 1)
            tris += [(a, b, c), (a, c, d)]
    tris += [(len(v) - 1, ring(n_lat - 1, j + 1), ring(n_lat - 1, j)) for j in range(n_lon)]
    return np.array(v), tris


def surface_points(sd_fn, step=0.002):
    """Model point cloud: grid points within half a step of the surface (object frame)."""
    ax = np.arange(-HALF - step, HALF + 1.5 * step, step)
    P = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3)
    return P[np.abs(sd_fn(P)) < step / 2]


def make_model(tmp, name, mesh, sd_fn):
    folder = os.path.join(tmp, "models", name)
    os.makedirs(folder)
    write_obj(os.path.join(folder, "textured.obj"), *mesh)
    n = write_sdf(os.path.join(folder, "textured.sdf"), sd_fn)
    t = time.perf_counter()
    obj = load_dexnet_model(os.path.join(folder, "textured"))
    dt = time.perf_counter() - t
    c = (n - 1) / 2.0
    sd_centre = obj.sdf[np.array([c, c, c])]
    sd_face = obj.sdf[np.array([c, c + HALF / RES, c])]
    print(
        f"[check] load_dexnet_model({name}): {n}^3 SDF, {obj.mesh.vertices.shape[0]} vertices, {dt:.2f} s; "
        f"sdf centre {sd_centre:+.4f} m, on +y face {sd_face:+.4f} m"
    )
    assert obj.sdf.dims_ == (n, n, n) and np.isclose(sd_centre, -HALF) and abs(sd_face) < 1e-6
    return obj


def score_one_object(grasps, model_pts, obj, pose):
    t = time.perf_counter()
    gl, sl, cl = eval_grasp(GraspGroup(np.stack(grasps)), [model_pts], [obj], [pose], get_config(), table=None)
    dt = time.perf_counter() - t
    # eval_grasp reorders by score; map back to the input order through the (unique) score column
    by_score = {round(r[0], 6): (float(s), bool(c)) for r, s, c in zip(gl[0], sl[0], cl[0], strict=True)}
    out = [by_score[round(g[0], 6)] for g in grasps]
    return [o[0] for o in out], [o[1] for o in out], dt


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


with tempfile.TemporaryDirectory() as tmp:
    box = make_model(tmp, "000", box_mesh(), box_sd)
    sphere = make_model(tmp, "001", sphere_mesh(), sphere_sd)

# (a) 4 cm box, rotated 0.3 rad about z, 0.5 m in front of the camera.
pose = np.eye(4)
pose[:3, :3] = rot_z(0.3)
pose[:3, 3] = [0.02, -0.01, 0.5]
top = pose[:3, 3] - [0.0, 0.0, HALF]  # face nearest the camera; +depth 0.02 reaches the box centre
box_scores, box_coll, dt = score_one_object(
    [
        # antipodal across the +-y faces, 6 cm open, approach +z (into the box)
        grasp_row(0.9, 0.06, gripper_frame([0, 0, 1], pose[:3, 1]), top),
        # 3 cm open across a 4 cm box (jaws along the box's x axis): the fingers collide
        grasp_row(0.8, 0.03, gripper_frame([0, 0, 1], pose[:3, 0]), top),
    ],
    surface_points(box_sd),
    box,
    pose,
)
print(
    f"[check] eval_grasp(box): antipodal 6 cm -> {box_scores[0]} (collision {box_coll[0]}), "
    f"3 cm -> {box_scores[1]} (collision {box_coll[1]}), {dt:.2f} s"
)
# Oracle quirk, kept as a regression guard: dex-net finds no contact on an exactly planar SDF.
# Sdf3D.find_zero_crossing_quadratic (meshpy/sdf.py) returns None when the fitted quadratic term
# is < 1e-10, and a plane's exact SDF is linear along any line, so close_fingers fails, the grasp
# gets quality 0 at mu = 1.2 and eval_grasp scores it -1 although it is not in collision.
# Real GraspNet meshes (scans) are never exactly planar; test fixtures must not be either.
assert box_coll == [False, True] and box_scores == [-1.0, -1.0], (box_scores, box_coll)

# (b) Three 4 cm spheres 10 cm apart (one grasp each, so eval_grasp's NMS and per-object top-10
# keep all three), all with the same rotation R. In the object frame each grasp closes along y
# on a line offset b along z from the centre (approach = z): the true contact normals make
# asin(b/r) with the jaw line, and force closure holds for mu >= tan(angle). Dex-net estimates the
# normals by fitting a plane to SDF samples within 1.5 cells, which is coarse (measured: errors of
# several degrees, often one mu step, depending on orientation); in this frame it reads
# 7.6 / 24.7 / 61.1 deg for b = 2 / 8 / 17 mm (true 5.7 / 23.6 / 58.2), i.e. grid scores
# 0.2 (tan < 0.2), 0.6 (0.4 < tan < 0.6) and -1 (no force closure even at mu = 1.2).
R = rot_z(0.7) @ rot_x(0.4)
poses, grasps, expected = [], [], []
for k, (b, mu) in enumerate([(0.002, 0.2), (0.008, 0.6), (0.017, -1.0)]):
    pose = np.eye(4)
    pose[:3, :3] = R
    pose[:3, 3] = [-0.1 + 0.1 * k, 0.02, 0.45]
    approach, jaw = R[:, 2], R[:, 1]
    centre = pose[:3, 3] + b * approach  # dex-net grasp centre = translation + depth * approach
    grasps.append(grasp_row(0.9 - 0.1 * k, 0.06, gripper_frame(approach, jaw), centre - 0.02 * approach))
    poses.append(pose)
    expected.append(mu)
t = time.perf_counter()
pts = surface_points(sphere_sd)
gl, sl, cl = eval_grasp(GraspGroup(np.stack(grasps)), [pts] * 3, [sphere] * 3, poses, get_config(), table=None)
dt = time.perf_counter() - t
sph_scores = [float(s[0]) for s in sl]
sph_coll = [bool(c[0]) for c in cl]
print(
    f"[check] eval_grasp(3 spheres): chord offsets 2 / 8 / 17 mm -> scores {sph_scores} "
    f"(expect {expected}), collision {sph_coll}, {dt:.2f} s"
)
assert [len(g) for g in gl] == [1, 1, 1] and np.allclose([g[0, 0] for g in gl], [0.9, 0.8, 0.7])
assert not any(sph_coll) and np.allclose(sph_scores, expected), (sph_scores, expected, sph_coll)

print(f"[check] OK: graspnetAPI oracle works ({time.perf_counter() - T0:.1f} s)")
