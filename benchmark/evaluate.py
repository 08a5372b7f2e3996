"""GraspNet-1Billion AP evaluation: graspnetAPI 1.2.11's ``GraspNetEval.eval_scene`` exactly, vectorised.

:class:`SceneGroundTruth` holds what ``eval_scene`` prepares once per scene and camera;
:func:`evaluate_view` is one pass of its per-annotation loop (``eval_grasp`` plus the scene-level
ranking and precision); :func:`evaluate_scene` runs it over a prediction per view. Inputs are never
modified, and no submission crashes the evaluator (graspnetAPI crashes on an empty one).

Every number comes from :class:`benchmark.protocol.Protocol`, the gripper included (``Protocol.gripper``,
:class:`~graspnet_planar.gripper.GripperSpec`'s default: graspnetAPI's ``collision_detection``
constants: height 0.02, finger base 0.02, finger thickness 0.01, palm 0.01).

What graspnetAPI does, step by step, and how we reproduce it
------------------------------------------------------------
Read from graspnetAPI 1.2.11 (``graspnet_eval.py``, ``utils/eval_utils.py``, ``grasp.py``) and
grasp_nms 1.0.2 (``graspnms.cpp``, ``grasp_nms.pyx``); our own words.

Ground truth (``eval_scene`` set-up; ``get_scene_models``, ``get_model_poses``).
    The object list is the XML of annotation 0 (``get_scene_models(scene_id, ann_id=0)``), in XML
    order; the models are the ``nontextured.ply`` points voxel-downsampled once
    (``voxel_sample_points``, open3d, voxel ``voxel_size``; here
    :func:`~graspnet_planar.scoring.collision.voxel_down_sample`, the same centroids, sorted
    instead of open3d's hash order) and the dex-net models (``textured.sdf``; here
    :class:`~graspnet_planar.scoring.sdf.SdfContactFinder`). For each view the poses come from that
    view's XML (``get_model_poses``) and are paired with the models *by position* (a view whose XML
    lists other objects is paired as graspnetAPI pairs it). ``eval_utils.parse_posevector`` stores
    each pose in a **float32** matrix: we round the poses through float32 too and use those values
    everywhere graspnetAPI does (model points, the dex-net object frame).
    The table is ``create_table_points(1, 1, 0.05, dx=-0.5, dy=-0.5, dz=-0.05, grid_size=0.008)``
    (:func:`~graspnet_planar.scoring.collision.table_slab_points` with ``table_size`` /
    ``table_grid``), posed by ``np.linalg.inv(np.matmul(cam0_wrt_table, camera_poses[view]))``,
    computed with the same numpy calls (a general LU inverse, not a rigid inverse, so the last
    bits agree). Points are moved with graspnetAPI's ``transform_points`` expression
    (``np.matmul(T, [p, 1]ᵀ)ᵀ``) so BLAS rounds them identically. graspnetAPI computes this pose
    in the dtype of the ``.npy`` files; our reader returns float64 (exact for float64 files; a
    float32 file would move the table by ~1e-8 m in graspnetAPI).

1. Width clip (``eval_scene``).
    ``width < 0 → 0`` and ``width > max_width → max_width``, on the dump array in its own dtype,
    in place. Here: new arrays; ``stored_dtype`` says which dtype graspnetAPI would have seen
    (a float32 dump clips to ``float32(0.1)`` and compares in float32). Widths are never negative
    in a :class:`~graspnet_planar.grasps.Grasps6D`.
2. NMS (``GraspGroup.nms(0.03, 30.0/180*np.pi)`` → grasp_nms ``nms_grasp``).
    The 17 columns are copied to float64. The order is C++ ``std::sort`` of (index, score) with
    ``a.score > b.score`` — descending, *unstable*: tied scores come out in the order libstdc++'s
    introsort leaves them (median-of-three quicksort down to 16-element blocks, heap sort past
    ``2·⌊log2 n⌋`` levels, then insertion sort). We replay that algorithm exactly when scores tie
    (:func:`_libstdcxx_sort_descending`); without ties any sort gives the same order. Greedy:
    walking that order, each surviving grasp removes every later survivor with
    ``t < nms_translation`` **and** ``r < rotation`` (both strict), where
    ``t = sqrt((dx² + dy²) + dz²)`` and ``r = acos(0.5·(clip(trace(R_i R_jᵀ), −1, 3) − 1))``,
    the diagonal of ``R_i R_jᵀ`` accumulated as ``(R_a0·S_a0 + R_a1·S_a1) + R_a2·S_a2`` and the
    trace as ``(d0 + d1) + d2``, in double; the threshold is ``nms_rotation_deg / 180 · π`` as
    graspnetAPI writes it. A removed grasp removes nothing. No jaw symmetry: a 180° flip about the
    approach is 180° apart. The output keeps the sorted order. We evaluate the same expressions
    in numpy, only on candidate pairs: a KD-tree on ``(t, s·R)`` in 12-D returns every pair that
    can pass both thresholds (``‖ΔR‖_F² < 4 − 4 cos r``), and ``math.acos`` (libm, as C++'s
    ``acos``) decides where numpy's ``arccos`` lands within 1e-9 of the threshold. Exact against
    grasp_nms on tie-heavy sets, including the order.
3. Assignment (``eval_grasp``, ``compute_closest_points``).
    Each kept grasp goes to the object owning the nearest posed voxelised model point to its
    *translation* (``np.argmin`` of ``np.linalg.norm``: first index on exact ties; no distance
    threshold: a grasp in free space still gets its nearest object). graspnetAPI allocates
    N×M×3 float64; we query a KD-tree (two neighbours) and recompute ``np.linalg.norm`` over the
    near-tied candidates only.
4. Per-object top (``GraspGroup.sort_by_score``, then ``[:10]``).
    ``np.argsort(score)[::-1]`` (ascending numpy argsort, default kind, reversed: ties come out
    in reverse of numpy's order) on the object's grasps in NMS order; keep ``per_object_top``.
    We make the same numpy call on the same float64 values in the same order.
5. Global cut (``eval_grasp``).
    ``min_score`` = the ``min(49, n − 1)``-th largest pooled score (hard-coded 49 in
    graspnetAPI = ``top_k − 1`` here); each object keeps its grasps with ``score >= min_score``
    (ties can keep more than ``top_k``; a scene with few objects never reaches ``top_k``).
6. Collision (``collision_detection``).
    Per object, the scene points (all posed voxelised model points, then the posed table slab)
    cropped to that object's posed-model bounding box ± ``crop_margin``, strictly
    (``min − margin < p < max + margin`` per axis), against the gripper boxes with graspnetAPI's
    inequalities (:class:`~graspnet_planar.scoring.collision.PointCollisionChecker`);
    ``empty`` = fewer than ``empty_threshold`` points between the fingers (table points count);
    graspnetAPI's mask is ``collision | empty``. The ``height`` column is ignored (fixed 0.02).
    We also drop the points no gripper of the object can reach (outside the cube of the
    grippers' reach), which changes no count, and decide grasps that cannot reach the crop box at
    all without testing: no collision, nothing between the fingers.
7. Force closure (``collision_detection(return_dexgrasps=True)``, ``get_grasp_score``).
    Only for grasps that neither collide nor are empty (others score −1). The dex-net grasp is
    built per grasp with graspnetAPI's numpy calls: fingertip centre ``R·[depth, 0, 0]ᵀ + t``
    moved by ``np.linalg.inv(pose)`` of the float32 pose (a float32 inverse), closing axis =
    column 1 of ``poseᵀ[:3, :3]·R`` (``matrix_to_dexnet_params``' binormal), width = the clipped
    width. :class:`~graspnet_planar.scoring.sdf.SdfContactFinder` closes the jaws as dex-net's
    ``close_fingers``; ``get_grasp_score`` walks μ = 1.2, 1.0, …, 0.2 and returns the last μ
    before the first failure (−1 if 1.2 fails). With fixed contacts the test
    ``α > arctan(μ)`` is monotone in μ, so that is the smallest passing μ of the list
    (:func:`~graspnet_planar.scoring.contacts.friction_grid_score`).
8. Ranking and precision (``eval_scene``).
    Per-object lists in model order, concatenated, sorted by ``np.argsort(-score)`` (the same
    call here); ``P@k[k−1, μ] = #{i < min(k, n): 0 < s_i <= μ} / k`` for k = 1 … ``top_k``
    (denominator k even when n < k). A view with no evaluated grasp gives zeros.

Known quirks, and what we do
    * An empty prediction crashes graspnetAPI (``IndexError`` at ``remain_mask[min(49, -1)]``):
      we return zeros (what a view with no surviving grasp gives in graspnetAPI).
    * A rotation whose closing axis has ``|‖y‖ − 1| > 1e-5`` in the object frame crashes dex-net
      ("Illegal grasp axis"); :class:`~graspnet_planar.grasps.Grasps6D` rejects such rotations
      before the evaluator sees them.
    * dex-net's SDF outside its grid uses 1000 random surface nodes; ours uses all of them
      (only matters for SDFs padded by fewer than ~3 cells; see :mod:`graspnet_planar.scoring.sdf`).
    * Poses: we round our quaternion → matrix to float32; graspnetAPI goes quaternion → Euler
      angles (degrees) → matrix first, so an entry can differ in its last float32 bit near 0
      (seen: ≤ 3e-16 absolute).
    * Grasps deeper than 1e6 m are not tested for collision (they can never score: their
      fingertips are that far from every object); they count as empty. Coordinates too large to
      square are handled without overflow (graspnetAPI's ``inf`` distances give the same
      decisions).
    * Our voxelised points are sorted, open3d's are in hash order: an *exact* distance tie
      between points of two objects could be broken differently (never seen in practice).
    * Gripper-frame coordinates are computed without BLAS (graspnetAPI: ``np.matmul``), so a
      point within ~1 ulp of a gripper face could fall on the other side.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmark.protocol import Protocol
from graspnet_planar.arrays import readonly
from graspnet_planar.errors import ConfigError, SourceDataError
from graspnet_planar.geometry.points import table_slab_points, voxel_down_sample
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.collision import PointCollisionChecker
from graspnet_planar.scoring.contacts import friction_grid_score
from graspnet_planar.scoring.sdf import SdfContactFinder
from graspnet_planar.sources.graspnet import GraspNetDataset

__all__ = ["SceneGroundTruth", "ViewEvaluation", "evaluate_scene", "evaluate_view", "grasp_nms", "grasp_nms_order"]

log = logging.getLogger(__name__)

_FloatArray = npt.NDArray[np.float64]
_IntArray = npt.NDArray[np.int64]

#: libstdc++'s ``_S_threshold``: introsort leaves blocks of at most this many to insertion sort.
_STL_THRESHOLD = 16
#: Relative slack of the KD-tree queries that gather candidates for an exact test.
_SLACK = 1e-9
#: Grasp depths beyond this (metres) are not tested for collision: such a grasp scores −1.
_MAX_REACH = 1e6
#: Samples per jaw the SDF march examines per pass (results do not depend on it; fewer passes
#: suit the few grasps per object that reach force closure).
_SDF_BLOCK = 32
#: Candidate pairs of the NMS tested per batch (bounds the temporaries).
_PAIR_BATCH = 1 << 18
#: NMS gathers all candidate pairs at once up to this many (~16 bytes each), else works in blocks.
_MAX_PAIRS = 20_000_000
#: Grasps per block (in rank order) of the memory-bounded NMS.
_NMS_BLOCK = 64



# ---------------------------------------------------------------------------------------------
# graspnetAPI's numpy expressions, called the same way so the last bits agree


def _transform_points(points: npt.NDArray[Any], trans: npt.NDArray[Any]) -> _FloatArray:
    """``eval_utils.transform_points``: ``np.matmul(trans, [points, 1]ᵀ)ᵀ[:, :3]``."""
    ones = np.ones([points.shape[0], 1], dtype=points.dtype)
    homogeneous = np.concatenate([points, ones], axis=-1)
    return np.matmul(trans, homogeneous.T).T[:, :3]


def _libstdcxx_sort_descending(keys: list[float], depth_limit: int | None = None) -> list[int]:
    """Indices ``0 … n−1`` in the order libstdc++'s ``std::sort`` leaves them under
    ``key[a] > key[b]`` (grasp_nms's ``reverse_argsort``), ties included.

    A line-by-line replay of ``std::__sort`` (``bits/stl_algo.h``, unchanged from GCC 4 to 14):
    ``__introsort_loop`` with depth limit ``2·⌊log2 n⌋``, ``__unguarded_partition_pivot``
    (median of ``first+1``, ``mid``, ``last−1`` moved to ``first``), ``__partial_sort`` (heap
    sort) past the depth limit, then ``__final_insertion_sort``. ``depth_limit`` overrides the
    depth limit (to exercise the heap-sort path in tests).
    """
    a = list(range(len(keys)))
    k = keys

    def adjust_heap(first: int, hole: int, length: int, value: int) -> None:
        top = hole
        child = hole
        while child < (length - 1) // 2:
            child = 2 * (child + 1)
            if k[a[first + child]] > k[a[first + child - 1]]:
                child -= 1
            a[first + hole] = a[first + child]
            hole = child
        if (length & 1) == 0 and child == (length - 2) // 2:
            child = 2 * (child + 1)
            a[first + hole] = a[first + child - 1]
            hole = child - 1
        value_key = k[value]
        parent = (hole - 1) // 2
        while hole > top and k[a[first + parent]] > value_key:
            a[first + hole] = a[first + parent]
            hole = parent
            parent = (hole - 1) // 2
        a[first + hole] = value

    def heap_sort(first: int, last: int) -> None:  # __partial_sort(first, last, last)
        length = last - first
        if length >= 2:  # __make_heap
            parent = (length - 2) // 2
            while True:
                adjust_heap(first, parent, length, a[first + parent])
                if parent == 0:
                    break
                parent -= 1
        end = last
        while end - first > 1:  # __sort_heap
            end -= 1
            value = a[end]
            a[end] = a[first]
            adjust_heap(first, 0, end - first, value)

    def introsort_loop(first: int, last: int, depth: int) -> None:
        while last - first > _STL_THRESHOLD:
            if depth == 0:
                heap_sort(first, last)
                return
            depth -= 1
            # __move_median_to_first(first, first + 1, mid, last - 1)
            x, y, z = first + 1, first + (last - first) // 2, last - 1
            kx, ky, kz = k[a[x]], k[a[y]], k[a[z]]
            if kx > ky:
                pick = y if ky > kz else (z if kx > kz else x)
            elif kx > kz:
                pick = x
            elif ky > kz:
                pick = z
            else:
                pick = y
            a[first], a[pick] = a[pick], a[first]
            # __unguarded_partition(first + 1, last, first)
            pivot = k[a[first]]
            lo, hi = first + 1, last
            while True:
                while k[a[lo]] > pivot:
                    lo += 1
                hi -= 1
                while pivot > k[a[hi]]:
                    hi -= 1
                if not lo < hi:
                    break
                a[lo], a[hi] = a[hi], a[lo]
                lo += 1
            introsort_loop(lo, last, depth)
            last = lo

    def linear_insert(last: int) -> None:  # __unguarded_linear_insert
        value = a[last]
        value_key = k[value]
        prev = last - 1
        while value_key > k[a[prev]]:
            a[last] = a[prev]
            last = prev
            prev -= 1
        a[last] = value

    def insertion_sort(first: int, last: int) -> None:
        for i in range(first + 1, last):
            value = a[i]
            if k[value] > k[a[first]]:
                a[first + 1 : i + 1] = a[first:i]
                a[first] = value
            else:
                linear_insert(i)

    n = len(a)
    if n > 1:
        introsort_loop(0, n, 2 * (n.bit_length() - 1) if depth_limit is None else depth_limit)
        if n > _STL_THRESHOLD:
            insertion_sort(0, _STL_THRESHOLD)
            for i in range(_STL_THRESHOLD, n):  # __unguarded_insertion_sort, inlined
                value = a[i]
                value_key = k[value]
                prev = i - 1
                if value_key > k[a[prev]]:
                    last = i
                    while value_key > k[a[prev]]:
                        a[last] = a[prev]
                        last = prev
                        prev -= 1
                    a[last] = value
        else:
            insertion_sort(0, n)
    return a


def grasp_nms_order(score: npt.ArrayLike) -> _IntArray:
    """The order in which grasp_nms visits grasps: descending score, ties as libstdc++ leaves them.

    Parameters
    ----------
    score : (n,) float
        Predicted scores (graspnetAPI column 0, as float64).

    Returns
    -------
    (n,) int64
        Indices, best first.
    """
    s = np.asarray(score, dtype=np.float64).reshape(-1)
    if np.unique(s).size == s.size:  # no ties: the order is unique
        return np.argsort(-s, kind="stable").astype(np.int64)
    return np.asarray(_libstdcxx_sort_descending(s.tolist()), dtype=np.int64)


def _nms_space(grasps: Grasps6D, t_thresh: float, r_thresh: float) -> tuple[_FloatArray, float, float]:
    """Points, radius and Minkowski p of a KD-tree query that returns every pair of grasps that
    may be within both NMS thresholds (a superset; the exact test follows).

    A pair within them has ``‖t_i − t_j‖ < t`` and ``‖R_i − R_j‖_F² = ‖R_i‖² + ‖R_j‖² − 2 tr(R_i R_jᵀ)
    < 4 − 4 cos r`` (plus the slack of rotations orthonormal to 1e-5), so it is within
    ``sqrt(t² + (s·F)²)`` in the 12-D embedding ``(t, s·R)``: far fewer candidates than on
    translations alone. Coordinates too large to square go to a Chebyshev query on translations.
    """
    translation = grasps.translation
    n = translation.shape[0]
    if np.abs(translation).max() > 1e100:
        return translation, t_thresh * (1.0 + _SLACK), np.inf
    frobenius = math.sqrt(4.0 - 4.0 * math.cos(min(r_thresh, math.pi)) + 1e-4)
    scale = 0.5 * t_thresh / frobenius
    embedded = np.concatenate([translation, grasps.rotation.reshape(n, 9) * scale], axis=1)
    return embedded, math.hypot(t_thresh, scale * frobenius) * (1.0 + 1e-6), 2.0


class _SuppressionTest:
    """grasp_nms's ``iou(current, later).smaller(thresholds)`` on arrays of pairs, with the same
    double expressions in the same order (component-major copies make the gathers fast)."""

    def __init__(self, grasps: Grasps6D, t_thresh: float, r_thresh: float) -> None:
        n = len(grasps)
        self.t_comp = np.ascontiguousarray(grasps.translation.T)
        self.r_comp = np.ascontiguousarray(grasps.rotation.reshape(n, 9).T)
        self.t_thresh = t_thresh
        self.r_thresh = r_thresh

    def __call__(self, i: _IntArray, j: _IntArray) -> npt.NDArray[np.bool_]:
        t_comp, r_comp = self.t_comp, self.r_comp
        out = np.zeros(i.size, dtype=bool)
        for start in range(0, i.size, _PAIR_BATCH):
            a, b = i[start : start + _PAIR_BATCH], j[start : start + _PAIR_BATCH]
            with np.errstate(over="ignore", invalid="ignore"):
                dx, dy, dz = (t_comp[k][a] - t_comp[k][b] for k in range(3))
                near = np.flatnonzero(np.sqrt((dx * dx + dy * dy) + dz * dz) < self.t_thresh)
            a, b = a[near], b[near]
            # trace(R_a R_bᵀ): rm[c][c] accumulates k = 0, 1, 2; trace = (rm00 + rm11) + rm22
            diagonal = [
                (r_comp[3 * c][a] * r_comp[3 * c][b] + r_comp[3 * c + 1][a] * r_comp[3 * c + 1][b])
                + r_comp[3 * c + 2][a] * r_comp[3 * c + 2][b]
                for c in range(3)
            ]
            trace = (diagonal[0] + diagonal[1]) + diagonal[2]
            trace = np.where(trace > 3.0, 3.0, trace)
            trace = np.where(trace < -1.0, -1.0, trace)
            cosine = 0.5 * (trace - 1.0)
            angle = np.arccos(cosine)
            close = angle < self.r_thresh
            for u in np.flatnonzero(np.abs(angle - self.r_thresh) <= 1e-9).tolist():
                close[u] = math.acos(float(cosine[u])) < self.r_thresh  # libm, as the C++ acos
            out[start + near[close]] = True
        return out


def grasp_nms(grasps: Grasps6D, protocol: Protocol) -> _IntArray:
    """graspnetAPI's ``GraspGroup.nms(nms_translation, nms_rotation)`` (grasp_nms 1.0.2), exactly.

    Parameters
    ----------
    grasps : Grasps6D
        n grasps (rotation, translation, score are read).
    protocol : Protocol
        ``nms_translation`` (m) and ``nms_rotation_deg``.

    Returns
    -------
    (k,) int64
        Indices of the kept grasps, in grasp_nms's output order (descending score).

    Notes
    -----
    All candidate pairs are gathered at once when a sample of the grasps predicts at most
    :data:`_MAX_PAIRS` of them; denser submissions (e.g. thousands of copies of one grasp) are
    resolved block by block in rank order, each block's surviving grasps querying their own
    neighbours, so memory stays bounded. Both give the same result.
    """
    from scipy.spatial import cKDTree

    n = len(grasps)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    order = grasp_nms_order(np.asarray(grasps.score, dtype=np.float64))
    t_thresh = float(protocol.nms_translation)
    r_thresh = protocol.nms_rotation_deg / 180 * np.pi  # eval_grasp: 30.0/180*np.pi
    if not t_thresh > 0:  # nothing is closer than 0
        return order
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    points, radius, norm = _nms_space(grasps, t_thresh, r_thresh)
    tree = cKDTree(points, leafsize=32)
    suppresses = _SuppressionTest(grasps, t_thresh, r_thresh)
    removed = np.zeros(n, dtype=bool)

    sample = np.linspace(0, n - 1, min(n, 256)).astype(np.int64)
    expected = float(np.mean(tree.query_ball_point(points[sample], radius, p=norm, return_length=True))) * n / 2
    if expected <= _MAX_PAIRS:
        pairs = tree.query_pairs(radius, p=norm, output_type="ndarray").astype(np.int64)
        swap = rank[pairs[:, 0]] > rank[pairs[:, 1]]  # orient each pair earlier rank → later rank
        first = np.where(swap, pairs[:, 1], pairs[:, 0])
        second = np.where(swap, pairs[:, 0], pairs[:, 1])
        del pairs, swap
        close = suppresses(first, second)
        _greedy(first[close], second[close], order, rank, removed)
        return order[~removed[order]]

    for start in range(0, n, _NMS_BLOCK):
        sources = order[start : start + _NMS_BLOCK]
        sources = sources[~removed[sources]]  # removed grasps remove nothing
        if sources.size == 0:
            continue
        found = cKDTree(points[sources]).sparse_distance_matrix(tree, radius, p=norm, output_type="ndarray")
        first = sources[found["i"].astype(np.int64)]
        second = found["j"].astype(np.int64)
        del found
        later = (rank[second] > rank[first]) & ~removed[second]
        first, second = first[later], second[later]
        close = suppresses(first, second)
        _greedy(first[close], second[close], sources, rank, removed)
    return order[~removed[order]]


def _greedy(
    source: _IntArray, target: _IntArray, order: _IntArray, rank: _IntArray, removed: npt.NDArray[np.bool_]
) -> None:
    """Walk ``order`` (sources in rank order): a grasp not yet removed removes its targets.

    ``removed`` is updated in place; the order of the targets of one source does not matter.
    """
    if source.size == 0:
        return
    by_source = np.argsort(rank[source])
    source_rank = rank[source][by_source]
    target = target[by_source]
    ranks = rank[order]
    starts = np.searchsorted(source_rank, ranks, side="left")
    stops = np.searchsorted(source_rank, ranks, side="right")
    has_edges = np.flatnonzero(stops > starts)
    for g, lo, hi in zip(order[has_edges].tolist(), starts[has_edges].tolist(), stops[has_edges].tolist(), strict=True):
        if not removed[g]:
            removed[target[lo:hi]] = True


# ---------------------------------------------------------------------------------------------
# ground truth


@dataclass(frozen=True, eq=False)
class SceneGroundTruth:
    """What graspnetAPI's ``eval_scene`` prepares once per scene and camera.

    Attributes
    ----------
    scene : int
    camera : str
    protocol_name : str
        The protocol the points were voxelised for.
    object_ids : (k,) int64
        The objects of annotation 0's XML, in its order (graspnetAPI's model list).
    model_points : tuple of (m_i, 3) float64
        ``nontextured.ply`` points voxel-downsampled to ``voxel_size``, object frame, metres.
    contact_finders : tuple of SdfContactFinder
        Each object's ``textured.sdf`` contact finder (dex-net's ``close_fingers``).
    object_poses : dict int → (k, 4, 4) float32
        Per view, object → camera poses from the view's XML, float32 as graspnetAPI stores them,
        paired with ``object_ids`` by position.
    table_poses : dict int → (4, 4) float64
        Per view, table → camera: ``np.linalg.inv(cam0_wrt_table @ camera_poses[view])``.
    table_points : (t, 3) float64
        The table slab in the table frame (``table_size``, ``table_grid``).
    """

    scene: int
    camera: str
    protocol_name: str
    object_ids: _IntArray
    model_points: tuple[_FloatArray, ...]
    contact_finders: tuple[SdfContactFinder, ...]
    object_poses: Mapping[int, npt.NDArray[np.float32]]
    table_poses: Mapping[int, _FloatArray]
    table_points: _FloatArray
    _view_cache: dict[int, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def views(self) -> list[int]:
        """View (annotation) ids with ground truth, ascending."""
        return sorted(self.object_poses)

    @classmethod
    def load(cls, dataset: GraspNetDataset, scene: int, camera: str, protocol: Protocol) -> SceneGroundTruth:
        """Read a scene's models, SDFs, poses and table, as ``eval_scene`` does before its loop.

        Parameters
        ----------
        dataset : GraspNetDataset
        scene : int
        camera : str
            ``realsense`` or ``kinect``.
        protocol : Protocol
            ``voxel_size``, ``table_size`` and ``table_grid`` are read.

        Raises
        ------
        SourceDataError
            If annotation 0 is missing or a view's XML lists fewer objects than annotation 0's.
        """
        import scipy.spatial  # noqa: F401  (the KD-trees of every view: imported during set-up)

        views = dataset.view_ids(scene, camera)
        if 0 not in views:
            raise SourceDataError(
                f"scene {scene} {camera}: annotation 0 is missing (graspnetAPI takes the object list from it)"
            )
        object_ids = np.asarray(dataset.annotation(scene, camera, 0).object_ids, dtype=np.int64)
        model_points, finders = [], []
        for object_id in object_ids.tolist():
            points = voxel_down_sample(dataset.model(object_id).points, protocol.voxel_size)
            model_points.append(readonly(points))
            finder = SdfContactFinder(dataset.model_sdf(object_id), block_samples=_SDF_BLOCK)
            # build the SDF's lookup tables now (set-up), not during the first view
            finder.find_contacts(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), np.zeros(1))
            finders.append(finder)
        camera_poses = dataset.camera_poses(scene, camera)
        align = dataset.cam0_wrt_table(scene, camera)
        object_poses, table_poses = {}, {}
        for view in views:
            ann = dataset.annotation(scene, camera, view)
            if len(ann.object_ids) < len(object_ids):
                raise SourceDataError(
                    f"scene {scene} {camera} view {view}: the XML lists {len(ann.object_ids)} objects, "
                    f"annotation 0 lists {len(object_ids)}"
                )
            if not np.array_equal(ann.object_ids[: len(object_ids)], object_ids):
                log.warning(
                    "scene %d %s view %d: XML objects %s differ from annotation 0's %s; pairing by position "
                    "as graspnetAPI does",
                    scene, camera, view, ann.object_ids.tolist(), object_ids.tolist(),
                )  # fmt: skip
            if view >= len(camera_poses):
                raise SourceDataError(
                    f"scene {scene} {camera}: view {view} has no camera pose ({len(camera_poses)} poses)"
                )
            object_poses[view] = readonly(np.asarray(ann.poses[: len(object_ids)], dtype=np.float32))
            table_poses[view] = readonly(np.linalg.inv(np.matmul(align, camera_poses[view])))
        sx, sy, sz = protocol.table_size
        table = table_slab_points(sx, sy, sz, offset=(-sx / 2, -sy / 2, -sz), grid_size=protocol.table_grid)
        return cls(
            scene=int(scene),
            camera=str(camera),
            protocol_name=protocol.name,
            object_ids=readonly(object_ids),
            model_points=tuple(model_points),
            contact_finders=tuple(finders),
            object_poses=object_poses,
            table_poses=table_poses,
            table_points=readonly(table),
        )

    def _posed_models(self, view: int) -> tuple[list[_FloatArray], _FloatArray, _IntArray, Any]:
        """Posed model points of a view, their concatenation, the owner of each point and a KD-tree."""
        cached = self._view_cache.get(view)
        if cached is not None:
            return cached  # type: ignore[no-any-return]
        from scipy.spatial import cKDTree

        poses = self.object_poses[view]
        posed = [_transform_points(points, poses[i]) for i, points in enumerate(self.model_points)]
        scene = np.concatenate(posed) if posed else np.zeros((0, 3))
        owner = np.concatenate([np.full(len(p), i, dtype=np.int64) for i, p in enumerate(posed)] or [np.zeros(0, int)])
        out = (posed, scene, owner, cKDTree(scene) if len(scene) else None)
        self._view_cache.clear()  # one view at a time: bounded memory
        self._view_cache[view] = out
        return out


# ---------------------------------------------------------------------------------------------
# results


@dataclass(frozen=True, eq=False)
class ViewEvaluation:
    """The outcome of one view: graspnetAPI's accuracy array and the grasps behind it.

    Attributes
    ----------
    precision : (top_k, n_mu) float64
        ``P@k`` for k = 1 … top_k (rows) and each friction coefficient (columns, ascending):
        graspnetAPI's ``grasp_accuracy`` of this annotation.
    grasp_index : (m,) int64
        The evaluated grasps (after NMS, per-object top and the global cut) as indices into the
        input, in rank order (descending predicted score, numpy's tie order).
    object_index : (m,) int64
        Position of each one's assigned object in :attr:`SceneGroundTruth.object_ids`.
    object_id : (m,) int64
        The assigned object's id.
    score : (m,) float64
        Predicted score.
    collision : (m,) bool
        A finger or the palm touches scene points.
    empty : (m,) bool
        Fewer than ``empty_threshold`` points between the fingers.
    friction_coefficient : (m,) float64
        Smallest passing μ of the protocol's list, −1 for a failure (collision, empty, no
        contacts or not in force closure at the largest μ).
    nms_index : (k,) int64
        The grasps NMS kept, as input indices, in NMS order.
    nms_object_index : (k,) int64
        The object each of them was assigned to (position in ``object_ids``).
    reachable : (m,) bool
        The evaluated grasp's gripper reaches its object's crop box; False means no scene point is
        near it (graspnetAPI counts such a grasp as empty). Read only by explanations
        (:mod:`benchmark.explain`); no score depends on it.
    """

    precision: _FloatArray
    grasp_index: _IntArray
    object_index: _IntArray
    object_id: _IntArray
    score: _FloatArray
    collision: npt.NDArray[np.bool_]
    empty: npt.NDArray[np.bool_]
    friction_coefficient: _FloatArray
    nms_index: _IntArray
    nms_object_index: _IntArray
    reachable: npt.NDArray[np.bool_]

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            arr = getattr(self, name)
            if isinstance(arr, np.ndarray):
                arr.setflags(write=False)

    @property
    def success(self) -> npt.NDArray[np.bool_]:
        """(m,) bool: the grasp scored a μ in the list (neither colliding, empty nor failing)."""
        return self.friction_coefficient > 0

    @classmethod
    def empty_view(cls, protocol: Protocol) -> ViewEvaluation:
        """The result of a view with no grasps: zero precision."""
        z = np.zeros(0, dtype=np.int64)
        return cls(
            precision=np.zeros((protocol.top_k, len(protocol.friction_coefficients))),
            grasp_index=z,
            object_index=z.copy(),
            object_id=z.copy(),
            score=np.zeros(0),
            collision=np.zeros(0, dtype=bool),
            empty=np.zeros(0, dtype=bool),
            friction_coefficient=np.zeros(0),
            nms_index=z.copy(),
            nms_object_index=z.copy(),
            reachable=np.zeros(0, dtype=bool),
        )


# ---------------------------------------------------------------------------------------------
# the evaluation


def _nearest_object(query: _FloatArray, scene: _FloatArray, owner: _IntArray, tree: Any) -> _IntArray:
    """``seg_mask[compute_closest_points(query, scene)]`` without the N×M×3 array.

    The KD-tree's two nearest neighbours settle a grasp whose nearest point is clearly nearer
    than the next; near ties (and distances that overflow) are recomputed with graspnetAPI's
    ``np.linalg.norm`` over the candidates in index order, so ``np.argmin`` picks the same point.
    """
    n = query.shape[0]
    if scene.shape[0] == 1:
        return np.zeros(n, dtype=np.int64) + owner[0]
    with np.errstate(over="ignore", invalid="ignore"):
        dist, index = tree.query(query, k=2)
    index = index[:, 0].astype(np.int64)
    radius = dist[:, 0] * (1.0 + 1e-7) + 1e-12
    unsure = np.flatnonzero(~np.isfinite(radius) | ~(dist[:, 1] > radius))
    for row in unsure.tolist():
        if np.isfinite(radius[row]):
            candidates = np.asarray(tree.query_ball_point(query[row], radius[row], return_sorted=True), dtype=np.int64)
        else:
            candidates = np.arange(scene.shape[0])
        with np.errstate(over="ignore", invalid="ignore"):
            norms = np.linalg.norm(query[row][None, :] - scene[candidates], axis=-1)
        index[row] = candidates[np.argmin(norms)]
    return owner[index]


def _in_open_box(points: _FloatArray, low: _FloatArray, high: _FloatArray) -> npt.NDArray[np.bool_]:
    """``collision_detection``'s crop: ``low < p < high`` on every axis (strict)."""
    return (
        (points[:, 0] > low[0]) & (points[:, 0] < high[0])
        & (points[:, 1] > low[1]) & (points[:, 1] < high[1])
        & (points[:, 2] > low[2]) & (points[:, 2] < high[2])
    )  # fmt: skip


