"""Synthetic scene composition: objects resting on a table, and the cameras' trajectories.

Frames: the table frame has z up with the table top at z = 0 (``docs/conventions.md``). Object
poses are object → table; camera poses are camera → table (GraspNet's ``cam0_wrt_table`` is the
pose of view 0, and ``camera_poses[i]`` is view i relative to view 0).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.arrays import open3d_tensor
from graspnet_planar.errors import GeometryError
from graspnet_planar.geometry.rotations import rigid_inverse
from graspnet_planar.synth.objects import SynthObject

__all__ = [
    "SceneLayout",
    "camera_trajectory",
    "compose_scene",
    "meshes_overlap",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class SceneLayout:
    """Objects placed on the table.

    Attributes
    ----------
    object_ids : tuple of int
        Dataset ids, in scene order (the order of ``object_id_list.txt``, the XML and the
        collision labels).
    poses : (k, 4, 4) float64
        Object → table.
    """

    object_ids: tuple[int, ...]
    poses: npt.NDArray[np.float64]


def _fcl_bvh(vertices: npt.NDArray[np.float64], faces: npt.NDArray[np.int64]) -> Any:
    import fcl

    model = fcl.BVHModel()
    model.beginModel(len(vertices), len(faces))
    model.addSubModel(np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int32))
    model.endModel()
    return model


def meshes_overlap(
    a: SynthObject,
    pose_a: npt.NDArray[np.float64],
    b: SynthObject,
    pose_b: npt.NDArray[np.float64],
    *,
    margin: float = 0.0,
) -> bool:
    """Whether two posed watertight meshes intersect or one contains the other.

    Surfaces are tested with fcl (BVH against BVH; with ``margin`` > 0, closer than ``margin``
    counts as overlap, via fcl's distance query); containment by testing one vertex of each mesh
    against the other's solid (ray parity, open3d).
    """
    import fcl
    import open3d as o3d

    def obj(mesh: SynthObject, pose: npt.NDArray[np.float64]) -> Any:
        return fcl.CollisionObject(_fcl_bvh(mesh.vertices, mesh.faces), fcl.Transform(pose[:3, :3], pose[:3, 3]))

    oa, ob = obj(a, pose_a), obj(b, pose_b)
    if margin > 0:
        result = fcl.DistanceResult()
        if fcl.distance(oa, ob, fcl.DistanceRequest(), result) < margin:
            return True
    elif fcl.collide(oa, ob, fcl.CollisionRequest(), fcl.CollisionResult()):
        return True
    for inner, inner_pose, outer, outer_pose in ((a, pose_a, b, pose_b), (b, pose_b, a, pose_a)):
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            open3d_tensor(np.ascontiguousarray(outer.vertices, dtype=np.float32)),
            open3d_tensor(np.ascontiguousarray(outer.faces, dtype=np.uint32)),
        )
        probe = (rigid_inverse(outer_pose) @ inner_pose)[:3] @ np.append(inner.vertices[0], 1.0)
        occupancy = scene.compute_occupancy(open3d_tensor(probe[None].astype(np.float32)))
        if occupancy.numpy()[0] > 0.5:
            return True
    return False


def _stable_poses(obj: SynthObject) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Resting orientations (object → table, lowest point on z = 0) and their probabilities."""
    import trimesh

    mesh = trimesh.Trimesh(obj.vertices, obj.faces, process=False)
    transforms, probs = trimesh.poses.compute_stable_poses(mesh, n_samples=1)
    if len(transforms) == 0:
        transforms, probs = np.eye(4)[None], np.ones(1)
    probs = np.asarray(probs, dtype=np.float64)
    return np.asarray(transforms, dtype=np.float64), probs / probs.sum()


def compose_scene(
    objects: Sequence[SynthObject],
    object_ids: Sequence[int],
    rng: np.random.Generator,
    *,
    area: tuple[float, float] = (0.5, 0.4),
    gap: float = 0.005,
    attempts: int = 300,
) -> SceneLayout:
    """Place objects on the table in stable poses, without interpenetration.

    Each object takes a stable resting pose (drawn by its probability), a random yaw, and a
    random position in the ``area`` (metres, centred on the table origin); a placement closer
    than ``gap`` to an object already placed (fcl distance) is redrawn, up to ``attempts`` times.

    Raises
    ------
    GeometryError
        An object cannot be placed (the area is too crowded).
    """
    if len(objects) != len(object_ids):
        raise GeometryError(f"{len(objects)} objects but {len(object_ids)} ids")
    placed: list[tuple[SynthObject, npt.NDArray[np.float64]]] = []
    poses: dict[int, npt.NDArray[np.float64]] = {}
    # largest footprints first: they are the hardest to fit
    order = sorted(range(len(objects)), key=lambda k: -float(np.prod(np.sort(objects[k].extents)[1:])))
    for k in order:
        obj, object_id = objects[k], object_ids[k]
        transforms, probs = _stable_poses(obj)
        for _ in range(attempts):
            rest = transforms[rng.choice(len(transforms), p=probs)]
            yaw = rng.uniform(-np.pi, np.pi)
            turn = np.eye(4)
            turn[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
            pose = turn @ rest
            lowest = (obj.vertices @ pose[:3, :3].T)[:, 2].min()
            footprint = obj.vertices @ pose[:3, :3].T
            half = (footprint.max(axis=0) - footprint.min(axis=0))[:2] / 2
            span = np.maximum(np.asarray(area) / 2 - half, 0.0)
            centre_offset = (footprint.max(axis=0) + footprint.min(axis=0))[:2] / 2
            pose[:2, 3] = rng.uniform(-span, span) - centre_offset
            pose[2, 3] = -lowest
            if not any(meshes_overlap(obj, pose, other, other_pose, margin=gap) for other, other_pose in placed):
                placed.append((obj, pose))
                poses[k] = pose
                break
        else:
            raise GeometryError(
                f"could not place object {object_id} ({obj.name}) without overlap in {attempts} tries; "
                "use fewer objects per scene or a larger area"
            )
    return SceneLayout(tuple(int(i) for i in object_ids), np.stack([poses[k] for k in range(len(objects))]))


def _look_at(
    position: npt.NDArray[np.float64], azimuth: float, target: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Camera → table pose at ``position`` looking at ``target``; image x along the azimuth tangent."""
    forward = target - position
    forward /= np.linalg.norm(forward)
    right = np.array([-np.sin(azimuth), np.cos(azimuth), 0.0])
    right -= forward * (right @ forward)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, down, forward], axis=1)
    pose[:3, 3] = position
    return pose


def camera_trajectory(
    num_views: int = 256,
    *,
    max_tilt_deg: float = 50.0,
    distance: tuple[float, float] = (0.5, 0.65),
    turns: float = 3.0,
    target: Sequence[float] = (0.0, 0.0, 0.02),
) -> npt.NDArray[np.float64]:
    """Camera → table poses along a spiral arc above the table, like GraspNet's 256 views.

    View ``i`` sits at tilt ``max_tilt·(i/(n−1))^1.5`` from the table normal, azimuth
    ``2π·turns·i/n`` and a distance swinging between ``distance`` bounds, looking at ``target``.
    With the defaults 45 % of the views are within 15° of top-down (the planar track's views).

    Returns
    -------
    (num_views, 4, 4) float64
    """
    i = np.arange(num_views, dtype=np.float64)
    frac = i / max(num_views - 1, 1)
    tilt = np.radians(max_tilt_deg) * frac**1.5
    azimuth = 2.0 * np.pi * turns * i / num_views
    radius = distance[0] + (distance[1] - distance[0]) * 0.5 * (1 - np.cos(2 * np.pi * 2 * frac))
    tgt = np.asarray(target, dtype=np.float64)
    poses = []
    for t, a, r in zip(tilt, azimuth, radius, strict=True):
        position = tgt + r * np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])
        poses.append(_look_at(position, a, tgt))
    return np.stack(poses)
