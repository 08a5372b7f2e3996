"""benchmark.evaluate: parity with graspnetAPI 1.2.11's ``eval_scene`` (the oracle venv), hand-computed
cases, untouched inputs and degenerate submissions."""

from __future__ import annotations

import copy
import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers import oracle_python

import benchmark.evaluate.nms as nms_module
from benchmark.evaluate import SceneGroundTruth, evaluate_scene, evaluate_view, grasp_nms, grasp_nms_order
from benchmark.evaluate.nms import _libstdcxx_sort_descending
from benchmark.protocol import GRASPNET_1BILLION_V1, Protocol
from graspnet_planar.conversions import grasps6d_from_rows, grasps6d_to_rows
from graspnet_planar.errors import ConfigError
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.scoring.collision import table_slab_points
from graspnet_planar.scoring.contacts import friction_grid_score
from graspnet_planar.scoring.evaluator import (
    _can_reach,
    collide_object,
    dexnet_frame,
    gripper_reach,
    judge_objects,
    transform_points,
)
from graspnet_planar.scoring.evaluator import nearest_object as _nearest_object
from graspnet_planar.scoring.sdf import SdfContactFinder, SignedDistanceField
from graspnet_planar.sources.graspnet import GraspNetDataset

trimesh = pytest.importorskip("trimesh")
pytest.importorskip("open3d")

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "tests" / "oracle" / "graspnetapi_eval.py"
P = GRASPNET_1BILLION_V1
VIEWS = (0, 1, 2, 3)


def run_oracle(*args: str) -> None:
    proc = subprocess.run([oracle_python(), str(SCRIPT), *args], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]


