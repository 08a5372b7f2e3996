"""``graspnet-planar audit``: do the stored labels agree with the evaluator?

A sample of a shard folder's labels is re-judged the way the benchmark will judge them when the
labels are submitted as predictions: each rectangle rounded to the float32 of a ``planar-v1``
submission, turned back into a 6-DoF grasp by the planar track's conversion
(:func:`graspnet_planar.pipeline.round_trip`, the protocol's grasp depth), then assigned, checked
for collision and emptiness with the point model and scored by SDF force closure
(:meth:`graspnet_planar.scoring.evaluator.EvaluatorScene.judge`, the benchmark's own functions), with
no NMS and no top-k cut. The models, poses and table come from the GraspNet tree at ``root``, as
the benchmark reads them.

Two shares per object and overall: **collision-free** (neither in collision nor empty) and
**μ-equal** (the evaluator's smallest passing μ is the label's; a grasp assigned to another object
than its label's is a disagreement). Labels built with ``rescore.model = "benchmark"`` agree by
construction; ``"exact"`` labels do not (``docs/pipeline.md``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from graspnet_planar.errors import SourceDataError
from graspnet_planar.protocol import Protocol, get_protocol

__all__ = ["AuditResult", "ObjectAgreement", "audit_shards"]

log = logging.getLogger(__name__)

#: Two μ are equal when they differ by less than this (both come from the same grid).
_MU_TOLERANCE = 1e-6


@dataclass
class ObjectAgreement:
    """Counts for one object (or all of them)."""

    labels: int = 0
    collision_free: int = 0
    mu_equal: int = 0
    mu_within_one_step: int = 0

    def add(self, free: np.ndarray, equal: np.ndarray, near: np.ndarray) -> None:
        self.labels += int(free.size)
        self.collision_free += int(free.sum())
        self.mu_equal += int(equal.sum())
        self.mu_within_one_step += int(near.sum())

    @property
    def collision_free_share(self) -> float:
        return self.collision_free / self.labels if self.labels else 1.0

    @property
    def mu_equal_share(self) -> float:
        return self.mu_equal / self.labels if self.labels else 1.0

    @property
    def mu_within_one_step_share(self) -> float:
        return self.mu_within_one_step / self.labels if self.labels else 1.0


@dataclass
class AuditResult:
    """Agreement of a sample of labels with the evaluator.

    Attributes
    ----------
    protocol : str
    total_labels : int
        Labels in the shard folder (the population the sample was drawn from).
    overall : ObjectAgreement
    per_object : dict int → ObjectAgreement
    """

    protocol: str
    total_labels: int
    overall: ObjectAgreement = field(default_factory=ObjectAgreement)
    per_object: dict[int, ObjectAgreement] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        def row(a: ObjectAgreement) -> dict[str, Any]:
            return {"labels": a.labels, "collision_free": a.collision_free_share, "mu_equal": a.mu_equal_share,
                    "mu_within_one_step": a.mu_within_one_step_share}  # fmt: skip

        return {"protocol": self.protocol, "total_labels": self.total_labels, "overall": row(self.overall),
                "per_object": {str(k): row(v) for k, v in sorted(self.per_object.items())}}  # fmt: skip


def _protocol_of(manifest: dict[str, Any]) -> Protocol:
    """The protocol a build judged its labels with (``rescore.protocol``), else the planar track's."""
    name = manifest.get("config", {}).get("rescore", {}).get("protocol", "graspnet-planar-v1")
    return get_protocol(str(name))