def _near_grippers(points: _FloatArray, grasps: Grasps6D, gripper: GripperSpec) -> npt.NDArray[np.bool_]:
    """(m,) bool: the point lies, within 1e-9 m, in the gripper-frame bounding box of some
    grasp's regions (fingers, palm, closing region); a point outside all of them is in no region.

    Memory: (n, m) per coordinate; called with one object's grasps (at most ``per_object_top``
    plus score ties).
    """
    keep = np.zeros(points.shape[0], dtype=bool)
    tolerance = 1e-9
    back = gripper.palm_back - tolerance
    for start in range(0, len(grasps), 16):
        part = grasps[start : start + 16]
        front = np.maximum(part.depth, -gripper.finger_base) + tolerance
        side = part.width / 2.0 + gripper.finger_thickness + tolerance
        half_height = gripper.finger_height / 2.0 + tolerance
        local = np.matmul(points[None, :, :] - part.translation[:, None, :], part.rotation)  # (n, m, 3)
        x, y, z = local[:, :, 0], local[:, :, 1], local[:, :, 2]
        inside = (np.abs(z) < half_height) & (x > back) & (x < front[:, None]) & (np.abs(y) < side[:, None])
        keep |= inside.any(axis=0)
    return keep


def _gripper_reach(grasps: Grasps6D, gripper: GripperSpec) -> _FloatArray:
    """(n,) float64: a radius around each grasp point holding every gripper region (metres).

    The regions span ``−(base + palm) … depth`` along the approach, ``width/2 + thickness``
    along the closing axis and ``height/2`` across, so their farthest point is within the sum.
    """
    reach = (
        np.maximum(grasps.depth, -gripper.palm_back)
        + grasps.width / 2.0
        + gripper.finger_thickness
        + gripper.finger_height / 2.0
    )
    return reach * (1.0 + 1e-9) + 1e-12


