"""The ground truth graspnetAPI's ``eval_scene`` prepares once per scene and camera (models, SDFs,
poses, the table), and its point transform written as graspnetAPI writes it (so the last bits agree)."""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmark.protocol import Protocol
from graspnet_planar.arrays import readonly
from graspnet_planar.errors import SourceDataError
from graspnet_planar.scoring.evaluator import EvaluatorScene, stacked_contact_finder, transform_points
from graspnet_planar.scoring.sdf import SdfContactFinder, StackedSdfContactFinder
from graspnet_planar.sources.graspnet import GraspNetDataset

__all__ = ["DEFAULT_GT_CACHE_MB", "GroundTruthCache", "SceneGroundTruth"]

log = logging.getLogger(__name__)

_FloatArray = npt.NDArray[np.float64]
_IntArray = npt.NDArray[np.int64]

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
    contact_search : StackedSdfContactFinder
        The same SDFs side by side: one contact search per view (built by :meth:`load`, else on
        first use).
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
        from graspnet_planar.kdtree import ckdtree

        ckdtree()  # the KD-trees of every view: imported during set-up

        views = dataset.view_ids(scene, camera)
        if 0 not in views:
            raise SourceDataError(
                f"scene {scene} {camera}: annotation 0 is missing (graspnetAPI takes the object list from it)"
            )
        object_ids = np.asarray(dataset.annotation(scene, camera, 0).object_ids, dtype=np.int64)
        models = [dataset.model(object_id) for object_id in object_ids.tolist()]
        evaluator = EvaluatorScene.build(
            object_ids.tolist(), [m.points for m in models], [dataset.model_sdf(i) for i in object_ids.tolist()],
            protocol,
        )  # fmt: skip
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
        gt = cls(
            scene=int(scene),
            camera=str(camera),
            protocol_name=protocol.name,
            object_ids=readonly(object_ids),
            model_points=evaluator.model_points,
            contact_finders=evaluator.contact_finders,
            object_poses=object_poses,
            table_poses=table_poses,
            table_points=evaluator.table_points,
        )
        gt.contact_search.warm()  # the side-by-side SDF tables: set-up, not the first view
        return gt

    @cached_property
    def contact_search(self) -> StackedSdfContactFinder:
        return stacked_contact_finder(self.contact_finders)

    @property
    def nbytes(self) -> int:
        """Bytes held (model points, SDF grids with their lookup tables, poses, table)."""
        total = sum(p.nbytes for p in self.model_points) + sum(f.sdf.nbytes for f in self.contact_finders)
        total += sum(p.nbytes for p in self.object_poses.values()) + sum(p.nbytes for p in self.table_poses.values())
        return int(total + self.table_points.nbytes + self.object_ids.nbytes)

    def posed_models(self, view: int) -> tuple[list[_FloatArray], _FloatArray, _IntArray, Any]:
        """Posed model points of a view, their concatenation, the owner of each point and a KD-tree.

        Computed on each call (the evaluator asks once per view); the object holds no mutable state.
        """
        from graspnet_planar.kdtree import ckdtree

        cKDTree = ckdtree()

        poses = self.object_poses[view]
        posed = [transform_points(points, poses[i]) for i, points in enumerate(self.model_points)]
        scene = np.concatenate(posed) if posed else np.zeros((0, 3))
        owner = np.concatenate([np.full(len(p), i, dtype=np.int64) for i, p in enumerate(posed)] or [np.zeros(0, int)])
        return posed, scene, owner, cKDTree(scene) if len(scene) else None


#: Default memory bound of a :class:`GroundTruthCache` (``bench score --gt-cache-mb``, the server's
#: ``queue.gt_cache_mb``), MiB. A GraspNet scene with 10 objects holds ~150-400 MiB.
DEFAULT_GT_CACHE_MB = 2048

_Fingerprint = tuple[tuple[str, int, int], ...]


def _fingerprint(paths: list[Any]) -> _Fingerprint:
    """``(path, size, mtime_ns)`` of each file (``-1, -1`` where it is missing)."""
    out = []
    for path in paths:
        try:
            st = os.stat(path)
            out.append((str(path), st.st_size, st.st_mtime_ns))
        except OSError:
            out.append((str(path), -1, -1))
    return tuple(out)


class GroundTruthCache:
    """Scenes' :class:`SceneGroundTruth` kept between jobs: LRU, bounded by bytes, invalidated by the tree.

    A scene is loaded once per (tree, scene, camera, protocol point parameters) and reused while the
    files it was read from (:meth:`GraspNetDataset.scoring_files
    <graspnet_planar.sources.graspnet.GraspNetDataset.scoring_files>`) keep their size and mtime;
    a changed, added or removed file reloads it. Least recently used scenes are dropped while the
    held bytes (:attr:`SceneGroundTruth.nbytes`) exceed ``max_bytes``; a scene larger than the whole
    bound is returned but not kept. Thread-safe (one lock; loads run outside it).

    Attributes
    ----------
    loads : int
        Scenes loaded from files so far (misses); ``hits`` scenes served from memory.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = int(max_bytes)
        self.loads = 0
        self.hits = 0
        self._entries: OrderedDict[tuple[Any, ...], tuple[_Fingerprint, SceneGroundTruth]] = OrderedDict()
        self._lock = threading.Lock()

    @property
    def nbytes(self) -> int:
        """Bytes held now."""
        with self._lock:
            return sum(gt.nbytes for _, gt in self._entries.values())

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)

    def get(self, dataset: GraspNetDataset, scene: int, camera: str, protocol: Protocol) -> SceneGroundTruth:
        """The scene's ground truth, from memory when its files are unchanged (else loaded and kept)."""
        key = (str(dataset.root.resolve()), int(scene), str(camera), protocol.voxel_size,
               tuple(protocol.table_size), protocol.table_grid)  # fmt: skip
        with self._lock:
            held = self._entries.get(key)
        if held is not None:
            fingerprint, gt = held
            if _fingerprint(dataset.scoring_files(scene, camera, gt.object_ids.tolist())) == fingerprint:
                with self._lock:
                    if key in self._entries:
                        self._entries.move_to_end(key)
                    self.hits += 1
                log.info("scene %d %s: ground truth reused from memory", scene, camera)
                return gt
            log.info("scene %d %s: the tree changed; reloading the ground truth", scene, camera)
        t0 = time.perf_counter()
        before = _fingerprint(dataset.scoring_files(scene, camera, []))
        gt = SceneGroundTruth.load(dataset, scene, camera, protocol)
        # the object list comes from the load; a scene file changed during the load: not kept
        fingerprint = _fingerprint(dataset.scoring_files(scene, camera, gt.object_ids.tolist()))
        size = gt.nbytes
        keep = size <= self.max_bytes and fingerprint[: len(before)] == before
        with self._lock:
            self.loads += 1
            self._entries.pop(key, None)
            if keep:
                self._entries[key] = (fingerprint, gt)
                total = sum(g.nbytes for _, g in self._entries.values())
                while total > self.max_bytes and len(self._entries) > 1:
                    _, (_, old) = self._entries.popitem(last=False)
                    total -= old.nbytes
        log.info("scene %d %s: ground truth loaded (%.1f MiB, %.2f s)%s", scene, camera, size / 2**20,
                 time.perf_counter() - t0, "" if keep else "; not kept (too large, or changed)")  # fmt: skip
        return gt
