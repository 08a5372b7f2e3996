"""Why a grasp scored what it scored: per-grasp verdicts of an evaluation, and a Foxglove file that shows them.

:func:`grasp_verdicts` reads a :class:`~benchmark.evaluate.ViewEvaluation` (nothing is re-scored) and
names, for every submitted grasp of a view, the step of the protocol that decided it:

=================== ==========================================================================
verdict             meaning
=================== ==========================================================================
``force_closure``   evaluated, in force closure; ``friction_coefficient`` = the smallest passing μ
``no_force_closure`` evaluated, neither colliding nor empty, but fails at the largest μ
``colliding``       evaluated; a finger or the palm touches the scene (objects or table)
``empty``           evaluated; fewer than ``empty_threshold`` points between the fingers
``no_object_near``  evaluated; the gripper is nowhere near its (nearest) object: counted as empty
``outside_top_k``   kept by NMS, then cut: not in its object's top ``per_object_top`` or under the
                    global ``top_k``-th score
``removed_by_nms``  a better-scored grasp within the NMS thresholds removed it
=================== ==========================================================================

:func:`write_explanation` scores a submission view by view (the same :func:`evaluate_view` calls as
``bench score``) and writes, per scored view, the image with the submission's rectangles and 3-D
grippers coloured by verdict, the labels of a shard folder beside them (optional), and a summary
(``foxglove.Log`` and a JSON-schema message). Views follow each other one second apart.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmark.protocol import Protocol

__all__ = ["VERDICTS", "VERDICT_COLORS", "GraspVerdicts", "grasp_verdicts", "write_explanation"]

#: Verdicts in the order the protocol reaches them (see the module docstring).
VERDICTS = (
    "force_closure",
    "no_force_closure",
    "colliding",
    "empty",
    "no_object_near",
    "outside_top_k",
    "removed_by_nms",
)
#: RGB colour of each verdict in the explanation file.
VERDICT_COLORS: dict[str, tuple[int, int, int]] = {
    "force_closure": (0, 200, 0),
    "no_force_closure": (255, 140, 0),
    "colliding": (230, 0, 0),
    "empty": (170, 0, 220),
    "no_object_near": (140, 140, 140),
    "outside_top_k": (90, 160, 255),
    "removed_by_nms": (60, 60, 60),
}
SUMMARY_SCHEMA: dict[str, Any] = {
    "title": "graspnet_planar.ViewExplanation",
    "type": "object",
    "properties": {
        "scene": {"type": "integer"},
        "camera": {"type": "string"},
        "view": {"type": "integer"},
        "grasps": {"type": "integer"},
        "counts": {"type": "object", "additionalProperties": {"type": "integer"}},
        "AP_view": {"type": "number", "description": "mean P@k over k and μ of this view"},
        "AP_mu_view": {"type": "object", "additionalProperties": {"type": "number"}},
    },
    "required": ["scene", "camera", "view", "grasps", "counts", "AP_view", "AP_mu_view"],
}


@dataclass(frozen=True, eq=False)
class GraspVerdicts:
    """Per submitted grasp of a view (input order): what the protocol decided.

    Attributes
    ----------
    verdict : (n,) int64
        Index into :data:`VERDICTS`.
    friction_coefficient : (n,) float64
        The smallest passing μ for ``force_closure``, NaN otherwise.
    rank : (n,) int64
        Position (0 = best) in the evaluated list that P@k counts, −1 if not evaluated.
    object_index : (n,) int64
        The object NMS's survivors were assigned to (position in the ground truth's object list),
        −1 for grasps removed by NMS.
    """

    verdict: npt.NDArray[np.int64]
    friction_coefficient: npt.NDArray[np.float64]
    rank: npt.NDArray[np.int64]
    object_index: npt.NDArray[np.int64]

    def names(self) -> list[str]:
        """The verdicts as names."""
        return [VERDICTS[v] for v in self.verdict.tolist()]

    def counts(self) -> dict[str, int]:
        """Number of grasps per verdict (every verdict, zeros included)."""
        found = np.bincount(self.verdict, minlength=len(VERDICTS))
        return {name: int(c) for name, c in zip(VERDICTS, found, strict=True)}


def grasp_verdicts(evaluation: Any, n: int) -> GraspVerdicts:
    """The verdict of each of a view's ``n`` submitted grasps, from its :class:`ViewEvaluation`.

    Parameters
    ----------
    evaluation : benchmark.evaluate.ViewEvaluation
        ``evaluate_view`` of those ``n`` grasps.
    n : int
        Number of grasps given to ``evaluate_view``.
    """
    code = {name: i for i, name in enumerate(VERDICTS)}
    verdict = np.full(n, code["removed_by_nms"], dtype=np.int64)
    friction = np.full(n, np.nan)
    rank = np.full(n, -1, dtype=np.int64)
    obj = np.full(n, -1, dtype=np.int64)
    if n and len(evaluation.nms_index) == 0:  # nothing to assign to: the view has no object model
        verdict[:] = code["no_object_near"]
    obj[evaluation.nms_index] = evaluation.nms_object_index
    verdict[evaluation.nms_index] = code["outside_top_k"]
    g = evaluation.grasp_index
    mu = evaluation.friction_coefficient
    decided = np.select(
        [evaluation.collision, ~evaluation.reachable, evaluation.empty, mu > 0],
        [code["colliding"], code["no_object_near"], code["empty"], code["force_closure"]],
        default=code["no_force_closure"],
    )
    verdict[g] = decided
    friction[g] = np.where(mu > 0, mu, np.nan)
    rank[g] = np.arange(len(g))
    return GraspVerdicts(verdict, friction, rank, obj)


def _footprints(grasps: Any, intrinsics: Any) -> tuple[Any, npt.NDArray[np.int64]]:
    """Image rectangles of 6-DoF grasps (their fingertip rectangle as if top-down) and which grasps
    have them (fingertips in front of the camera)."""
    from graspnet_planar.conversions import planar_from_grasps6d

    front = np.flatnonzero(grasps.fingertip_center[:, 2] > 0)
    return planar_from_grasps6d(grasps[front], intrinsics, tolerance=np.pi), front


def write_explanation(
    root: str | os.PathLike[str],
    pred: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    camera: str,
    scenes: Sequence[int],
    protocol: Protocol,
    shards: str | os.PathLike[str] | None = None,
    on_view: Callable[[], None] | None = None,
) -> dict[str, int]:
    """Score ``pred`` view by view and write the Foxglove explanation file ``out``.

    Topics, per scored view (log time = its position in the file × 1 s; scenes in the given order):
    ``/rgb`` (the dataset's PNG), ``/camera_calibration``, ``/tf`` (``table → camera →
    object_<id>``, the evaluator's poses), ``/submission/annotations`` and ``/submission/grippers``
    (every submitted grasp, coloured by :data:`VERDICT_COLORS`; ranked grasps carry their rank and
    μ as text and entity metadata), ``/labels/annotations`` and ``/labels/grippers`` (the view's
    shard labels, by score, when ``shards`` is given), ``/summary`` (``foxglove.Log``) and
    ``/summary/json`` (:data:`SUMMARY_SCHEMA`).

    Returns
    -------
    dict
        Grasps per verdict over all views, plus ``views``.
    """
    from benchmark.evaluate import SceneGroundTruth, evaluate_view
    from benchmark.score import scene_view_grasps
    from benchmark.submission import Submission
    from graspnet_planar.conversions import planar_to_grasps6d
    from graspnet_planar.geometry.rotations import rigid_inverse
    from graspnet_planar.shards import ShardReader, shard_name
    from graspnet_planar.shards import foxglove as fg
    from graspnet_planar.sources.graspnet import GraspNetDataset
    from graspnet_planar.visualize import score_colors

    dataset = GraspNetDataset(Path(root))
    totals = dict.fromkeys(VERDICTS, 0)
    totals["views"] = 0
    palette = np.array([VERDICT_COLORS[v] for v in VERDICTS], dtype=np.uint8)
    slot = 0
    meta = {"what": "score explanation", "submission": str(pred), "camera": camera, "protocol": protocol.name}
    with fg.FoxgloveFile(out, meta) as fox, Submission.open(pred) as submission:
        for scene in scenes:
            gt = SceneGroundTruth.load(dataset, scene, camera, protocol)
            intrinsics = dataset.intrinsics(scene, camera)
            labels = None
            if shards is not None and (Path(shards) / shard_name(scene, camera)).exists():
                labels = ShardReader(Path(shards) / shard_name(scene, camera))
            try:
                for view, rows, grasps in scene_view_grasps(dataset, submission, scene, camera, protocol):
                    evaluation = evaluate_view(grasps, gt, view, protocol, stored_dtype=rows.dtype)
                    verdicts = grasp_verdicts(evaluation, len(grasps))
                    t, stamp = fg.view_log_time(slot), slot
                    slot += 1
                    fox.write(
                        "/rgb",
                        "foxglove.CompressedImage",
                        fg.compressed_image(dataset.image_bytes(scene, camera, view, "rgb"), stamp),
                        t,
                    )
                    fox.write(
                        "/camera_calibration", "foxglove.CameraCalibration", fg.camera_calibration(intrinsics, stamp), t
                    )
                    poses = gt.object_poses[view].astype(np.float64)
                    tf = fg.frame_transforms(rigid_inverse(gt.table_poses[view]), gt.object_ids, poses, stamp)
                    fox.write("/tf", "foxglove.FrameTransforms", tf, t)
                    colors = palette[verdicts.verdict]
                    names = verdicts.names()
                    texts = [
                        (f"#{r + 1} " + (f"μ{m:g}" if n == "force_closure" else n.replace("_", " "))) if r >= 0 else ""
                        for r, m, n in zip(
                            verdicts.rank.tolist(), verdicts.friction_coefficient.tolist(), names, strict=True
                        )
                    ]
                    rects, front = _footprints(grasps, intrinsics)
                    fox.write(
                        "/submission/annotations",
                        "foxglove.ImageAnnotations",
                        fg.rectangle_annotations(rects, stamp, colors[front], [texts[i] for i in front]),
                        t,
                    )
                    entity_meta = [
                        {
                            "row": str(int(grasps.source_index[i])),
                            "score": f"{grasps.score[i]:.6g}",
                            "verdict": names[i],
                            "rank": str(int(verdicts.rank[i]) + 1) if verdicts.rank[i] >= 0 else "-",
                            "mu": f"{verdicts.friction_coefficient[i]:g}",
                        }
                        for i in range(len(grasps))
                    ]
                    fox.write(
                        "/submission/grippers",
                        "foxglove.SceneUpdate",
                        fg.gripper_scene_update(grasps, stamp, colors, prefix="submission", metadata=entity_meta),
                        t,
                    )
                    if labels is not None and view in labels.view_ids():
                        lv = labels.read_view(view)
                        fox.write(
                            "/labels/annotations",
                            "foxglove.ImageAnnotations",
                            fg.rectangle_annotations(lv.grasps, stamp),
                            t,
                        )
                        six = planar_to_grasps6d(lv.grasps, lv.intrinsics)
                        fox.write(
                            "/labels/grippers",
                            "foxglove.SceneUpdate",
                            fg.gripper_scene_update(six, stamp, score_colors(lv.grasps.score), prefix="label"),
                            t,
                        )
                    counts = verdicts.counts()
                    mu_names = [f"{m:g}" for m in protocol.friction_coefficients]
                    ap_mu = dict(zip(mu_names, evaluation.precision.mean(axis=0).tolist(), strict=True))
                    summary = {
                        "scene": scene,
                        "camera": camera,
                        "view": view,
                        "grasps": len(grasps),
                        "counts": counts,
                        "AP_view": float(evaluation.precision.mean()),
                        "AP_mu_view": ap_mu,
                    }
                    fox.write_json("/summary/json", SUMMARY_SCHEMA, summary, t)
                    fox.write("/summary", "foxglove.Log", _log(summary, stamp), t)
                    fox.flush()
                    for name, c in counts.items():
                        totals[name] += c
                    totals["views"] += 1
                    if on_view is not None:
                        on_view()
            finally:
                if labels is not None:
                    labels.close()
    return totals


def _log(summary: dict[str, Any], stamp: int) -> Any:
    """``foxglove.Log`` of a view summary: one line a person reads in Foxglove's Log panel."""
    from foxglove_schemas_protobuf.Log_pb2 import Log
    from google.protobuf.timestamp_pb2 import Timestamp

    counts = ", ".join(f"{name.replace('_', ' ')} {c}" for name, c in summary["counts"].items() if c)
    text = (
        f"scene {summary['scene']} {summary['camera']} view {summary['view']}: {summary['grasps']} grasps"
        + (f" ({counts})" if counts else "")
        + f"; AP of this view {100 * summary['AP_view']:.2f} %"
    )
    return Log(timestamp=Timestamp(seconds=stamp), level=Log.INFO, message=text, name="graspnet-planar explain")