def rotations_about(axis_angles_deg: np.ndarray) -> np.ndarray:
    """Top-down gripper frames (approach = camera +z), closing axis at the given angles from +x."""
    a = np.deg2rad(np.asarray(axis_angles_deg, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    zero, one = np.zeros_like(a), np.ones_like(a)
    approach = np.stack([zero, zero, one], axis=1)
    closing = np.stack([c, s, zero], axis=1)
    return np.stack([approach, closing, np.cross(approach, closing)], axis=2)


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )


# ---------------------------------------------------------------------------------------------
# 1. parity with graspnetAPI on the synthetic tree


def varied_predictions(ds: GraspNetDataset, scene: int, camera: str, view: int, rng: np.random.Generator) -> Grasps6D:
    """Good label grasps (exact score ties), widths > 0.1, near-duplicates with tied scores (NMS),
    narrow colliding jaws, free-space (empty) grasps and random grasps around the objects."""
    labels = Grasps6D.concatenate(list(ds.view_grasps(scene, camera, view, friction_threshold=1.2)))
    centers = ds.annotation(scene, camera, view).poses[:, :3, 3]
    pick = rng.choice(len(labels), size=80, replace=False)
    good = labels[pick]
    wide = labels[rng.choice(len(labels), 15, replace=False)]
    wide = wide.replace(width=rng.uniform(0.105, 0.2, 15), score=rng.random(15))
    dup = good[:20]
    dup = dup.replace(translation=dup.translation + rng.normal(scale=0.003, size=(20, 3)))
    narrow = labels[rng.choice(len(labels), 15, replace=False)]
    narrow = narrow.replace(width=np.full(15, 0.01), score=rng.random(15) + 0.5)
    m = 10
    free = Grasps6D(
        rotation=random_rotations(rng, m),
        translation=rng.uniform(-0.1, 0.1, (m, 3)) + np.array([0.0, 0.0, 0.25]),
        width=np.full(m, 0.05),
        depth=np.full(m, 0.02),
        score=rng.random(m) + 0.3,
    )
    m = 120
    near = Grasps6D(
        rotation=random_rotations(rng, m),
        translation=centers[rng.integers(0, len(centers), m)] + rng.normal(scale=0.03, size=(m, 3)),
        width=rng.uniform(0.0, 0.12, m),
        depth=rng.choice([0.01, 0.02, 0.03, 0.04], m),
        score=np.round(rng.random(m), 1),  # exact ties
    )
    grasps = Grasps6D.concatenate([good, wide, dup, narrow, free, near])
    grasps = grasps[rng.permutation(len(grasps))]
    # implausible but accepted by graspnetAPI (graspnet-1billion-v1 warns and scores them): fingertips
    # under 10 cm from the camera or behind it, and zero scores; from their own generator, so the
    # rows above stay what they were
    extra = np.random.default_rng(1000 * scene + view)
    m = 12
    close = Grasps6D(
        rotation=random_rotations(extra, m),
        translation=np.column_stack([extra.uniform(-0.05, 0.05, (m, 2)), extra.uniform(-0.1, 0.08, m)]),
        width=extra.uniform(0.02, 0.15, m),
        depth=np.full(m, 0.02),
        score=np.where(np.arange(m) % 3 == 0, 0.0, extra.random(m)),
    )
    zero = labels[extra.choice(len(labels), 10, replace=False)].replace(score=np.zeros(10))
    return Grasps6D.concatenate([grasps, close, zero])


#: (scene, camera, dump dtype, views whose prediction is empty)
PARITY_CASES = [(0, "realsense", np.float32, (3,)), (1, "kinect", np.float64, ())]


@pytest.fixture(scope="module")
def parity(tiny_tree, tmp_path_factory):
    """Per case: our inputs, our ground truth and graspnetAPI's outputs for the four views."""
    ds = GraspNetDataset(tiny_tree)
    out = {}
    for scene, camera, dtype, empty_views in PARITY_CASES:
        folder = tmp_path_factory.mktemp("dump")
        target = folder / f"scene_{scene:04d}" / camera
        target.mkdir(parents=True)
        rng = np.random.default_rng(100 + scene)
        inputs = {}
        for view in VIEWS:
            grasps = varied_predictions(ds, scene, camera, view, rng)
            if view in empty_views:
                grasps = grasps[:0]
            rows = grasps6d_to_rows(grasps).astype(dtype)
            rows[:, 16] = np.arange(len(rows))  # tag each row (graspnetAPI ignores the object id)
            np.save(target / f"{view:04d}.npy", rows)
            inputs[view] = grasps6d_from_rows(rows.reshape(-1, 17))  # the dump's values, as float64
        result = folder / "oracle.npz"
        run_oracle("eval", str(tiny_tree), camera, str(scene), str(folder), str(result), *map(str, VIEWS))
        with np.load(result) as npz:
            oracle = dict(npz)
        gt = SceneGroundTruth.load(ds, scene, camera, P)
        out[(scene, camera)] = (inputs, gt, oracle, dtype, empty_views)
    return out


@pytest.mark.parametrize("case", [(s, c) for s, c, _, _ in PARITY_CASES], ids=lambda c: f"scene{c[0]}-{c[1]}")
@pytest.mark.parametrize("view", VIEWS)
def test_precision_matches_graspnetapi(parity, case, view):
    inputs, gt, oracle, dtype, empty_views = parity[case]
    ours = evaluate_view(inputs[view], gt, view, P, stored_dtype=dtype)
    key = f"{view:04d}"
    if view in empty_views:
        # graspnetAPI crashes on an empty dump (IndexError at remain_mask[min(49, -1)]); we give
        # what it gives a view with no surviving grasp: zeros
        assert str(oracle[f"error_{key}"]) == "IndexError"
        np.testing.assert_array_equal(ours.precision, np.zeros((P.top_k, len(P.friction_coefficients))))
        return
    np.testing.assert_allclose(ours.precision, oracle[f"acc_{key}"], rtol=0, atol=1e-6)
    # the grasps behind the numbers: same grasps, same rank order, same outcomes
    np.testing.assert_array_equal(ours.grasp_index, oracle[f"grasps_{key}"][:, 16].astype(int))
    np.testing.assert_array_equal(ours.friction_coefficient, oracle[f"scores_{key}"])
    np.testing.assert_array_equal(ours.collision | ours.empty, oracle[f"collision_{key}"])
    assert oracle[f"acc_{key}"].max() > 0, "the predictions should score"


def test_parity_predictions_cover_the_protocol(parity):
    """The parity inputs exercise every rule (else the parity test proves little)."""
    seen = {"wide": 0, "nms_removed": 0, "over_per_object_top": 0, "collision": 0, "empty": 0, "mu_levels": set()}
    implausible = {"near_camera": 0, "behind_camera": 0, "zero_score": 0}
    ties = 0
    for inputs, gt, _oracle, dtype, _ in parity.values():
        for view, grasps in inputs.items():
            if len(grasps) == 0:
                continue
            ev = evaluate_view(grasps, gt, view, P, stored_dtype=dtype)
            seen["wide"] += int((grasps.width > P.max_width).sum())
            tip_z = grasps.fingertip_center[:, 2]
            implausible["near_camera"] += int(((tip_z > 0) & (tip_z < 0.1)).sum())
            implausible["behind_camera"] += int((tip_z <= 0).sum())
            implausible["zero_score"] += int((grasps.score == 0).sum())
            seen["nms_removed"] += len(grasps) - len(ev.nms_index)
            counts = np.bincount(ev.nms_object_index, minlength=len(gt.object_ids))
            seen["over_per_object_top"] += int((counts > P.per_object_top).sum())
            seen["collision"] += int(ev.collision.sum())
            seen["empty"] += int(ev.empty.sum())
            seen["mu_levels"] |= set(ev.friction_coefficient.tolist())
            ties += len(ev.score) - np.unique(ev.score).size
    assert seen["wide"] and seen["nms_removed"] and seen["over_per_object_top"] and seen["collision"] and seen["empty"]
    assert ties > 0, "evaluated grasps should include exact score ties"
    assert all(implausible.values()), implausible
    assert {-1.0, 0.2, 0.4} <= seen["mu_levels"]


def test_ground_truth_matches_graspnetapi(parity):
    """Voxelised models equal open3d's (as sets); poses equal parse_posevector's float32 matrices
    up to the last bits of graspnetAPI's quaternion → Euler → matrix path."""
    for inputs, gt, oracle, _, _ in parity.values():
        for i, points in enumerate(gt.model_points):
            theirs = oracle[f"models_{i}"]
            assert points.shape == theirs.shape
            np.testing.assert_array_equal(points[np.lexsort(points.T[::-1])], theirs[np.lexsort(theirs.T[::-1])])
        for view in inputs:
            np.testing.assert_allclose(gt.object_poses[view], oracle[f"poses_{view:04d}"], rtol=0, atol=1e-15)


def test_nms_matches_grasp_nms(tmp_path, rng, monkeypatch):
    """Kept grasps and their order, with heavy score ties (libstdc++'s unstable sort decides),
    for the all-pairs path and the memory-bounded block path."""
    cases = []
    for n, spread, levels, angle in [(40, 1.0, 2, 3.0), (300, 0.05, 3, 0.6), (2000, 0.08, 5, 0.4), (5000, 5.0, 1, 3.0)]:
        rows = np.zeros((n, 17))
        rows[:, 0] = rng.integers(0, levels, n) / levels
        rows[:, 1:4] = (0.05, 0.02, 0.02)
        axis = rng.normal(size=(n, 3))
        axis *= (angle * rng.random(n) / np.linalg.norm(axis, axis=1))[:, None]
        rot = []
        for v in axis:  # Rodrigues
            theta = np.linalg.norm(v)
            k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / max(theta, 1e-12)
            rot.append(np.eye(3) + np.sin(theta) * k + (1 - np.cos(theta)) * k @ k)
        rows[:, 4:13] = np.array(rot).reshape(n, 9)
        rows[:, 13:16] = rng.uniform(-spread, spread, (n, 3))
        rows[:, 16] = np.arange(n)
        cases.append(rows)
    args = []
    for i, rows in enumerate(cases):
        np.save(tmp_path / f"in{i}.npy", rows)
        args += [str(tmp_path / f"in{i}.npy"), str(tmp_path / f"out{i}.npy")]
    run_oracle("nms", *args)
    suppressed = []
    for i, rows in enumerate(cases):
        expected = np.load(tmp_path / f"out{i}.npy")[:, 16].astype(int)
        suppressed.append(len(rows) - len(expected))
        np.testing.assert_array_equal(grasp_nms(grasps6d_from_rows(rows), P), expected)
    assert suppressed[1] > 0 and suppressed[2] > 0
    monkeypatch.setattr(nms_module, "_MAX_PAIRS", -1)  # force the block path
    for i, rows in enumerate(cases[:3]):
        expected = np.load(tmp_path / f"out{i}.npy")[:, 16].astype(int)
        np.testing.assert_array_equal(grasp_nms(grasps6d_from_rows(rows), P), expected)


# ---------------------------------------------------------------------------------------------
# building blocks against slow references and golden values


def test_libstdcxx_sort_golden():
    """Orders printed by g++ 12 (libstdc++) for 40 keys in 5 tied levels: std::sort, and the
    introsort with depth limits 0 and 1 (the heap-sort path)."""
    keys = [float((i * 7) % 5) for i in range(40)]
    std_sort = [17, 2, 37, 22, 7, 32, 27, 12, 9, 24, 14, 29, 19, 34, 4, 39, 21, 1, 26, 31, 36, 16, 11, 6, 18, 23,
                38, 13, 28, 3, 8, 33, 0, 20, 5, 35, 10, 30, 15, 25]  # fmt: skip
    depth0 = [17, 12, 37, 32, 7, 27, 2, 22, 39, 34, 9, 4, 24, 19, 29, 14, 31, 16, 1, 36, 21, 11, 26, 6, 33, 8, 18,
              38, 3, 23, 13, 28, 15, 35, 20, 10, 0, 5, 25, 30]  # fmt: skip
    depth1 = [22, 17, 7, 37, 12, 2, 27, 32, 24, 9, 19, 4, 29, 39, 34, 14, 26, 21, 31, 1, 36, 16, 6, 11, 38, 28, 18,
              3, 33, 8, 23, 13, 5, 0, 30, 25, 10, 20, 15, 35]  # fmt: skip
    assert _libstdcxx_sort_descending(keys) == std_sort
    assert _libstdcxx_sort_descending(keys, 0) == depth0
    assert _libstdcxx_sort_descending(keys, 1) == depth1


def test_nms_order_is_a_descending_permutation(rng):
    for n in (0, 1, 2, 16, 17, 100, 1000):
        scores = rng.integers(0, 4, n).astype(float)
        order = grasp_nms_order(scores)
        assert sorted(order.tolist()) == list(range(n))
        assert np.all(np.diff(scores[order]) <= 0)
    # at most 16 grasps, libstdc++ insertion-sorts: ties keep their input order
    np.testing.assert_array_equal(grasp_nms_order([0.5, 0.9, 0.5, 0.9]), [1, 3, 0, 2])


def slow_nms(grasps: Grasps6D, protocol: Protocol) -> list[int]:
    """grasp_nms's loop, one pair at a time."""
    import math

    order = grasp_nms_order(np.asarray(grasps.score)).tolist()
    kept: list[int] = []
    alive = list(order)
    while alive:
        current = alive.pop(0)
        kept.append(current)
        survivors = []
        for other in alive:
            d = grasps.translation[current] - grasps.translation[other]
            t = math.sqrt((d[0] * d[0] + d[1] * d[1]) + d[2] * d[2])
            trace = float(np.trace(grasps.rotation[current] @ grasps.rotation[other].T))
            r = math.acos(0.5 * (min(max(trace, -1.0), 3.0) - 1.0))
            if not (t < protocol.nms_translation and r < protocol.nms_rotation_deg / 180 * math.pi):
                survivors.append(other)
        alive = survivors
    return kept


@pytest.mark.parametrize("max_pairs", [20_000_000, -1], ids=["all-pairs", "blocks"])
def test_nms_matches_slow_loop(rng, monkeypatch, max_pairs):
    monkeypatch.setattr(nms_module, "_MAX_PAIRS", max_pairs)
    n = 400
    grasps = Grasps6D(
        rotation=rotations_about(rng.uniform(0, 120, n)),
        translation=rng.uniform(-0.05, 0.05, (n, 3)),
        width=np.full(n, 0.05),
        depth=np.full(n, 0.02),
        score=np.round(rng.random(n), 1),
    )
    kept = grasp_nms(grasps, P)
    assert 0 < len(kept) < n
    assert kept.tolist() == slow_nms(grasps, P)


def test_nearest_object_breaks_exact_ties_by_first_index():
    from scipy.spatial import cKDTree

    scene = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 2.0, 0], [0, 0, 1.0]])
    owner = np.array([2, 1, 0, 3])
    query = np.array([[0.0, 0, 0], [0.0, 5.0, 0], [0.1, 0, 0]])
    # the origin is 1 from points 0, 1 and 3: np.argmin takes point 0
    np.testing.assert_array_equal(_nearest_object(query, scene, owner, cKDTree(scene)), [2, 0, 2])