def _can_reach(grasps: Grasps6D, reach: _FloatArray, low: _FloatArray, high: _FloatArray) -> npt.NDArray[np.bool_]:
    """(n,) bool: the gripper may touch the box ``(low, high)`` (False = provably not).

    Grasps deeper than :data:`_MAX_REACH` are not tested in floating point (they can never
    score: their fingertips are that far from every object).
    """
    with np.errstate(over="ignore", invalid="ignore"):
        offset = grasps.translation - np.clip(grasps.translation, low, high)
        distance = np.sqrt((offset * offset).sum(axis=1))
    return (distance <= reach) & (grasps.depth <= _MAX_REACH)


def _dexnet_frame(
    rotation: _FloatArray, translation: _FloatArray, depth: _FloatArray, pose: npt.NDArray[np.float32]
) -> tuple[_FloatArray, _FloatArray]:
    """Fingertip centres and closing axes in the object frame, as ``collision_detection`` builds
    its dex-net grasps (one grasp at a time, the same numpy calls)."""
    n = rotation.shape[0]
    centers = np.empty((n, 3))
    axes = np.empty((n, 3))
    inverse = np.linalg.inv(pose)  # float32, as np.linalg.inv(obj_pose) in graspnetAPI
    for g in range(n):
        r = np.ascontiguousarray(rotation[g])
        center = np.array([depth[g], 0, 0]).reshape([3, 1])
        center = np.dot(r, center).reshape([3])
        center = (center + translation[g]).reshape([1, 3])
        centers[g] = _transform_points(center, inverse).reshape([3])
        axes[g] = np.dot(pose[:3, :3].T, r)[:, 1]
    return centers, axes


