"""The collision result type and the interface both backends implement."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import GeometryError, GraspArrayError
from graspnet_planar.grasps import Grasps6D
from graspnet_planar.gripper import GripperSpec

__all__ = ["COLLISION_PARTS", "CollisionChecker", "CollisionResult"]

#: The gripper parts whose contact with the scene is a collision (the approach sweep is added
#: when a checker is built with ``approach_sweep=True``).
COLLISION_PARTS: tuple[str, ...] = ("left_finger", "right_finger", "palm")

_BoolArray = npt.NDArray[np.bool_]
_FloatArray = npt.NDArray[np.float64]


# ---------------------------------------------------------------------------------------------
# result type and interface


@dataclass(frozen=True, eq=False)
class CollisionResult:
    """Per-grasp outcome of a collision check.

    Attributes
    ----------
    collision : (n,) bool
        The gripper (a finger or the palm, and the approach sweep where the checker tests it)
        touches scene geometry (objects or table).
    empty : (n,) bool
        Nothing of the objects lies between the fingers (for :class:`PointCollisionChecker`:
        fewer than ``empty_threshold`` scene points do).
    """

    collision: _BoolArray
    empty: _BoolArray

    def __post_init__(self) -> None:
        arrays = []
        for name in ("collision", "empty"):
            arr = np.array(getattr(self, name), dtype=bool, copy=True)
            if arr.ndim != 1:
                raise GraspArrayError(f"CollisionResult.{name} must have shape (n,), got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
            arrays.append(arr)
        if arrays[0].shape != arrays[1].shape:
            raise GraspArrayError(
                f"CollisionResult fields differ in length: collision {arrays[0].shape}, empty {arrays[1].shape}"
            )

    @property
    def ok(self) -> _BoolArray:
        """(n,) bool: neither in collision nor empty."""
        return ~self.collision & ~self.empty

    def __len__(self) -> int:
        return int(self.collision.shape[0])

    def __repr__(self) -> str:
        return (
            f"CollisionResult(n={len(self)}, collision={int(self.collision.sum())}, "
            f"empty={int(self.empty.sum())}, ok={int(self.ok.sum())})"
        )


def _no_grasps() -> CollisionResult:
    return CollisionResult(np.zeros(0, dtype=bool), np.zeros(0, dtype=bool))


@runtime_checkable
class CollisionChecker(Protocol):
    """Anything that scores a batch of grasps in the frame of its scene."""

    def check(self, grasps: Grasps6D) -> CollisionResult:
        """Collision and emptiness of each grasp; see :class:`CollisionResult`."""
        ...


def _validated_grasps(grasps: object) -> Grasps6D:
    if not isinstance(grasps, Grasps6D):
        raise GraspArrayError(f"check() expects a Grasps6D in the scene frame, got {type(grasps).__name__}")
    return grasps


def _validated_gripper(gripper: object) -> GripperSpec:
    if not isinstance(gripper, GripperSpec):
        raise GeometryError(f"gripper must be a GripperSpec, got {type(gripper).__name__}")
    return gripper