# ---------------------------------------------------------------------------------------------
# 2. hand-computed cases on boxes


BOX = 0.04  # cube side, m
CAMERA_Z = 0.5  # box centres, camera frame


@pytest.fixture(scope="module")
def box_finder() -> SdfContactFinder:
    mesh = trimesh.creation.box(extents=(BOX, BOX, BOX))
    sdf = SignedDistanceField.from_mesh(mesh.vertices, mesh.faces, resolution=0.002)
    # an analytic box SDF is exactly linear on a face and dex-net's quadratic fit then finds no
    # contact; real SDFGen grids carry ~1e-7 m of noise
    noise = np.random.default_rng(5).normal(scale=1e-7, size=sdf.values.shape)
    return SdfContactFinder(SignedDistanceField(sdf.values + noise, sdf.origin, sdf.resolution))


def box_points(spacing: float = 0.004) -> np.ndarray:
    """Surface points of the cube on a regular grid (what voxelising its surface gives)."""
    axis = np.linspace(-BOX / 2, BOX / 2, round(BOX / spacing) + 1)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid[np.isclose(np.abs(grid), BOX / 2).any(axis=1)]


def box_world(finder: SdfContactFinder, centers) -> SceneGroundTruth:
    """One view (0): cubes at ``centers`` (camera frame), standing on the table top z = 0.52."""
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    poses = np.tile(np.eye(4), (len(centers), 1, 1))
    poses[:, :3, 3] = centers
    table_to_camera = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, CAMERA_Z + BOX / 2], [0, 0, 0, 1.0]])
    sx, sy, sz = P.table_size
    return SceneGroundTruth(
        scene=0,
        camera="realsense",
        protocol_name=P.name,
        object_ids=np.arange(len(centers)),
        model_points=tuple(box_points() for _ in centers),
        contact_finders=tuple(finder for _ in centers),
        object_poses={0: poses.astype(np.float32)},
        table_poses={0: table_to_camera},
        table_points=table_slab_points(sx, sy, sz, offset=(-sx / 2, -sy / 2, -sz), grid_size=P.table_grid),
    )


