"""One view scored as graspnetAPI's ``eval_scene`` scores one annotation (see :mod:`benchmark.evaluate`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from benchmark.evaluate.ground_truth import SceneGroundTruth
from benchmark.evaluate.nms import grasp_nms
from benchmark.protocol import Protocol
from graspnet_planar.errors import ConfigError
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.scoring.evaluator import in_open_box, judge_objects, nearest_object, transform_points

__all__ = ["ViewEvaluation", "evaluate_scene", "evaluate_view"]

_FloatArray = npt.NDArray[np.float64]
_IntArray = npt.NDArray[np.int64]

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
    posed, scene_points, owner, tree = gt.posed_models(view)
    if tree is None:
        return ViewEvaluation.empty_view(protocol)
    assigned = nearest_object(grasps.translation[kept], scene_points, owner, tree)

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

    # 6. collision, each grasp on its object's cropped scene points, all objects in one pass;
    # 7. force closure, one SDF contact search for all objects (the evaluator's judgement,
    # graspnet_planar.scoring.evaluator: the one copy the label pipeline also calls)
    # the table is moved whole (BLAS rounds a column differently with another matrix width),
    # then thinned to the union of the crop boxes before the per-object crops
    table = transform_points(gt.table_points, gt.table_poses[view])
    margin = protocol.crop_margin
    boxes = {}
    for i, members in enumerate(selected):
        if members.size:
            boxes[i] = (posed[i].min(axis=0) - margin, posed[i].max(axis=0) + margin)
    union_low = np.min([b[0] for b in boxes.values()], axis=0)
    union_high = np.max([b[1] for b in boxes.values()], axis=0)
    table = table[in_open_box(table, union_low, union_high)]
    poses = gt.object_poses[view]
    grasp_index = np.concatenate(selected)
    object_index = np.concatenate([np.full(m.size, i, dtype=np.int64) for i, m in enumerate(selected)])
    evaluated = grasps[grasp_index].replace(width=width[grasp_index])
    collision, empty, friction, reachable_all = judge_objects(
        evaluated, object_index, boxes, scene_points, table, poses, gt.contact_search, protocol
    )

    # 8. scene-level ranking and precision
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
