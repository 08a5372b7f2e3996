"""Dense 6-DoF grasp labels on GraspNet's grid, computed from meshes.

For every sampled surface point ``p`` of an object and every slot of the grid (300 approach
views × 12 in-plane angles × 4 depths, :mod:`graspnet_planar.geometry.views`):

1. the grasp: grasp point ``p``, approach ``−view``, rotation ``viewpoint(−view, angle)``,
   fingertips at ``p + depth·approach``;
2. width: the jaws close from the gripper's full opening along the closing axis on the
   fingertip line and stop at the first surfaces they meet (mesh ray casts); the label width is
   the contact distance plus ``2·width_margin``; a grasp whose jaws find no surface, or whose
   width exceeds the gripper's opening, fails (μ = −1);
3. μ: the smallest friction coefficient of GraspNet's list (0.2 … 1.2) in two-contact force
   closure at those contacts (the force-closure engine), else −1;
4. self-collision: the gripper (fingers and palm at that width and depth) against the object
   alone (exact mesh backend), evaluated where μ > 0 (False elsewhere: not evaluated);
5. scene collision (per scene): the same gripper against every object of the scene — the
   grasped one included — and the table, evaluated where μ > 0 and there is no self-collision;
   self-colliding slots are marked colliding too, so graspnetAPI's ``loadGrasp`` (which reads
   only the scene mask) never returns a grasp that goes through its own object.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import ConfigError
from graspnet_planar.geometry.views import (
    GRASP_DEPTHS,
    GRASP_GRID_SHAPE,
    fibonacci_views,
    in_plane_angles,
    viewpoint_rotations,
)
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.contacts import GRASPNET_FRICTION_COEFFICIENTS
from graspnet_planar.sources.graspnet import GraspLabels
from graspnet_planar.synth.objects import SynthObject

__all__ = ["LABEL_DENSITIES", "LabelConfig", "object_grasp_labels", "sample_grasp_points", "scene_collision_labels"]

#: Surface-point spacing (metres) of each ``--label-density``. ``full`` gives about as many points
#: per object as GraspNet-1Billion's labels (object 000: 3,459 points).
LABEL_DENSITIES: dict[str, float] = {"tiny": 0.03, "small": 0.012, "full": 0.004}


@dataclass(frozen=True)
class LabelConfig:
    """Parameters of label generation.

    Attributes
    ----------
    density : str
        ``tiny``, ``small`` or ``full`` (:data:`LABEL_DENSITIES`).
    width_margin : float
        Added to each side of the contact distance to get the label width, metres.
    friction_coefficients : tuple of float
        The μ grid.
    points_per_chunk : int
        Surface points processed together (each expands to 14,400 grasps).
    """

    density: str = "small"
    width_margin: float = 0.005
    friction_coefficients: tuple[float, ...] = GRASPNET_FRICTION_COEFFICIENTS
    points_per_chunk: int = 24

    def __post_init__(self) -> None:
        if self.density not in LABEL_DENSITIES:
            raise ConfigError(f"unknown label density {self.density!r}; expected one of {sorted(LABEL_DENSITIES)}")


def sample_grasp_points(obj: SynthObject, spacing: float, rng: np.random.Generator) -> npt.NDArray[np.float32]:
    """Surface points about ``spacing`` apart: dense area-weighted samples, voxel-downsampled.

    Returns
    -------
    (n, 3) float32
        Object frame, metres.
    """
    from graspnet_planar.scoring.collision import voxel_down_sample

    tri = obj.vertices[obj.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    count = max(200, int(20 * area.sum() / spacing**2))
    face = rng.choice(len(area), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    samples = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    down = voxel_down_sample(samples, spacing)
    # snap each voxel centroid back onto the surface sample nearest to it
    from scipy.spatial import cKDTree

    _, idx = cKDTree(samples).query(down)
    return samples[np.unique(idx)].astype(np.float32)


def _grid_grasps(points: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], ...]:
    """Rotation, grasp point, depth, angle of every slot of ``points`` (flattened in grid order)."""
    nv, na, nd = GRASP_GRID_SHAPE
    views = fibonacci_views(nv)
    angles = in_plane_angles(na)
    # rotations depend on (view, angle) only: compute 3600 once, broadcast over points and depths
    rot_va = viewpoint_rotations(-np.repeat(views, na, axis=0), np.tile(angles, nv)).reshape(nv, na, 3, 3)
    n = len(points)
    rotation = np.broadcast_to(rot_va[None, :, :, None], (n, nv, na, nd, 3, 3)).reshape(-1, 3, 3)
    grasp_point = np.broadcast_to(points[:, None, None, None, :], (n, nv, na, nd, 3)).reshape(-1, 3)
    depth = np.broadcast_to(np.asarray(GRASP_DEPTHS)[None, None, None, :], (n, nv, na, nd)).reshape(-1)
    angle = np.broadcast_to(angles[None, None, :, None], (n, nv, na, nd)).reshape(-1)
    return rotation, grasp_point, depth, angle


def object_grasp_labels(
    obj: SynthObject,
    rng: np.random.Generator,
    config: LabelConfig = LabelConfig(),
    gripper: GripperSpec | None = None,
    *,
    progress: Callable[[int], None] | None = None,
) -> GraspLabels:
    """Dense labels of one object (object frame), see the module docstring.

    Parameters
    ----------
    progress : callable, optional
        Called with the number of surface points finished after each chunk.
    """
    from graspnet_planar.scoring.collision import MeshCollisionChecker
    from graspnet_planar.scoring.contacts import friction_grid_score
    from graspnet_planar.scoring.force_closure import MeshContactFinder
    from graspnet_planar.scoring.scene import CollisionScene, PosedMesh

    grip = gripper or GripperSpec()
    points = sample_grasp_points(obj, LABEL_DENSITIES[config.density], rng)
    n = len(points)
    grid = (n, *GRASP_GRID_SHAPE)
    offsets = np.zeros((*grid, 3), dtype=np.float32)
    scores = np.full(grid, -1.0, dtype=np.float32)
    collision = np.zeros(grid, dtype=bool)
    finder = MeshContactFinder(obj.vertices, obj.faces, threads=1)
    self_checker = MeshCollisionChecker(CollisionScene([PosedMesh(obj.vertices, obj.faces, np.eye(4))]), grip)
    per_point = int(np.prod(GRASP_GRID_SHAPE))
    for start in range(0, n, config.points_per_chunk):
        stop = min(start + config.points_per_chunk, n)
        rotation, grasp_point, depth, angle = _grid_grasps(points[start:stop].astype(np.float64))
        approach = rotation[:, :, 0]
        closing = rotation[:, :, 1]
        contacts = finder.find_contacts(
            grasp_point + depth[:, None] * approach, closing, np.full(len(depth), grip.max_width)
        )
        gap = np.linalg.norm(contacts.points[:, 1] - contacts.points[:, 0], axis=1)
        width = np.where(contacts.found, gap + 2 * config.width_margin, 0.0)
        feasible = contacts.found & (width <= grip.max_width)
        mu = np.where(feasible, friction_grid_score(contacts, config.friction_coefficients), -1.0)
        good = np.flatnonzero(mu > 0)
        hit = np.zeros(len(mu), dtype=bool)
        if good.size:
            g = Grasps6D(
                rotation=rotation[good], translation=grasp_point[good], width=width[good], depth=depth[good],
                rotation_tolerance=1e-4,
            )  # fmt: skip
            hit[good] = self_checker.check(g).collision
        sl = slice(start * per_point, stop * per_point)
        offsets.reshape(-1, 3)[sl] = np.stack([angle, depth, np.where(feasible, width, 0.0)], axis=1)
        scores.reshape(-1)[sl] = mu
        collision.reshape(-1)[sl] = hit
        if progress is not None:
            progress(stop - start)
    return GraspLabels(points=points, offsets=offsets, scores=scores, collision=collision)


def scene_collision_labels(
    labels: Callable[[int], GraspLabels],
    objects: Sequence[SynthObject],
    poses: npt.NDArray[np.float64],
    gripper: GripperSpec | None = None,
) -> list[npt.NDArray[np.bool_]]:
    """Per-object scene collision masks (scene order), see the module docstring.

    Parameters
    ----------
    labels : callable
        ``labels(k)`` gives the dense labels of the scene's k-th object; they are loaded one
        object at a time, so only one object's grid (up to ~0.5 GB at full density) is in memory.
    objects : sequence of SynthObject
        Their meshes.
    poses : (k, 4, 4) float
        Object → table.
    """
    from graspnet_planar.scoring.collision import MeshCollisionChecker
    from graspnet_planar.scoring.scene import CollisionScene, PosedMesh, Table

    grip = gripper or GripperSpec()
    scene = CollisionScene(
        [PosedMesh(o.vertices, o.faces, p, k) for k, (o, p) in enumerate(zip(objects, poses, strict=True))],
        Table(np.eye(4)),
    )
    checker = MeshCollisionChecker(scene, grip)
    masks = []
    views = fibonacci_views(GRASP_GRID_SHAPE[0])
    for k, pose in enumerate(poses):
        lab = labels(k)
        mask = lab.collision.copy()
        flat = np.flatnonzero((lab.scores > 0) & ~lab.collision)
        if flat.size:
            point_idx, view_idx, _, _ = np.unravel_index(flat, lab.scores.shape)
            off = lab.offsets.reshape(-1, 3)[flat].astype(np.float64)
            local = viewpoint_rotations(-views[view_idx], off[:, 0])
            g = Grasps6D(
                rotation=local, translation=lab.points[point_idx].astype(np.float64), width=off[:, 2], depth=off[:, 1],
                rotation_tolerance=1e-4,
            ).transformed(pose)  # fmt: skip
            mask.reshape(-1)[flat] = checker.check(g).collision
        masks.append(mask)
        del lab
    return masks
