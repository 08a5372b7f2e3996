"""``graspnet-planar synth``: a complete GraspNet-1Billion-layout dataset from meshes.

Phase 1 (objects, in parallel): each model's files (``textured.obj``, the mesh; ``nontextured.ply``,
the same surface with a vertex every few mm; ``textured.sdf``) and its dense grasp labels.
Phase 2 (scenes, in parallel):
a layout of objects resting on the table, both cameras' trajectories, every view rendered
(RGB, depth with the camera's noise model, label mask), the meta files and annotations, and the
scene's collision labels. Every random choice derives from ``seed`` and the item's id, so the same
seed writes the same bytes whatever ``jobs`` is.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.errors import ConfigError
from graspnet_planar.geometry.rotations import rigid_inverse
from graspnet_planar.sources.graspnet import CAMERAS, GraspNetDataset, GraspNetWriter
from graspnet_planar.synth.labels import LabelConfig, object_grasp_labels, scene_collision_labels
from graspnet_planar.synth.objects import SynthObject, load_mesh_folder, procedural_objects, tessellate
from graspnet_planar.synth.scene import camera_trajectory, compose_scene

__all__ = ["SynthConfig", "generate_dataset"]

log = logging.getLogger(__name__)

#: RealSense pose relative to the Kinect (camera frame): mounted 5 cm to its right.
_RS_WRT_KN = np.array([[1.0, 0, 0, 0.05], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])


@dataclass(frozen=True)
class SynthConfig:
    """What ``synth`` writes.

    Attributes
    ----------
    scenes : tuple of int
        Scene ids to write.
    views : int
        Views per scene and camera (GraspNet: 256).
    objects_per_scene : int
    num_objects : int
        Size of the procedural object set (ignored with ``models_dir``).
    label_density : str
        ``tiny``, ``small`` or ``full``.
    seed : int
    cameras : tuple of str
    models_dir : str or None
        Folder of user meshes instead of the procedural set.
    model_scale : float or None
        Scale applied to user meshes (e.g. 0.001 for millimetres).
    repair_models : bool
        Replace open or non-manifold user meshes by a watertight remesh instead of refusing them.
    repair_resolution : int
        Grid cells along a repaired mesh's longest side.
    noise : bool
        Apply the sensor noise model to depth.
    """

    scenes: tuple[int, ...] = (0,)
    views: int = 256
    objects_per_scene: int = 6
    num_objects: int = 12
    label_density: str = "small"
    seed: int = 0
    cameras: tuple[str, ...] = CAMERAS
    models_dir: str | None = None
    model_scale: float | None = None
    repair_models: bool = False
    repair_resolution: int = 64
    noise: bool = True
    label: LabelConfig = field(default_factory=LabelConfig)

    def __post_init__(self) -> None:
        if not self.scenes:
            raise ConfigError("synth needs at least one scene")
        if not 1 <= self.views <= 256:
            raise ConfigError(f"views must be in 1..256, got {self.views}")
        if not 8 <= self.repair_resolution <= 512:
            raise ConfigError(f"repair_resolution must be in 8..512, got {self.repair_resolution}")
        if self.objects_per_scene < 1:
            raise ConfigError(f"objects_per_scene must be at least 1, got {self.objects_per_scene}")
        for c in self.cameras:
            if c not in CAMERAS:
                raise ConfigError(f"unknown camera {c!r}; expected {CAMERAS}")
        object.__setattr__(self, "label", LabelConfig(density=self.label_density))


def load_objects(config: SynthConfig) -> list[SynthObject]:
    """The object set: user meshes or the procedural set."""
    if config.models_dir is not None:
        return load_mesh_folder(
            config.models_dir, scale=config.model_scale, repair=config.repair_models,
            repair_resolution=config.repair_resolution,
        )  # fmt: skip
    if config.num_objects < config.objects_per_scene:
        raise ConfigError(
            f"num_objects ({config.num_objects}) must be at least objects_per_scene ({config.objects_per_scene})"
        )
    return procedural_objects(config.num_objects, config.seed)


def _object_job(out: str, object_id: int, obj: SynthObject, config: SynthConfig) -> tuple[int, int, int]:
    from graspnet_planar.scoring.sdf import SignedDistanceField

    writer = GraspNetWriter(Path(out))
    sdf = SignedDistanceField.from_mesh(obj.vertices, obj.faces)
    writer.model(object_id, obj.vertices, obj.faces, sdf, cloud_mesh=tessellate(obj))
    labels = object_grasp_labels(obj, np.random.default_rng([config.seed, 1, object_id]), config.label)
    writer.grasp_labels(object_id, labels)
    return object_id, len(labels.points), int((labels.scores > 0).sum())


def _scene_objects(config: SynthConfig, scene: int, n_objects: int) -> list[int]:
    rng = np.random.default_rng([config.seed, 2, scene])
    k = min(config.objects_per_scene, n_objects)
    return sorted(rng.choice(n_objects, size=k, replace=False).tolist())


def _scene_job(out: str, scene: int, objects: list[SynthObject], config: SynthConfig) -> tuple[int, int]:
    from graspnet_planar.synth.render import RenderObject, SensorNoise, render_view

    writer = GraspNetWriter(Path(out))
    ids = _scene_objects(config, scene, len(objects))
    chosen = [objects[i] for i in ids]
    layout = compose_scene(chosen, ids, np.random.default_rng([config.seed, 3, scene]))
    writer.object_list(scene, ids)
    base = camera_trajectory(config.views)
    rot = np.random.default_rng([config.seed, 4, scene]).uniform(-np.pi, np.pi)
    spin = np.eye(4)
    spin[:2, :2] = [[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]]
    trajectories = {"kinect": spin @ base, "realsense": spin @ base @ _RS_WRT_KN}
    for cam_index, camera in enumerate(config.cameras):
        intrinsics = CameraIntrinsics.preset(camera)
        cam_to_table = trajectories[camera]
        writer.camera(scene, camera, intrinsics, rigid_inverse(cam_to_table[0]) @ cam_to_table, cam_to_table[0])
        noise = (SensorNoise.realsense() if camera == "realsense" else SensorNoise.kinect()) if config.noise else None
        for view in range(config.views):
            table_to_cam = rigid_inverse(cam_to_table[view])
            poses = table_to_cam[None] @ layout.poses
            render_objects = [
                RenderObject(o.vertices, o.faces, p, i, o.color) for o, p, i in zip(chosen, poses, ids, strict=True)
            ]
            rendered = render_view(
                render_objects, table_to_cam, intrinsics, noise=noise,
                rng=np.random.default_rng([config.seed, 5, scene, cam_index, view]),
                table_texture_seed=config.seed * 1000 + scene,
            )  # fmt: skip
            writer.view(
                scene, camera, view, rgb=rendered.rgb, depth=rendered.depth, label=rendered.label,
                object_ids=ids, poses=poses, intrinsics=intrinsics,
            )  # fmt: skip
    if set(config.cameras) == set(CAMERAS):
        writer.rs_wrt_kn(scene, np.repeat(_RS_WRT_KN[None], config.views, axis=0))
    dataset = GraspNetDataset(Path(out))
    masks = scene_collision_labels(lambda k: dataset.grasp_labels(ids[k]), chosen, layout.poses)
    writer.collision_labels(scene, masks)
    return scene, config.views * len(config.cameras)


def generate_dataset(
    out: str | os.PathLike[str],
    config: SynthConfig,
    *,
    jobs: int = 1,
    executor: Executor | None = None,
    on_object: Callable[[tuple[int, int, int]], None] | None = None,
    on_scene: Callable[[tuple[int, int]], None] | None = None,
    objects: Sequence[SynthObject] | None = None,
) -> dict[str, object]:
    """Write a synthetic GraspNet-layout dataset to ``out``.

    Parameters
    ----------
    jobs : int
        Worker processes (ignored when ``executor`` is given).
    on_object, on_scene : callable, optional
        Progress callbacks, called in the main process as each item finishes.
    objects : sequence of SynthObject, optional
        The object set, when the caller has loaded it already (``load_objects(config)``), so
        user meshes are not read and repaired twice.

    Returns
    -------
    dict
        A summary: objects, label points, positive label slots, scenes, views written.
    """
    root = Path(out)
    GraspNetWriter(root)
    objects = list(objects) if objects is not None else load_objects(config)
    own = executor is None
    pool: Executor = executor or ProcessPoolExecutor(max_workers=max(1, jobs))
    summary: dict[str, object] = {
        "objects": len(objects),
        "label_points": 0,
        "positive_slots": 0,
        "scenes": 0,
        "views": 0,
    }
    try:
        futures = [pool.submit(_object_job, str(root), i, obj, config) for i, obj in enumerate(objects)]
        for fut in as_completed(futures):
            res = fut.result()
            summary["label_points"] = int(summary["label_points"]) + res[1]  # type: ignore[call-overload]
            summary["positive_slots"] = int(summary["positive_slots"]) + res[2]  # type: ignore[call-overload]
            if on_object:
                on_object(res)
        scene_futures = [pool.submit(_scene_job, str(root), s, objects, config) for s in config.scenes]
        for scene_future in as_completed(scene_futures):
            scene, views = scene_future.result()
            summary["scenes"] = int(summary["scenes"]) + 1  # type: ignore[call-overload]
            summary["views"] = int(summary["views"]) + views  # type: ignore[call-overload]
            if on_scene:
                on_scene((scene, views))
    finally:
        if own:
            pool.shutdown()
    return summary
