"""graspnetAPI's grasp NMS (``grasp_nms``, C++), replayed exactly: libstdc++'s sort of the scores and
the greedy suppression in that order (see :mod:`benchmark.evaluate` for why each step is as it is)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from benchmark.protocol import Protocol
from graspnet_planar.grasps import Grasps6D

__all__ = ["grasp_nms", "grasp_nms_order"]

_FloatArray = npt.NDArray[np.float64]
_IntArray = npt.NDArray[np.int64]

#: libstdc++'s ``_S_threshold``: introsort leaves blocks of at most this many to insertion sort.
_STL_THRESHOLD = 16
#: Relative slack of the KD-tree queries that gather candidates for an exact test.
_SLACK = 1e-9
#: Candidate pairs of the NMS tested per batch (bounds the temporaries).
_PAIR_BATCH = 1 << 18
#: NMS gathers all candidate pairs at once up to this many (~16 bytes each), else works in blocks.
_MAX_PAIRS = 20_000_000
#: Grasps per block (in rank order) of the memory-bounded NMS.
_NMS_BLOCK = 64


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
    from graspnet_planar.kdtree import ckdtree

    cKDTree = ckdtree()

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

    if n * (n - 1) // 2 <= _MAX_PAIRS:  # every pair fits: no need to estimate how many there are
        expected = 0.0
    else:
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
