"""Evaluation protocols as named, versioned objects: the one home of every protocol number.

``graspnet-1billion-v1`` is graspnetAPI 1.2.11's ``GraspNetEval.eval_scene`` exactly;
``graspnet-planar-v1`` is the DGCAN planar track: the views with camera tilt < 15°, planar grasps
turned into top-down 6-DoF grasps (grasp depth δ = 0.02 m), then the same scoring. Reports record
the protocol's name and every parameter, and leaderboards refuse to mix protocols.

μ list: graspnetAPI evaluates μ ∈ {0.2, 0.4, …, 1.2} and averages AP over all six; the DGCAN
paper's text says "0.2 to 1.0", which the GraspNet maintainers call a typo of the original paper
(graspnet-baseline issue 25), and published numbers (DGCAN's included, computed with graspnetAPI)
use the six values. The default is therefore 0.2 … 1.2; a protocol with another list gets another
name.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from graspnet_planar.errors import ConfigError
from graspnet_planar.geometry.points import GRASPNET_TABLE_GRID, GRASPNET_TABLE_SIZE
from graspnet_planar.gripper import GRASPNETAPI_GRASP_DEPTH, GripperSpec
from graspnet_planar.scoring.collision import GRASPNET_EMPTY_THRESHOLD, GRASPNET_VOXEL_SIZE
from graspnet_planar.scoring.contacts import GRASPNET_FRICTION_COEFFICIENTS

__all__ = ["GRASPNET_1BILLION_V1", "GRASPNET_PLANAR_V1", "PROTOCOLS", "Protocol", "get_protocol"]


@dataclass(frozen=True)
class Protocol:
    """Every parameter of an AP evaluation.

    Attributes
    ----------
    name : str
        Versioned name; two protocols with the same name have the same parameters.
    friction_coefficients : tuple of float
        μ values of AP_μ (ascending); AP is their mean.
    top_k : int
        Precision@k for k = 1 … top_k (denominator k).
    per_object_top : int
        Grasps kept per object before the global cut.
    max_width : float
        Predicted widths are clipped to [0, max_width] metres.
    nms_translation : float
        Grasp NMS: a lower-scored grasp closer than this (m) ...
    nms_rotation_deg : float
        ... and rotated by less than this (degrees) from a kept one is removed.
    voxel_size : float
        Model points are voxel-downsampled to this size (m) for assignment and collision.
    empty_threshold : int
        A grasp with fewer model points between its fingers is "empty" (a failure).
    crop_margin : float
        Collision points are cropped to the assigned object's bounding box ± this (m).
    table_size : (float, float, float)
        The table slab of the collision model: x, y, thickness (m), grid ``table_grid``.
    table_grid : float
    max_view_tilt_deg : float or None
        Only views whose camera tilt is under this angle are scored (the planar track).
    planar_grasp_depth : float or None
        Grasp depth δ used to turn planar grasps into 6-DoF ones (planar track).
    implausible_rows : str
        ``"refuse"``: rows outside the physical working range (fingertips nearer than 0.1 m or
        behind the camera, absurd widths) refuse the submission; ``"warn"``: in the formats
        graspnetAPI scores (graspnet-6dof, graspnetapi-rect) they are warnings and are scored as
        graspnetAPI scores them (``docs/submissions.md`` lists each rule).
    gripper : GripperSpec
        The gripper of the collision model (graspnetAPI's ``collision_detection`` dimensions by
        default). Part of the protocol, so reports record it and a changed gripper needs a new name.

    Defaults come from their one home: the μ grid from :mod:`graspnet_planar.scoring.contacts`,
    the point-model numbers from :mod:`graspnet_planar.scoring.collision`, widths and δ from
    :mod:`graspnet_planar.gripper`.
    """

    name: str
    friction_coefficients: tuple[float, ...] = GRASPNET_FRICTION_COEFFICIENTS
    top_k: int = 50
    per_object_top: int = 10
    max_width: float = GripperSpec.max_width
    nms_translation: float = 0.03
    nms_rotation_deg: float = 30.0
    voxel_size: float = GRASPNET_VOXEL_SIZE
    empty_threshold: int = GRASPNET_EMPTY_THRESHOLD
    crop_margin: float = 0.05
    table_size: tuple[float, float, float] = GRASPNET_TABLE_SIZE
    table_grid: float = GRASPNET_TABLE_GRID
    max_view_tilt_deg: float | None = None
    planar_grasp_depth: float | None = None
    implausible_rows: str = "refuse"
    gripper: GripperSpec = GripperSpec()  # noqa: RUF009 - frozen dataclass, safe default

    def __post_init__(self) -> None:
        if self.implausible_rows not in ("refuse", "warn"):
            raise ConfigError(
                f"protocol {self.name}: implausible_rows must be 'refuse' or 'warn', got {self.implausible_rows!r}"
            )

    @property
    def grasp_depth(self) -> float:
        """δ for turning rectangles into 6-DoF grasps: the planar track's, else the gripper's."""
        return self.gripper.grasp_depth if self.planar_grasp_depth is None else self.planar_grasp_depth

    def to_dict(self) -> dict[str, Any]:
        """Name and parameters, JSON-able (recorded in every report)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    @property
    def ap_indices(self) -> dict[str, int]:
        """Column of AP0.4 and AP0.8 in the μ list (graspnetAPI's columns 1 and 3)."""
        out = {}
        for label, mu in (("AP0.4", 0.4), ("AP0.8", 0.8)):
            for i, m in enumerate(self.friction_coefficients):
                if abs(m - mu) < 1e-9:
                    out[label] = i
        return out


#: graspnetAPI 1.2.11's evaluation: every submission it scores is scored, with its numbers.
GRASPNET_1BILLION_V1 = Protocol(name="graspnet-1billion-v1", implausible_rows="warn")
GRASPNET_PLANAR_V1 = Protocol(
    name="graspnet-planar-v1", max_view_tilt_deg=15.0, planar_grasp_depth=GRASPNETAPI_GRASP_DEPTH
)

#: The protocols by name.
PROTOCOLS: dict[str, Protocol] = {p.name: p for p in (GRASPNET_1BILLION_V1, GRASPNET_PLANAR_V1)}


def get_protocol(name: str) -> Protocol:
    """A protocol by name, with the known names in the error."""
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ConfigError(f"unknown protocol {name!r}; known: {', '.join(PROTOCOLS)}") from None