def top_grasps(angles_deg, translations, widths, scores, depth=0.02) -> Grasps6D:
    n = len(scores)
    return Grasps6D(
        rotation=rotations_about(angles_deg),
        translation=np.asarray(translations, dtype=np.float64).reshape(n, 3),
        width=np.asarray(widths, dtype=np.float64),
        depth=np.full(n, depth),
        score=np.asarray(scores, dtype=np.float64),
    )


def test_reference_example_by_hand(box_finder):
    """graspnetapi-protocol.md §3.4: one box, four grasps, top-down onto its top face.

    rank 1: closing across two faces at 0° → μ 0.2; rank 2: at 35° to the face normal
    (tan 35° = 0.70) → μ 0.8; rank 3: jaw opening 3 cm on a 4 cm box → collision; rank 4: 25 cm
    away → empty (and still assigned to the box: no distance threshold). P@k has denominator k
    with only 4 grasps: for μ ≤ 0.6, P@k = 1/k; for μ ≥ 0.8, P@1 = 1 and P@k = 2/k.
    """
    gt = box_world(box_finder, [0.0, 0.0, CAMERA_Z])
    top = CAMERA_Z - BOX / 2  # grasp points on the top face; fingertips 2 cm deeper
    grasps = top_grasps(
        angles_deg=[0.0, 35.0, 90.0, 0.0],
        translations=[[0, 0, top], [0, 0, top], [0, 0, top], [0.25, 0, top]],
        widths=[0.06, 0.06, 0.03, 0.06],
        scores=[0.9, 0.8, 0.7, 0.6],
    )
    ev = evaluate_view(grasps, gt, 0, P)
    np.testing.assert_array_equal(ev.grasp_index, [0, 1, 2, 3])
    np.testing.assert_array_equal(ev.nms_object_index, [0, 0, 0, 0])
    np.testing.assert_array_equal(ev.friction_coefficient, [0.2, 0.8, -1.0, -1.0])
    np.testing.assert_array_equal(ev.collision, [False, False, True, False])
    np.testing.assert_array_equal(ev.empty, [False, False, False, True])
    k = np.arange(1, P.top_k + 1)
    low = 1.0 / k
    high = np.where(k == 1, 1.0, 2.0 / k)
    expected = np.stack([low, low, low, high, high, high], axis=1)
    np.testing.assert_allclose(ev.precision, expected, rtol=0, atol=1e-15)
    harmonic = (1.0 / k).sum()
    np.testing.assert_allclose(ev.precision.mean(axis=0), [harmonic / 50] * 3 + [(2 * harmonic - 1) / 50] * 3)
    assert round(float(ev.precision.mean()), 4) == 0.1250  # the document's AP


