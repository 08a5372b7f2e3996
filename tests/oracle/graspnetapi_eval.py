"""Run inside the oracle venv: graspnetAPI 1.2.11's own evaluation, for a chosen subset of views.

    .oracle-venv/bin/python tests/oracle/graspnetapi_eval.py eval ROOT CAMERA SCENE DUMP OUT.npz ANN [ANN ...]
    .oracle-venv/bin/python tests/oracle/graspnetapi_eval.py nms IN.npy OUT.npy [IN.npy OUT.npy ...]

``eval`` replays ``GraspNetEval.eval_scene`` (``graspnetAPI/graspnet_eval.py``, ``def`` at line 94 of
1.2.11) for the listed annotation ids instead of ``range(256)`` (a synthetic tree has only a few
views). Everything is graspnetAPI's own code, called exactly as ``eval_scene`` calls it:

* set-up, before the per-ann loop (``graspnet_eval.py`` lines 114-124): ``get_config()``,
  ``create_table_points(1.0, 1.0, 0.05, dx=-0.5, dy=-0.5, dz=-0.05, grid_size=0.008)``,
  ``GraspNetEval.get_scene_models(scene_id, ann_id=0)`` (``nontextured.ply`` points and, with no
  ``dex_models/`` folder, ``load_dexnet_model(models/XXX/textured)`` = ``textured.obj`` +
  ``textured.sdf``), ``voxel_sample_points(model, 0.008)`` per model;
* per ann (the loop body, lines 131-200): ``GraspGroup().from_npy(DUMP/scene_XXXX/CAMERA/NNNN.npy)``,
  ``GraspNetEval.get_model_poses(scene_id, ann_id)``,
  ``transform_points(table, np.linalg.inv(np.matmul(align_mat, camera_pose)))``, the width clip to
  ``[0, max_width]``, ``eval_grasp(grasp_group, model_sampled_list, dexmodel_list, pose_list,
  config, table=table_trans, voxel_size=0.008, TOP_K=50)``, dropping the empty per-object lists,
  ``np.concatenate``, the scene-level ``np.argsort(-grasp_confidence)`` and the accuracy loop,
  copied line for line (the visualisation branch and the progress print are left out).

An empty dump makes graspnetAPI's ``eval_grasp`` raise (``IndexError`` at
``remain_mask[min(49, len(remain_mask) - 1)]``); the script records the exception's type for that
ann (``error_NNNN``) and stores no accuracy for it, so the caller can check both the crash and its
own answer (zeros).

Output ``OUT.npz``, per ann id ``NNNN`` (4 digits): ``acc_NNNN`` (50, 6) accuracy array,
``grasps_NNNN`` (m, 17) the evaluated grasps in scene rank order, ``scores_NNNN`` (m,) their
min-μ scores, ``collision_NNNN`` (m,) their collision masks (``collision | empty``), ``poses_NNNN``
(k, 4, 4) the object poses ``get_model_poses`` returned, ``seconds_NNNN`` the loop body's wall
time; ``error_NNNN`` instead for an ann that raised; plus ``models_i`` (the voxelised model points
of the i-th object of ann 0) and ``setup_seconds``, ``peak_rss_kib``.

``nms`` runs ``GraspGroup(IN).nms(0.03, 30.0 / 180 * np.pi)`` (what ``eval_grasp`` calls: the
``grasp_nms`` C++ kernel) on each input and saves the output rows.
"""

from __future__ import annotations

import os
import resource
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "oracle"))
import graspnetapi_compat  # noqa: F401  (numpy.int etc. before graspnetAPI)
import numpy as np
from graspnetAPI import GraspGroup, GraspNetEval
from graspnetAPI.utils.config import get_config
from graspnetAPI.utils.eval_utils import (
    create_table_points,
    eval_grasp,
    get_scene_name,
    transform_points,
    voxel_sample_points,
)


