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
    all without testing: no collision, nothing between the fingers. The objects of a view with
    few grasps are tested in one pass (``collide_objects``: one crop comparison for all boxes,
    each grasp paired with its own object's crop only, the same per-pair arithmetic, so the same
    counts as object by object).
7. Force closure (``collision_detection(return_dexgrasps=True)``, ``get_grasp_score``).
    Only for grasps that neither collide nor are empty (others score −1). The dex-net grasp is
    built per grasp with graspnetAPI's numpy calls: fingertip centre ``R·[depth, 0, 0]ᵀ + t``
    moved by ``np.linalg.inv(pose)`` of the float32 pose (a float32 inverse), closing axis =
    column 1 of ``poseᵀ[:3, :3]·R`` (``matrix_to_dexnet_params``' binormal), width = the clipped
    width. :class:`~graspnet_planar.scoring.sdf.SdfContactFinder` closes the jaws as dex-net's
    ``close_fingers`` (here one :class:`~graspnet_planar.scoring.sdf.StackedSdfContactFinder`
    search for all objects of the view: the same bits as one search per object);
    ``get_grasp_score`` walks μ = 1.2, 1.0, …, 0.2 and returns the last μ before the first
    failure (−1 if 1.2 fails). With fixed contacts the test ``α > arctan(μ)`` is monotone in μ,
    so that is the smallest passing μ of the list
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

from benchmark.evaluate.ground_truth import DEFAULT_GT_CACHE_MB, GroundTruthCache, SceneGroundTruth
from benchmark.evaluate.nms import grasp_nms, grasp_nms_order
from benchmark.evaluate.view import ViewEvaluation, evaluate_scene, evaluate_view

__all__ = [
    "DEFAULT_GT_CACHE_MB",
    "GroundTruthCache",
    "SceneGroundTruth",
    "ViewEvaluation",
    "evaluate_scene",
    "evaluate_view",
    "grasp_nms",
    "grasp_nms_order",
]