def test_nms_duplicates_by_hand(box_finder):
    """A copy 1 mm away with a lower score is removed; an exact tie keeps the first grasp;
    a copy rotated by 35° (≥ 30°) or 3.5 cm away survives."""
    gt = box_world(box_finder, [0.0, 0.0, CAMERA_Z])
    top = CAMERA_Z - BOX / 2
    grasps = top_grasps(
        angles_deg=[0.0, 0.0, 0.0, 35.0, 0.0],
        translations=[[0, 0, top], [0.001, 0, top], [0, 0, top], [0, 0, top], [0.035, 0, top]],
        widths=[0.06] * 5,
        scores=[0.5, 0.4, 0.5, 0.3, 0.2],
    )
    ev = evaluate_view(grasps, gt, 0, P)
    np.testing.assert_array_equal(ev.nms_index, [0, 3, 4])


def test_global_cut_at_the_50th_score_keeps_ties(box_finder):
    """Six boxes, eleven grasps each: the 11th of each box never counts (top 10 per object);
    pooled 60, cut at the 50th best score with >=: 15 grasps tied at the cut all stay."""
    centers = [[x, 0.0, CAMERA_Z] for x in (-0.25, -0.15, -0.05, 0.05, 0.15, 0.25)]
    gt = box_world(box_finder, centers)
    top = CAMERA_Z - BOX / 2
    angles, translations, scores = [], [], []
    for i, center in enumerate(centers):
        for j in range(11):
            angles.append(31.0 * j)  # pairwise ≥ 31° apart: NMS keeps all
            translations.append([center[0], 0.0, top])
            rank = i * 10 + j
            scores.append(0.1 if j == 10 else (1.0 - 0.01 * rank if rank < 45 else 0.2))
    scores_tied = np.array(scores)
    grasps = top_grasps(angles, translations, [0.06] * len(scores), scores_tied)
    ev = evaluate_view(grasps, gt, 0, P)
    assert len(ev.nms_index) == 66
    assert len(ev.grasp_index) == 60 > P.top_k
    assert not np.isin(np.arange(10, 66, 11), ev.grasp_index).any()
    # without the tie exactly 50 remain: the 50th best and above
    distinct = np.where(scores_tied == 0.2, 0.2 - 0.001 * np.arange(len(scores)), scores_tied)
    ev = evaluate_view(grasps.replace(score=distinct), gt, 0, P)
    assert len(ev.grasp_index) == P.top_k
    assert ev.score.min() == np.sort(distinct[np.arange(len(distinct)) % 11 != 10])[::-1][P.top_k - 1]