def run_eval(root: str, camera: str, scene_id: int, dump_folder: str, out: str, ann_ids: list[int]) -> None:
    TOP_K = 50  # eval_scene's defaults
    max_width = 0.1
    t0 = time.perf_counter()
    evaluator = GraspNetEval(root, camera, split="custom")
    self = evaluator
    # ---- eval_scene, set-up
    config = get_config()
    table = create_table_points(1.0, 1.0, 0.05, dx=-0.5, dy=-0.5, dz=-0.05, grid_size=0.008)
    list_coe_of_friction = [0.2, 0.4, 0.6, 0.8, 1.0, 1.2]
    model_list, dexmodel_list, _ = self.get_scene_models(scene_id, ann_id=0)
    model_sampled_list = list()
    for model in model_list:
        model_sampled = voxel_sample_points(model, 0.008)
        model_sampled_list.append(model_sampled)
    dump: dict[str, Any] = {f"models_{i}": m for i, m in enumerate(model_sampled_list)}
    dump["setup_seconds"] = np.array(time.perf_counter() - t0)

    # ---- eval_scene, the per-ann loop (for the given ann ids only)
    for ann_id in ann_ids:
        key = f"{ann_id:04d}"
        t1 = time.perf_counter()
        grasp_group = GraspGroup().from_npy(
            os.path.join(dump_folder, get_scene_name(scene_id), self.camera, "%04d.npy" % (ann_id,))  # noqa: UP031 (eval_scene's line)
        )
        _, pose_list, camera_pose, align_mat = self.get_model_poses(scene_id, ann_id)
        dump[f"poses_{key}"] = np.array(pose_list)
        table_trans = transform_points(table, np.linalg.inv(np.matmul(align_mat, camera_pose)))

        # clip width to [0,max_width]
        gg_array = grasp_group.grasp_group_array
        min_width_mask = gg_array[:, 1] < 0
        max_width_mask = gg_array[:, 1] > max_width
        gg_array[min_width_mask, 1] = 0
        gg_array[max_width_mask, 1] = max_width
        grasp_group.grasp_group_array = gg_array

        try:
            grasp_list, score_list, collision_mask_list = eval_grasp(
                grasp_group, model_sampled_list, dexmodel_list, pose_list, config,
                table=table_trans, voxel_size=0.008, TOP_K=TOP_K,
            )  # fmt: skip
        except Exception as exc:  # an empty dump: IndexError in eval_grasp
            dump[f"error_{key}"] = np.array(type(exc).__name__)
            continue

        # remove empty
        grasp_list = [x for x in grasp_list if len(x) != 0]
        score_list = [x for x in score_list if len(x) != 0]
        collision_mask_list = [x for x in collision_mask_list if len(x) != 0]

        if len(grasp_list) == 0:
            grasp_accuracy = np.zeros((TOP_K, len(list_coe_of_friction)))
            dump[f"acc_{key}"] = grasp_accuracy
            dump[f"grasps_{key}"] = np.zeros((0, 17))
            dump[f"scores_{key}"] = np.zeros(0)
            dump[f"collision_{key}"] = np.zeros(0, dtype=bool)
            dump[f"seconds_{key}"] = np.array(time.perf_counter() - t1)
            continue

        # concat into scene level
        grasp_list, score_list, collision_mask_list = (
            np.concatenate(grasp_list),
            np.concatenate(score_list),
            np.concatenate(collision_mask_list),
        )

        # sort in scene level
        grasp_confidence = grasp_list[:, 0]
        indices = np.argsort(-grasp_confidence)
        grasp_list, score_list, collision_mask_list = (
            grasp_list[indices],
            score_list[indices],
            collision_mask_list[indices],
        )

        # calculate AP
        grasp_accuracy = np.zeros((TOP_K, len(list_coe_of_friction)))
        for fric_idx, fric in enumerate(list_coe_of_friction):
            for k in range(0, TOP_K):
                if k + 1 > len(score_list):
                    grasp_accuracy[k, fric_idx] = np.sum(((score_list <= fric) & (score_list > 0)).astype(int)) / (
                        k + 1
                    )
                else:
                    grasp_accuracy[k, fric_idx] = np.sum(
                        ((score_list[0 : k + 1] <= fric) & (score_list[0 : k + 1] > 0)).astype(int)
                    ) / (k + 1)
        dump[f"seconds_{key}"] = np.array(time.perf_counter() - t1)
        dump[f"acc_{key}"] = grasp_accuracy
        dump[f"grasps_{key}"] = grasp_list
        dump[f"scores_{key}"] = score_list
        dump[f"collision_{key}"] = collision_mask_list
    dump["peak_rss_kib"] = np.array(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    np.savez(out, **dump)


def run_nms(paths: list[str]) -> None:
    for src, out in zip(paths[0::2], paths[1::2], strict=True):
        rows = np.load(src)
        kept = GraspGroup(rows).nms(0.03, 30.0 / 180 * np.pi)  # the call of eval_grasp
        np.save(out, kept.grasp_group_array)


def main() -> None:
    mode = sys.argv[1]
    if mode == "eval":
        root, camera, scene, dump_folder, out = sys.argv[2:7]
        run_eval(root, camera, int(scene), dump_folder, out, [int(a) for a in sys.argv[7:]])
    elif mode == "nms":
        run_nms(sys.argv[2:])
    else:
        raise SystemExit(f"unknown mode {mode!r}: expected eval or nms")


if __name__ == "__main__":
    main()
