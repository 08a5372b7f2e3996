"""Scene geometry for the scoring engines: posed object meshes and the table.

All poses map a local frame into the *scene frame*, the frame the grasps are expressed in
(usually a view's camera frame). Meshes are triangle soups in their object frame, metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import GeometryError
from graspnet_planar.geometry.rotations import check_pose

__all__ = ["CollisionScene", "PosedMesh", "Table", "check_pose"]


@dataclass(frozen=True, eq=False)
class PosedMesh:
    """A triangle mesh placed in the scene.

    Attributes
    ----------
    vertices : (v, 3) float64
        Vertex positions in the object frame, metres.
    faces : (f, 3) int64
        Vertex indices of each triangle, counter-clockwise seen from outside.
    pose : (4, 4) float64
        Object frame → scene frame.
    object_id : int
        Dataset object id (−1 if unknown).
    """

    vertices: npt.NDArray[np.float64]
    faces: npt.NDArray[np.int64]
    pose: npt.NDArray[np.float64]
    object_id: int = -1

    def __post_init__(self) -> None:
        what = f"mesh of object {self.object_id}"
        v = np.array(self.vertices, dtype=np.float64, copy=True)
        f = np.array(self.faces, dtype=np.int64, copy=True)
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
            raise GeometryError(f"{what}: vertices must have shape (v, 3) with v > 0, got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
            raise GeometryError(f"{what}: faces must have shape (f, 3) with f > 0, got {f.shape}")
        if not np.all(np.isfinite(v)):
            raise GeometryError(f"{what}: vertices hold NaN or infinity")
        if f.min() < 0 or f.max() >= v.shape[0]:
            raise GeometryError(f"{what}: face indices out of range [0, {v.shape[0]})")
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "pose", check_pose(self.pose, what))
        object.__setattr__(self, "object_id", int(self.object_id))

    @property
    def scene_vertices(self) -> npt.NDArray[np.float64]:
        """(v, 3) vertices in the scene frame."""
        return self.vertices @ self.pose[:3, :3].T + self.pose[:3, 3]


@dataclass(frozen=True, eq=False)
class Table:
    """The support surface: its top is the plane z = 0 of the table frame, +z up.

    Attributes
    ----------
    pose : (4, 4) float64
        Table frame → scene frame.
    size : (float, float, float) or None
        ``None`` (default): the table is the half-space below its top (z ≤ 0). Otherwise a box of
        ``(size_x, size_y, thickness)`` metres centred under the origin, top face at z = 0.
    """

    pose: npt.NDArray[np.float64]
    size: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "pose", check_pose(self.pose, "table"))
        if self.size is not None:
            size = tuple(float(s) for s in self.size)
            if len(size) != 3 or not all(np.isfinite(s) and s > 0 for s in size):
                raise GeometryError(f"table size must be three positive lengths, got {self.size!r}")
            object.__setattr__(self, "size", size)

    @property
    def normal(self) -> npt.NDArray[np.float64]:
        """(3,) the table's up direction in the scene frame."""
        return self.pose[:3, 2].copy()


@dataclass(frozen=True, eq=False)
class CollisionScene:
    """Everything a gripper can hit: posed meshes and, optionally, the table.

    Attributes
    ----------
    meshes : tuple of PosedMesh
    table : Table or None
    """

    meshes: tuple[PosedMesh, ...]
    table: Table | None = None

    def __init__(self, meshes: Sequence[PosedMesh], table: Table | None = None) -> None:
        object.__setattr__(self, "meshes", tuple(meshes))
        object.__setattr__(self, "table", table)
        for m in self.meshes:
            if not isinstance(m, PosedMesh):
                raise GeometryError(f"CollisionScene.meshes must hold PosedMesh, got {type(m).__name__}")