def test_empty_view_gives_zeros(box_finder):
    gt = box_world(box_finder, [0.0, 0.0, CAMERA_Z])
    ev = evaluate_view(Grasps6D.empty(), gt, 0, P)
    np.testing.assert_array_equal(ev.precision, np.zeros((P.top_k, len(P.friction_coefficients))))
    assert len(ev.grasp_index) == 0


def test_width_clip_is_in_the_stored_dtype(box_finder):
    """graspnetAPI clips a float32 dump to float32(0.1), a float64 one to 0.1; the input is kept."""
    gt = box_world(box_finder, [0.0, 0.0, CAMERA_Z])
    grasps = top_grasps([0.0], [[0, 0, CAMERA_Z - BOX / 2]], [0.3], [1.0])
    for dtype in (np.float32, np.float64):
        ev = evaluate_view(grasps, gt, 0, P, stored_dtype=dtype)
        np.testing.assert_array_equal(ev.friction_coefficient, [0.2])
    assert grasps.width[0] == 0.3


# ---------------------------------------------------------------------------------------------
# 3. inputs untouched, degenerate submissions


def test_inputs_are_not_modified(tiny_tree, rng):
    ds = GraspNetDataset(tiny_tree)
    gt = SceneGroundTruth.load(ds, 0, "realsense", P)
    grasps = varied_predictions(ds, 0, "realsense", 1, rng)
    before = copy.deepcopy(grasps.fields())
    gt_before = [p.copy() for p in gt.model_points], copy.deepcopy(dict(gt.object_poses))
    evaluate_view(grasps, gt, 1, P, stored_dtype=np.float32)
    for name, value in grasps.fields().items():
        np.testing.assert_array_equal(value, before[name])
        assert not value.flags.writeable
    for a, b in zip(gt.model_points, gt_before[0], strict=True):
        np.testing.assert_array_equal(a, b)
    for view, poses in gt.object_poses.items():
        np.testing.assert_array_equal(poses, gt_before[1][view])
    assert (grasps.width > P.max_width).any()


