"""Run inside the oracle venv: graspnetAPI 1.2.11 judges every given grasp, with no NMS and no top-k.

    .oracle-venv/bin/python tests/oracle/graspnetapi_judge.py ROOT CAMERA SCENE IN.npz OUT.npz

``IN.npz`` holds ``rows_NNNN`` (n, 17) GraspNet rows per annotation id ``NNNN`` (camera frame; a
label exported the way a planar submission reaches the benchmark). For each annotation this is
``eval_grasp``'s body (``graspnetAPI/utils/eval_utils.py``, ``def`` at line 299 of 1.2.11) without
its two selection steps — the NMS and the top-10-per-object / top-50 cuts — so every grasp is
judged: the set-up of ``eval_scene`` (``get_scene_models(scene_id, ann_id=0)``,
``voxel_sample_points(model, 0.008)``, ``create_table_points(1.0, 1.0, 0.05, dx=-0.5, dy=-0.5,
dz=-0.05, grid_size=0.008)``), per annotation ``get_model_poses``, the table posed by
``np.linalg.inv(np.matmul(align_mat, camera_pose))``, the width clip to ``[0, 0.1]``, the
assignment ``seg_mask[compute_closest_points(translations, scene)]``, then graspnetAPI's own
``collision_detection(grasp_list, model_trans_list, dexnet_models, poses, scene + table,
outlier=0.05, return_dexgrasps=True)`` and ``get_grasp_score`` with the μ list
``[1.2, 1.0, 0.8, 0.6, 0.4, 0.2]`` and the force-closure configs built as ``eval_grasp`` builds them.
``collision_detection`` is called on at most 256 grasps at a time (its (n, m, 3) array; it treats
each grasp on its own, so the split changes nothing).

Output ``OUT.npz``, per annotation ``NNNN``, in the input order: ``scores_NNNN`` (n,) the μ
(−1: collision, empty, no contacts or no force closure), ``collision_NNNN`` (n,) graspnetAPI's
collision mask (``collision | empty``), ``empty_NNNN`` (n,), ``object_NNNN`` (n,) the assigned
object's position in annotation 0's model list.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "oracle"))
import graspnetapi_compat  # noqa: F401  (numpy.int etc. before graspnetAPI)
import numpy as np
from graspnetAPI import GraspGroup, GraspNetEval
from graspnetAPI.utils.config import get_config
from graspnetAPI.utils.dexnet.grasping.grasp_quality_config import GraspQualityConfigFactory
from graspnetAPI.utils.eval_utils import (
    collision_detection,
    compute_closest_points,
    create_table_points,
    get_grasp_score,
    transform_points,
    voxel_sample_points,
)

_CHUNK = 256


def judge(root: str, camera: str, scene_id: int, src: str, out: str) -> None:
    max_width = 0.1
    evaluator = GraspNetEval(root, camera, split="custom")
    config = get_config()
    table = create_table_points(1.0, 1.0, 0.05, dx=-0.5, dy=-0.5, dz=-0.05, grid_size=0.008)
    model_list, dexmodel_list, _ = evaluator.get_scene_models(scene_id, ann_id=0)
    models = [voxel_sample_points(model, 0.008) for model in model_list]
    # eval_grasp's force-closure configs
    force_closure_quality_config = dict()
    fc_list = np.array([1.2, 1.0, 0.8, 0.6, 0.4, 0.2])
    for value_fc in fc_list:
        value_fc = round(value_fc, 2)
        config["metrics"]["force_closure"]["friction_coef"] = value_fc
        force_closure_quality_config[value_fc] = GraspQualityConfigFactory.create_config(
            config["metrics"]["force_closure"]
        )
    dump = {}
    with np.load(src) as inputs:
        keys = sorted(k for k in inputs.files if k.startswith("rows_"))
        for key in keys:
            ann_id = int(key[5:])
            rows = np.array(inputs[key], dtype=np.float64)
            tag = f"{ann_id:04d}"
            n = len(rows)
            scores, collision, empty = np.full(n, -1.0), np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
            if n == 0:
                dump.update({f"scores_{tag}": scores, f"collision_{tag}": collision, f"empty_{tag}": empty,
                             f"object_{tag}": np.zeros(0, dtype=np.int64)})  # fmt: skip
                continue
            grasp_group = GraspGroup(rows)
            _, pose_list, camera_pose, align_mat = evaluator.get_model_poses(scene_id, ann_id)
            table_trans = transform_points(table, np.linalg.inv(np.matmul(align_mat, camera_pose)))
            gg_array = grasp_group.grasp_group_array
            gg_array[gg_array[:, 1] < 0, 1] = 0
            gg_array[gg_array[:, 1] > max_width, 1] = max_width
            grasp_group.grasp_group_array = gg_array
            # eval_grasp's assignment
            model_trans_list, seg_mask = [], []
            for i, model in enumerate(models):
                model_trans = transform_points(model, pose_list[i])
                model_trans_list.append(model_trans)
                seg_mask.append(i * np.ones(model_trans.shape[0], dtype=np.int32))
            seg_mask = np.concatenate(seg_mask, axis=0)
            scene = np.concatenate(model_trans_list, axis=0)
            owner = np.zeros(n, dtype=np.int64)
            for start in range(0, n, _CHUNK):
                part = grasp_group.translations[start : start + _CHUNK]
                owner[start : start + _CHUNK] = seg_mask[compute_closest_points(part, scene)]
            scene = np.concatenate([scene, table_trans])
            for i in range(len(models)):
                members = np.flatnonzero(owner == i)
                for start in range(0, len(members), _CHUNK):
                    chunk = members[start : start + _CHUNK]
                    grasp_list = [np.zeros((0, 17)) for _ in models]
                    grasp_list[i] = gg_array[chunk]
                    masks, empties, dexgrasps = collision_detection(
                        grasp_list, model_trans_list, dexmodel_list, pose_list, scene, outlier=0.05,
                        return_dexgrasps=True,
                    )  # fmt: skip
                    collision[chunk], empty[chunk] = masks[i], empties[i]
                    for j, grasp_id in enumerate(chunk.tolist()):
                        if masks[i][j] or dexgrasps[i][j] is None:
                            continue
                        scores[grasp_id] = get_grasp_score(
                            dexgrasps[i][j], dexmodel_list[i], fc_list, force_closure_quality_config
                        )
            dump.update({f"scores_{tag}": scores, f"collision_{tag}": collision, f"empty_{tag}": empty,
                         f"object_{tag}": owner})  # fmt: skip
    np.savez(out, **dump)


if __name__ == "__main__":
    root_arg, camera_arg, scene_arg, src_arg, out_arg = sys.argv[1:6]
    judge(root_arg, camera_arg, int(scene_arg), src_arg, out_arg)