def _precision(friction: _FloatArray, protocol: Protocol) -> _FloatArray:
    """``eval_scene``'s accuracy loop for ranked min-μ scores."""
    top_k = protocol.top_k
    mus = protocol.friction_coefficients
    out = np.zeros((top_k, len(mus)))
    n = friction.shape[0]
    ks = np.arange(1, top_k + 1)
    for j, mu in enumerate(mus):
        hits = ((friction <= mu) & (friction > 0)).astype(int)
        cumulative = np.concatenate([[0], np.cumsum(hits)])
        out[:, j] = cumulative[np.minimum(ks, n)] / ks
    return out


def evaluate_view(
    grasps: Grasps6D,
    gt: SceneGroundTruth,
    view: int,
    protocol: Protocol,
    *,
    stored_dtype: npt.DTypeLike = np.float64,
) -> ViewEvaluation:
    """Score one view's predicted grasps as graspnetAPI's ``eval_scene`` scores one annotation.

    Parameters
    ----------
    grasps : Grasps6D
        Predicted grasps in the view's camera frame (metres); score, width, depth, rotation and
        translation are read (``height`` and ``object_id`` are ignored, as in graspnetAPI).
        Never modified.
    gt : SceneGroundTruth
        The scene and camera's ground truth (loaded with the same protocol).
    view : int
        Annotation id.
    protocol : Protocol
    stored_dtype : dtype
        The dtype graspnetAPI would read the predictions in (the ``.npy`` dtype): the width
        clip writes ``stored_dtype(max_width)`` (``float32(0.1)`` for float32 dumps).

    Returns
    -------
    ViewEvaluation
        ``precision`` (top_k, n_mu) and the evaluated grasps.

    Raises
    ------
    ConfigError
        If ``gt`` was loaded for another protocol or has no such view.
    """
    if gt.protocol_name != protocol.name:
        raise ConfigError(f"ground truth was loaded for protocol {gt.protocol_name!r}, not {protocol.name!r}")
    if view not in gt.object_poses:
        raise ConfigError(f"scene {gt.scene} {gt.camera}: no ground truth for view {view} (views: {gt.views})")
    if not isinstance(grasps, Grasps6D):
        raise ConfigError(f"evaluate_view expects Grasps6D, got {type(grasps).__name__}")
    gripper = protocol.gripper
    if len(grasps) == 0:
        return ViewEvaluation.empty_view(protocol)

    score: _FloatArray = np.asarray(grasps.score, dtype=np.float64)

    # 1. width clip, in the stored dtype (new arrays; graspnetAPI clips in place)
    limit = float(np.asarray(protocol.max_width, dtype=stored_dtype))
    width = np.where(grasps.width > limit, limit, grasps.width)
    width = np.where(width < 0, 0.0, width)

    # 2. NMS
    kept = grasp_nms(grasps, protocol)

    # 3. assignment to the nearest posed model point
    posed, scene_points, owner, tree = gt._posed_models(view)
    if tree is None:
        return ViewEvaluation.empty_view(protocol)
    assigned = _nearest_object(grasps.translation[kept], scene_points, owner, tree)

    # 4. per-object sort_by_score and top; 5. the global cut
    per_object = []
    for i in range(len(gt.object_ids)):
        members = kept[assigned == i]
        order = np.argsort(score[members])[::-1]  # GraspGroup.sort_by_score
        per_object.append(members[order][: protocol.per_object_top])
    pooled = np.concatenate(per_object)
    pooled_scores = score[pooled]
    cut_rank = np.argsort(pooled_scores)[::-1]
    min_score = pooled_scores[cut_rank[min(protocol.top_k - 1, len(cut_rank) - 1)]]
    selected = [members[score[members] >= min_score] for members in per_object]

    # 6. collision per object on the cropped scene points; 7. force closure
    # the table is moved whole (BLAS rounds a column differently with another matrix width),
    # then thinned to the union of the crop boxes before the per-object crops
    table = _transform_points(gt.table_points, gt.table_poses[view])
    margin = protocol.crop_margin
    boxes = {}
    for i, members in enumerate(selected):
        if members.size:
            boxes[i] = (posed[i].min(axis=0) - margin, posed[i].max(axis=0) + margin)
    union_low = np.min([b[0] for b in boxes.values()], axis=0)
    union_high = np.max([b[1] for b in boxes.values()], axis=0)
    table = table[_in_open_box(table, union_low, union_high)]
    poses = gt.object_poses[view]
    evaluated = grasps[np.concatenate(selected)].replace(width=width[np.concatenate(selected)])
    reach_all = _gripper_reach(evaluated, gripper)
    parts = []
    offset = 0
    for i, members in enumerate(selected):
        if members.size == 0:
            continue
        low, high = boxes[i]
        subset = evaluated[offset : offset + members.size]
        reach = reach_all[offset : offset + members.size]
        offset += members.size
        # a gripper that cannot reach the crop box touches none of its points: no collision,
        # nothing between the fingers (and no dex-net grasp can score that far from the object)
        reachable = _can_reach(subset, reach, low, high)
        collision = np.zeros(members.size, dtype=bool)
        empty = np.full(members.size, protocol.empty_threshold > 0)
        friction = np.full(members.size, -1.0)
        check = np.flatnonzero(reachable)
        if check.size:
            # the crop (strict, graspnetAPI's), thinned to the points near some gripper: points
            # outside every gripper's bounding box lie in no region, so no count changes
            workspace = np.concatenate(
                [scene_points[_in_open_box(scene_points, low, high)], table[_in_open_box(table, low, high)]]
            )
            workspace = workspace[_near_grippers(workspace, subset[check], gripper)]
            checker = PointCollisionChecker(workspace, gripper, empty_threshold=protocol.empty_threshold)
            result = checker.check(subset[check])
            collision[check], empty[check] = result.collision, result.empty
            ok = check[result.ok]
            if ok.size:
                centers, axes = _dexnet_frame(subset.rotation[ok], subset.translation[ok], subset.depth[ok], poses[i])
                contacts = gt.contact_finders[i].find_contacts(centers, axes, subset.width[ok])
                friction[ok] = friction_grid_score(contacts, protocol.friction_coefficients)
        parts.append((members, np.full(members.size, i, dtype=np.int64), collision, empty, friction, reachable))

    # 8. scene-level ranking and precision
    grasp_index = np.concatenate([p[0] for p in parts])
    object_index = np.concatenate([p[1] for p in parts])
    collision = np.concatenate([p[2] for p in parts])
    empty = np.concatenate([p[3] for p in parts])
    friction = np.concatenate([p[4] for p in parts])
    reachable_all = np.concatenate([p[5] for p in parts])
    ranked_score = score[grasp_index]
    rank = np.argsort(-ranked_score)  # eval_scene: np.argsort(-grasp_confidence)
    friction = friction[rank]
    return ViewEvaluation(
        precision=_precision(friction, protocol),
        grasp_index=grasp_index[rank],
        object_index=object_index[rank],
        object_id=gt.object_ids[object_index[rank]].copy(),
        score=ranked_score[rank],
        collision=collision[rank],
        empty=empty[rank],
        friction_coefficient=friction,
        nms_index=kept,
        nms_object_index=assigned,
        reachable=reachable_all[rank],
    )


def evaluate_scene(
    gt: SceneGroundTruth,
    predictions: Mapping[int, Grasps6D],
    protocol: Protocol,
    *,
    stored_dtype: npt.DTypeLike = np.float64,
) -> _FloatArray:
    """Score a scene's predictions view by view (``eval_scene``'s accuracy list as one array).

    Parameters
    ----------
    gt : SceneGroundTruth
    predictions : mapping int → Grasps6D
        Predicted grasps per view id (camera frame of that view).
    protocol : Protocol
    stored_dtype : dtype
        See :func:`evaluate_view`.

    Returns
    -------
    (n_views, top_k, n_mu) float64
        ``P@k`` per view, rows in ascending view id of ``predictions``.
    """
    views = sorted(predictions)
    out = np.zeros((len(views), protocol.top_k, len(protocol.friction_coefficients)))
    for row, view in enumerate(views):
        out[row] = evaluate_view(predictions[view], gt, view, protocol, stored_dtype=stored_dtype).precision
    return out