def test_judge_objects_is_the_object_by_object_judgement(tiny_tree, rng):
    """One reach test, one frame change and one SDF search for the whole view give, grasp for
    grasp, the bits of judging each object alone (its reach test, collision, dex-net frame and
    its own SDF finder), on every view, with unequal groups and an object without grasps."""
    ds = GraspNetDataset(tiny_tree)
    gt = SceneGroundTruth.load(ds, 0, "realsense", P)
    tested = 0
    for view in VIEWS:
        grasps = varied_predictions(ds, 0, "realsense", view, rng)
        grasps = grasps.replace(width=np.clip(grasps.width, 0.0, P.max_width))
        posed, scene, owner, tree = gt.posed_models(view)
        object_index = _nearest_object(grasps.translation, scene, owner, tree)
        if view == 1:  # leave one object without grasps
            keep = object_index != object_index[0]
            grasps, object_index = grasps[keep], object_index[keep]
        boxes = {i: (posed[i].min(axis=0) - P.crop_margin, posed[i].max(axis=0) + P.crop_margin)
                 for i in np.unique(object_index).tolist()}  # fmt: skip
        table = transform_points(gt.table_points, gt.table_poses[view])
        poses = gt.object_poses[view]
        got = judge_objects(grasps, object_index, boxes, scene, table, poses, gt.contact_search, P)
        expected = [np.zeros(len(grasps), dtype=bool), np.zeros(len(grasps), dtype=bool),
                    np.full(len(grasps), -1.0), np.zeros(len(grasps), dtype=bool)]  # fmt: skip
        for i, box in boxes.items():
            rows = np.flatnonzero(object_index == i)
            part = grasps[rows]
            reach = _can_reach(part, gripper_reach(part, P.gripper), *box)
            collision, empty = collide_object(part, reach, box, scene, table, P)
            ok = reach & ~collision & ~empty
            center, axis = dexnet_frame(part.rotation[ok], part.translation[ok], part.depth[ok], poses[i])
            contacts = SdfContactFinder(gt.contact_finders[i].sdf).find_contacts(center, axis, part.width[ok])
            friction = np.full(len(part), -1.0)
            friction[ok] = friction_grid_score(contacts, P.friction_coefficients)
            for out, value in zip(expected, (collision, empty, friction, reach), strict=True):
                out[rows] = value
            tested += int(ok.sum())
        for name, ours, theirs in zip(("collision", "empty", "friction", "reachable"), got, expected, strict=True):
            np.testing.assert_array_equal(ours, theirs, err_msg=f"view {view}: {name}")
        assert len(boxes) >= 2 and (got[2] > 0).any() and (got[2] < 0).any()
    assert tested > 100


def test_degenerate_submissions_do_not_crash(tiny_tree, rng):
    ds = GraspNetDataset(tiny_tree)
    gt = SceneGroundTruth.load(ds, 0, "realsense", P)
    center = ds.annotation(0, "realsense", 0).poses[0, :3, 3]
    n = 12
    base = Grasps6D(
        rotation=random_rotations(rng, n),
        translation=center + rng.normal(scale=0.02, size=(n, 3)),
        width=rng.uniform(0, 0.1, n),
        depth=np.full(n, 0.02),
        score=rng.random(n),
    )
    cases = {
        "zero width": base.replace(width=np.zeros(n)),
        "huge width": base.replace(width=np.full(n, 1e3)),
        "zero depth": base.replace(depth=np.zeros(n)),
        "huge depth": base.replace(depth=np.full(n, 1e3)),
        "far away": base.replace(translation=base.translation + 1e6),
        "very far away": base.replace(translation=np.full((n, 3), 1e200)),
        "huge spread": base.replace(translation=rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(0, 300, (n, 1))),
        "huge twins": base.replace(
            translation=np.outer(np.arange(n), [0.0, 0.001, 0.0]) + np.array([1e300, 0.0, -1e300])
        ),
        "all identical": base[np.zeros(n, dtype=int)],
        "30,000 copies of one grasp": base[np.zeros(30_000, dtype=int)].replace(score=rng.integers(0, 3, 30_000) / 3),
        "one grasp": base[:1],
        "scores all equal": base.replace(score=np.zeros(n)),
        "extreme scores": base.replace(score=np.linspace(-1e300, 1e300, n)),
    }
    for name, grasps in cases.items():
        ev = evaluate_view(grasps, gt, 0, P)
        assert ev.precision.shape == (P.top_k, len(P.friction_coefficients)), name
        assert np.all((ev.precision >= 0) & (ev.precision <= 1)), name


def test_evaluate_scene_stacks_views_and_checks_its_inputs(tiny_tree, rng):
    ds = GraspNetDataset(tiny_tree)
    gt = SceneGroundTruth.load(ds, 1, "realsense", P)
    predictions = {view: varied_predictions(ds, 1, "realsense", view, rng) for view in (2, 0)}
    predictions[1] = Grasps6D.empty()
    out = evaluate_scene(gt, predictions, P)
    assert out.shape == (3, P.top_k, len(P.friction_coefficients))
    for row, view in enumerate((0, 1, 2)):
        np.testing.assert_array_equal(out[row], evaluate_view(predictions[view], gt, view, P).precision)
    with pytest.raises(ConfigError, match="view 7"):
        evaluate_view(predictions[0], gt, 7, P)
    other = Protocol(name="other")
    with pytest.raises(ConfigError, match="protocol"):
        evaluate_view(predictions[0], gt, 0, other)