def audit_shards(
    shards: str | os.PathLike[str],
    root: str | os.PathLike[str],
    *,
    sample: int | None = None,
    seed: int = 0,
    protocol: Protocol | None = None,
    on_view: Callable[[int], None] | None = None,
) -> AuditResult:
    """Re-judge a uniform random sample of the stored labels with the evaluator (see the module docstring).

    Parameters
    ----------
    shards : path
        A finished shard folder (with ``manifest.json``).
    root : path
        The GraspNet tree the shards were built from (models, SDFs, poses).
    sample : int, optional
        Labels to re-judge, drawn uniformly without replacement (seeded); default every label.
    protocol : Protocol, optional
        Default: the build's ``rescore.protocol`` (``graspnet-planar-v1`` for older builds).
    on_view : callable, optional
        Called with the number of labels judged after each view (progress).

    Raises
    ------
    SourceDataError
        A view of the shards is missing from the tree, or its poses do not pair with annotation 0.
    """
    from graspnet_planar.build import evaluator_poses
    from graspnet_planar.pipeline import as_submitted, round_trip
    from graspnet_planar.scoring.evaluator import EvaluatorScene
    from graspnet_planar.shards import ShardReader, read_manifest
    from graspnet_planar.sources.graspnet import GraspNetDataset

    manifest = read_manifest(shards)
    protocol = protocol or _protocol_of(manifest)
    total = int(sum(int(entry["grasps"]) for entry in manifest["shards"]))
    result = AuditResult(protocol=protocol.name, total_labels=total)
    if sample is None or sample >= total:
        chosen = np.arange(total)
    else:
        chosen = np.sort(np.random.default_rng(seed).choice(total, size=max(int(sample), 0), replace=False))
    ds = GraspNetDataset(Path(root))
    offset = 0
    for entry in manifest["shards"]:
        count = int(entry["grasps"])
        wanted = chosen[(chosen >= offset) & (chosen < offset + count)] - offset
        if wanted.size == 0:
            offset += count
            continue
        scene, camera = int(entry["scene"]), str(entry["camera"])
        object_ids = ds.annotation(scene, camera, 0).object_ids
        evaluator = EvaluatorScene.build(object_ids.tolist(), [ds.model(int(i)).points for i in object_ids],
                                         [ds.model_sdf(int(i)) for i in object_ids], protocol)  # fmt: skip
        intrinsics = ds.intrinsics(scene, camera)
        align, camera_poses = ds.cam0_wrt_table(scene, camera), ds.camera_poses(scene, camera)
        start = 0
        with ShardReader(Path(shards) / entry["file"]) as reader:
            for view in reader:
                n = len(view.grasps)
                rows = wanted[(wanted >= start) & (wanted < start + n)] - start
                start += n
                if rows.size == 0:
                    continue
                labels = as_submitted(view.grasps[rows])
                if view.view not in ds.view_ids(scene, camera):
                    raise SourceDataError(
                        f"{entry['file']}: view {view.view} is not in {root} (scene {scene} {camera})"
                    )
                ann = ds.annotation(scene, camera, view.view)
                poses = evaluator_poses(ann.poses, align, camera_poses, len(object_ids), scene, view.view)
                judged = evaluator.judge(round_trip(labels, intrinsics, protocol), poses.object_poses, poses.table_pose)
                mu = np.where(judged.object_id == labels.object_id, judged.friction_coefficient, -1.0)
                free = judged.free
                equal = np.abs(mu - labels.friction_coefficient) < _MU_TOLERANCE
                grid = np.asarray(protocol.friction_coefficients)
                step = float(np.min(np.diff(grid))) if grid.size > 1 else 0.0
                near = (mu > 0) & (np.abs(mu - labels.friction_coefficient) <= step + _MU_TOLERANCE)
                result.overall.add(free, equal, near)
                for object_id in np.unique(labels.object_id).tolist():
                    sel = labels.object_id == object_id
                    agreement = result.per_object.setdefault(int(object_id), ObjectAgreement())
                    agreement.add(free[sel], equal[sel], near[sel])
                if on_view is not None:
                    on_view(int(rows.size))
        offset += count
    log.info("audit: %d labels judged, μ-equal %.4f", result.overall.labels, result.overall.mu_equal_share)
    return result
