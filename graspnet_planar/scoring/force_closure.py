"""Force closure of parallel-jaw grasps: jaw contacts, the critical friction coefficient, and the
GraspNet grid score.

For each grasp, the two jaws start at ``c ± (width/2)·y`` on the fingertip line (``c`` = the
fingertip centre ``t + depth·x``, ``y`` the closing axis) and close toward ``c``; each stops at the
first surface it meets. With unit contact normals ``n_i`` and the line ``l`` between the contacts,
``α_i = arccos(|n_i·l| / |l|)``; the grasp is in force closure for friction μ iff
``max(α_1, α_2) ≤ arctan μ`` (Nguyen's two-contact test, as dex-net/graspnetAPI apply it). The
critical coefficient is ``μ* = tan(max α)``, and the GraspNet score is the smallest μ of a list
(0.2, 0.4, …, 1.2) that passes, else −1. A jaw that meets no surface, or a grasp wider than the
gripper opens, scores −1.

Two contact finders share one interface (:class:`ContactFinder`):

* :class:`MeshContactFinder` — exact ray casts against the triangle mesh (open3d), face normals;
* :class:`~graspnet_planar.scoring.sdf.SdfContactFinder` — dex-net's march on a signed-distance
  grid (what graspnetAPI's evaluation uses).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from graspnet_planar.arrays import open3d_tensor
from graspnet_planar.errors import GeometryError
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperSpec
from graspnet_planar.scoring.contacts import (
    GRASPNET_FRICTION_COEFFICIENTS,
    JawContacts,
    critical_friction,
    friction_grid_score,
)
from graspnet_planar.scoring.scene import check_pose

__all__ = [
    "GRASPNET_FRICTION_COEFFICIENTS",
    "ContactFinder",
    "ForceClosure",
    "ForceClosureResult",
    "MeshContactFinder",
]


class ContactFinder(Protocol):
    """Finds where the two jaws of each grasp first touch one object (object frame)."""

    def find_contacts(
        self,
        fingertip_center: npt.NDArray[np.float64],
        closing_axis: npt.NDArray[np.float64],
        width: npt.NDArray[np.float64],
    ) -> JawContacts:
        """Contacts of jaws closing from ``c ± (w/2)·y`` toward ``c``.

        Parameters
        ----------
        fingertip_center : (n, 3) float64
            Object frame, metres.
        closing_axis : (n, 3) float64
            Unit vectors, object frame.
        width : (n,) float64
            Jaw opening, metres.
        """
        ...


class MeshContactFinder:
    """Jaw contacts by ray casting against a triangle mesh (open3d ``RaycastingScene``).

    Each jaw is a ray from its start point toward the fingertip centre, limited to ``width/2``;
    the contact is the first triangle hit and its normal the triangle's normal, oriented outward
    for a consistently wound (counter-clockwise from outside) mesh. The test uses ``|n·l|``, so a
    flipped normal changes nothing but the reported direction.

    Parameters
    ----------
    vertices : (v, 3) float
        Object frame, metres.
    faces : (f, 3) int
        Triangles.
    threads : int
        Threads for the ray caster; 0 = all cores (open3d's default), 1 for per-core benchmarks.
    """

    def __init__(self, vertices: npt.ArrayLike, faces: npt.ArrayLike, *, threads: int = 0) -> None:
        import open3d as o3d

        v = np.ascontiguousarray(vertices, dtype=np.float32)
        f = np.ascontiguousarray(faces, dtype=np.uint32)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise GeometryError(f"mesh must be (v, 3) vertices and (f, 3) faces, got {v.shape} and {f.shape}")
        if not np.all(np.isfinite(v)):
            raise GeometryError("mesh vertices hold NaN or infinity")
        if f.max() >= len(v):
            raise GeometryError(f"mesh face index {int(f.max())} out of range for {len(v)} vertices")
        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=threads)

        self._scene.add_triangles(open3d_tensor(v), open3d_tensor(f))
        self._threads = threads

    def find_contacts(
        self,
        fingertip_center: npt.NDArray[np.float64],
        closing_axis: npt.NDArray[np.float64],
        width: npt.NDArray[np.float64],
    ) -> JawContacts:
        c = np.asarray(fingertip_center, dtype=np.float64).reshape(-1, 3)
        y = np.asarray(closing_axis, dtype=np.float64).reshape(-1, 3)
        half = np.asarray(width, dtype=np.float64).reshape(-1) / 2.0
        n = c.shape[0]
        if n == 0:
            return JawContacts.empty()
        starts = np.concatenate([c - half[:, None] * y, c + half[:, None] * y])  # jaw 0 at −y, jaw 1 at +y
        dirs = np.concatenate([y, -y])
        rays = np.concatenate([starts, dirs], axis=1).astype(np.float32)
        out = self._scene.cast_rays(open3d_tensor(rays), nthreads=self._threads)
        t_hit = out["t_hit"].numpy().astype(np.float64)
        normals = out["primitive_normals"].numpy().astype(np.float64)
        reach = np.concatenate([half, half])
        hit = np.isfinite(t_hit) & (t_hit <= reach)
        points = starts + np.where(hit, t_hit, np.nan)[:, None] * dirs
        normals = np.where(hit[:, None], normals, np.nan)
        found = hit[:n] & hit[n:]
        return JawContacts(
            found=found,
            points=np.stack([points[:n], points[n:]], axis=1),
            normals=np.stack([normals[:n], normals[n:]], axis=1),
        )


@dataclass(frozen=True, eq=False)
class ForceClosureResult:
    """Force-closure verdicts for a batch of grasps.

    Attributes
    ----------
    critical_friction : (n,) float64
        ``μ* = tan(max α)``; ``inf`` when a jaw finds no contact or the grasp is too wide.
    score : (n,) float64
        Smallest friction coefficient of the list that passes, else −1 (GraspNet's label value).
    contacts : JawContacts
        Contact points and normals in the object frame.
    """

    critical_friction: npt.NDArray[np.float64]
    score: npt.NDArray[np.float64]
    contacts: JawContacts


class ForceClosure:
    """Scores grasps on one object by the two-contact antipodal test.

    Parameters
    ----------
    finder : ContactFinder
        :class:`MeshContactFinder` or :class:`~graspnet_planar.scoring.sdf.SdfContactFinder`.
    friction_coefficients : sequence of float
        The μ grid of the score (GraspNet: 0.2 … 1.2).
    gripper : GripperSpec
        Grasps wider than ``gripper.max_width`` score −1.
    """

    def __init__(
        self,
        finder: ContactFinder,
        *,
        friction_coefficients: tuple[float, ...] = GRASPNET_FRICTION_COEFFICIENTS,
        gripper: GripperSpec | None = None,
    ) -> None:
        mus = tuple(float(m) for m in friction_coefficients)
        if not mus or any(not (np.isfinite(m) and m > 0) for m in mus):
            raise GeometryError(f"friction coefficients must be positive and finite, got {friction_coefficients!r}")
        self.finder = finder
        self.friction_coefficients = tuple(sorted(mus))
        self.gripper = gripper or GripperSpec()

    def evaluate(self, grasps: Grasps6D, object_pose: npt.ArrayLike | None = None) -> ForceClosureResult:
        """Score grasps against the finder's object.

        Parameters
        ----------
        grasps : Grasps6D
            In the frame of ``object_pose`` (e.g. the camera frame).
        object_pose : (4, 4) float, optional
            Object frame → the grasps' frame; identity when the grasps are in the object frame.
        """
        center = grasps.fingertip_center
        axis = grasps.closing_axis
        if object_pose is not None:
            pose = check_pose(object_pose, "object pose")
            rot = pose[:3, :3]
            center = (center - pose[:3, 3]) @ rot
            axis = axis @ rot
        contacts = self.finder.find_contacts(center, axis, grasps.width)
        too_wide = grasps.width > self.gripper.max_width
        mu_star = np.where(too_wide, np.inf, critical_friction(contacts))
        score = np.where(too_wide, -1.0, friction_grid_score(contacts, self.friction_coefficients))
        return ForceClosureResult(critical_friction=mu_star, score=score, contacts=contacts)