# ---------------------------------------------------------------------------------------------
# 1b. the graspnetapi-rect path: graspnetAPI's own 6-DoF → rect → 6-DoF, then eval_scene's steps

RECT_SCRIPT = REPO / "tests" / "oracle" / "graspnetapi_rect_round_trip.py"


def top_down_predictions(ds: GraspNetDataset, scene: int, camera: str, view: int, rng) -> Grasps6D:
    """Label grasps turned top-down (closing axis kept in the image plane, every direction), plus
    near-object grasps: graspnetAPI's ``to_rect_grasp_group`` keeps only top-down grasps."""
    from graspnet_planar.conversions import top_down_rotation

    labels = Grasps6D.concatenate(list(ds.view_grasps(scene, camera, view, friction_threshold=1.2)))
    good = labels[rng.choice(len(labels), size=min(150, len(labels)), replace=False)]
    theta = np.arctan2(good.closing_axis[:, 1], good.closing_axis[:, 0])
    centers = ds.annotation(scene, camera, view).poses[:, :3, 3]
    m = 60
    grasps = Grasps6D(
        rotation=top_down_rotation(np.concatenate([theta, rng.uniform(-np.pi, np.pi, m)])),
        translation=np.concatenate([good.fingertip_center - 0.02 * np.array([0.0, 0.0, 1.0]),
                                    centers[rng.integers(0, len(centers), m)] + rng.normal(scale=0.02, size=(m, 3))]),
        width=np.concatenate([good.width, rng.uniform(0.01, 0.12, m)]),
        depth=np.full(len(good) + m, 0.02),
        score=np.concatenate([good.score, np.round(rng.random(m), 1)]),
    )  # fmt: skip
    # graspnetAPI's to_grasp_group indexes the depth image at each centre and crashes outside it
    uv = ds.intrinsics(scene, camera).project(grasps.translation - 0.02 * grasps.approach_axis)  # rect centres
    camera_k = ds.intrinsics(scene, camera)
    inside = (uv[:, 0] > 20) & (uv[:, 0] < camera_k.width - 20) & (uv[:, 1] > 20) & (uv[:, 1] < camera_k.height - 20)
    return grasps[inside]


def test_graspnetapi_rect_submission_scores_as_graspnetapis_rect_path(tiny_tree, tmp_path):
    """Rects made by graspnetAPI's ``to_rect_grasp_group``, scored by us as a graspnetapi-rect
    submission, give graspnetAPI's numbers for its own path (``to_grasp_group`` with the depth image,
    then ``eval_scene``'s steps), view by view."""
    from benchmark.submission import to_grasps6d

    ds = GraspNetDataset(tiny_tree)
    scene, camera = 0, "realsense"
    rng = np.random.default_rng(21)
    dump = tmp_path / "dump" / f"scene_{scene:04d}" / camera
    dump.mkdir(parents=True)
    rects = {}
    for view in VIEWS:
        rows = grasps6d_to_rows(top_down_predictions(ds, scene, camera, view, rng))
        np.savez(tmp_path / "in.npz", rows=rows, depth=ds.depth(scene, camera, view))
        proc = subprocess.run(
            [oracle_python(), str(RECT_SCRIPT), str(tmp_path / "in.npz"), str(tmp_path / "out.npz"), camera],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-2000:]
        with np.load(tmp_path / "out.npz") as out:
            rects[view] = out["rects"]
            np.save(dump / f"{view:04d}.npy", out["rows"])
    result = tmp_path / "oracle.npz"
    run_oracle("eval", str(tiny_tree), camera, str(scene), str(tmp_path / "dump"), str(result), *map(str, VIEWS))
    gt = SceneGroundTruth.load(ds, scene, camera, P)
    with np.load(result) as oracle:
        for view in VIEWS:
            grasps = to_grasps6d(rects[view], "graspnetapi-rect", camera_intrinsics=ds.intrinsics(scene, camera),
                                 depth_image=ds.depth(scene, camera, view))  # fmt: skip
            stored = np.load(dump / f"{view:04d}.npy").dtype
            ours = evaluate_view(grasps, gt, view, P, stored_dtype=stored)
            np.testing.assert_allclose(
                ours.precision, oracle[f"acc_{view:04d}"], rtol=0, atol=1e-6, err_msg=f"view {view}"
            )
            assert oracle[f"acc_{view:04d}"].max() > 0, "the predictions should score"
