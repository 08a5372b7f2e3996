"""The parallel-jaw gripper: the one home of every gripper dimension.

Gripper frame (GraspNet convention): x is the approach axis (from the gripper into the object),
y the closing axis (the direction the jaws move in), z = x × y. The grasp point ``t`` is the
frame's origin; the fingertips lie on the line ``t + depth · x``.

Along x, the palm occupies ``(-(finger_base + palm_thickness), -finger_base)`` and the fingers
``(-finger_base, depth)``; so a finger is ``depth + finger_base`` long. Along y, the left finger
occupies ``(-(w/2 + finger_thickness), -w/2)`` and the right one ``(w/2, w/2 + finger_thickness)``;
the palm spans ``|y| < w/2 + finger_thickness``. Every part spans ``|z| < finger_height / 2``.
The optional approach sweep is the volume the palm passes through on its way in: a box of the
palm's cross-section behind it, ``approach_sweep`` long.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import GraspArrayError

__all__ = ["GRASPNETAPI_GRASP_DEPTH", "GripperBoxes", "GripperSpec"]

#: The grasp depth δ (fingertips past the grasp point) that graspnetAPI and DGCAN fix: their rect
#: formats imply it (graspnetAPI's ``to_grasp_group``, DGCAN's decoder), the planar track turns
#: rectangles into 6-DoF grasps with it, and it is the default gripper's ``grasp_depth``.
#: The one home of this number.
GRASPNETAPI_GRASP_DEPTH = 0.02


class GripperBoxes(NamedTuple):
    """Axis-aligned boxes in the gripper frame, one per grasp.

    Attributes
    ----------
    center : (n, 3) float64
        Box centres in the gripper frame, metres.
    half_extent : (n, 3) float64
        Half side lengths along the gripper's x, y, z axes, metres.
    """

    center: npt.NDArray[np.float64]
    half_extent: npt.NDArray[np.float64]


@dataclass(frozen=True)
class GripperSpec:
    """Dimensions of a parallel-jaw gripper, metres.

    The defaults are the gripper of the GraspNet-1Billion evaluation (graspnetAPI's
    ``collision_detection``): 1 cm thick, 2 cm high fingers, a 1 cm palm 2 cm behind the grasp
    point, at most 10 cm of opening.

    Attributes
    ----------
    finger_thickness : float
        Size of a finger along the closing axis (y).
    finger_height : float
        Size of the fingers and palm along z. GraspNet labels store it as the grasp "height".
    finger_base : float
        Distance from the grasp point back to the palm's front face; fingers start at x = -base.
    palm_thickness : float
        Size of the palm along the approach axis.
    max_width : float
        Largest jaw opening; wider grasps are infeasible.
    approach_sweep : float
        Length of the optional swept volume behind the palm used by approach-path checks.
    grasp_depth : float
        Default grasp depth δ: how far the fingertips reach past the grasp point when a planar
        grasp is turned into a 6-DoF one (0.02 m, as graspnetAPI and DGCAN use).
    """

    finger_thickness: float = 0.01
    finger_height: float = 0.02
    finger_base: float = 0.02
    palm_thickness: float = 0.01
    max_width: float = 0.1
    approach_sweep: float = 0.05
    grasp_depth: float = GRASPNETAPI_GRASP_DEPTH

    @classmethod
    def graspnet_baseline_detector(cls) -> GripperSpec:
        """The gripper of graspnet-baseline's model-free collision detector (the DGCAN-CD filter).

        Its fingers are 0.06 m long from the palm's front face to the fingertips, so with the
        default δ = 0.02 m the palm sits 0.04 m behind the grasp point; everything else is the
        GraspNet evaluation gripper.
        """
        return cls(finger_base=0.04)

    def __post_init__(self) -> None:
        for name in ("finger_thickness", "finger_height", "palm_thickness", "max_width", "grasp_depth"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise GraspArrayError(f"GripperSpec.{name} must be a positive finite length, got {value!r}")
        for name in ("finger_base", "approach_sweep"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise GraspArrayError(f"GripperSpec.{name} must be a non-negative finite length, got {value!r}")

    @property
    def palm_back(self) -> float:
        """x of the palm's back face (negative), metres."""
        return -(self.finger_base + self.palm_thickness)

    def boxes(
        self,
        width: npt.ArrayLike,
        depth: npt.ArrayLike,
    ) -> dict[str, GripperBoxes]:
        """The gripper's parts as boxes in the gripper frame, for a batch of grasps.

        Parameters
        ----------
        width : (n,) float
            Jaw opening, metres.
        depth : (n,) float
            Grasp depth (fingertip offset along the approach axis), metres.

        Returns
        -------
        dict
            ``left_finger``, ``right_finger``, ``palm``, ``approach_sweep`` (the swept volume behind
            the palm) and ``closing_region`` (the space between the fingers), each a
            :class:`GripperBoxes` with (n, 3) arrays.
        """
        w = np.asarray(width, dtype=np.float64).reshape(-1)
        dep = np.asarray(depth, dtype=np.float64).reshape(-1)
        if w.shape != dep.shape:
            raise GraspArrayError(f"width and depth must have equal length, got {w.shape} and {dep.shape}")
        n = w.shape[0]
        half_h = np.full(n, self.finger_height / 2.0)
        finger_cx = (dep - self.finger_base) / 2.0
        finger_hx = (dep + self.finger_base) / 2.0
        finger_cy = w / 2.0 + self.finger_thickness / 2.0
        finger_hy = np.full(n, self.finger_thickness / 2.0)
        outer_hy = w / 2.0 + self.finger_thickness
        zeros = np.zeros(n)

        def box(cx, cy, hx, hy):  # type: ignore[no-untyped-def]
            return GripperBoxes(np.stack([cx, cy, zeros], axis=1), np.stack([hx, hy, half_h], axis=1))

        palm_cx = np.full(n, -(self.finger_base + self.palm_thickness / 2.0))
        sweep_cx = np.full(n, self.palm_back - self.approach_sweep / 2.0)
        return {
            "left_finger": box(finger_cx, -finger_cy, finger_hx, finger_hy),
            "right_finger": box(finger_cx, finger_cy, finger_hx, finger_hy),
            "palm": box(palm_cx, zeros, np.full(n, self.palm_thickness / 2.0), outer_hy),
            "approach_sweep": box(sweep_cx, zeros, np.full(n, self.approach_sweep / 2.0), outer_hy),
            "closing_region": box(finger_cx, zeros, finger_hx, w / 2.0),
        }
