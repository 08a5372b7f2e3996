"""Jaw contacts of parallel-jaw grasps and the two-contact force-closure test of graspnetAPI.

:class:`JawContacts` holds, for a batch of grasps, where each of the two jaws touches the object
and the outward surface normal there (object frame, metres). :func:`friction_cone_angles`,
:func:`critical_friction` and :func:`friction_grid_score` turn them into the force-closure numbers
of the GraspNet-1Billion evaluation.

The test reproduces dex-net's ``PointGraspMetrics3D.force_closure`` with ``use_abs_value=True`` (the
path graspnetAPI takes for two contacts; friction cones, soft fingers and the QP are not used). For
contact ``i`` with inward normal ``n = −normal_i`` and the segment ``d = p_other − p_i``::

    alpha_i = arccos( (|n · d| / |n|) / |d| )        # evaluated in this order, as dex-net does
    fails at friction coefficient mu   iff   alpha_i > arctan(mu)

A grasp is in force closure at ``mu`` iff both jaws found a contact, the two contact points differ,
and neither angle fails. The comparison is made on angles (not tangents), so ties fall the way
they fall in graspnetAPI. Rounding can push ``|n·d| / (|n||d|)`` a hair above 1; ``arccos`` is then
NaN, ``NaN > arctan(mu)`` is false, and dex-net lets the contact pass: here such an angle counts
as 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.arrays import readonly
from graspnet_planar.errors import GraspArrayError

__all__ = [
    "GRASPNET_FRICTION_COEFFICIENTS",
    "LABEL_SCORE_OFFSET",
    "JawContacts",
    "critical_friction",
    "friction_cone_angles",
    "friction_grid_score",
    "label_score",
]

#: The friction coefficients of the GraspNet-1Billion evaluation (``eval_grasp``'s ``fc_list``) and
#: of its labels: the one home of this grid (labels, re-scoring and the protocols all take it from here).
GRASPNET_FRICTION_COEFFICIENTS: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)

#: graspnetAPI's label score is ``LABEL_SCORE_OFFSET − μ`` (0.9 at μ = 0.2 … −0.1 at μ = 1.2).
LABEL_SCORE_OFFSET = 1.1


def label_score(friction_coefficient: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The ranking score GraspNet labels carry for a friction coefficient: ``1.1 − μ``.

    The one home of the rule (graspnetAPI's ``score = 1.1 - friction_coef``): label loaders,
    the label pipeline and the synthetic labels all call it.

    Parameters
    ----------
    friction_coefficient : (n,) float
        μ of each grasp (lower is better).

    Returns
    -------
    (n,) float64
    """
    return LABEL_SCORE_OFFSET - np.asarray(friction_coefficient, dtype=np.float64)



@dataclass(frozen=True, eq=False)
class JawContacts:
    """Where the two jaws of each grasp touch the object.

    Jaw 0 closes from ``center − width/2 · axis`` along ``+axis``, jaw 1 from
    ``center + width/2 · axis`` along ``−axis`` (dex-net's two lines of action).

    Attributes
    ----------
    found : (n,) bool
        Both jaws found a contact (dex-net's ``contacts_found``).
    points : (n, 2, 3) float64
        Contact points, object frame, metres. NaN for a jaw that found no contact; a jaw's point
        is kept when only the other jaw failed.
    normals : (n, 2, 3) float64
        Surface normals at the contacts, object frame, facing the jaw that touches there: dex-net
        flips the SDF normal against the jaw's closing direction, so it is the outward normal for
        a jaw that comes from outside the object (the normal case) and the inward one for a jaw
        that starts inside and leaves it. Unit vectors to float32 precision (dex-net passes them
        through float32); NaN where the jaw found no contact. The force-closure test uses
        ``|n · d|``, so the sign never changes a score.

    Indexing with an int, a slice, a boolean mask or an index array returns a ``JawContacts``.
    """

    found: npt.NDArray[np.bool_]
    points: npt.NDArray[np.float64]
    normals: npt.NDArray[np.float64]

    def __post_init__(self) -> None:
        found = np.array(self.found, dtype=bool, copy=True)
        points = np.array(self.points, dtype=np.float64, copy=True)
        normals = np.array(self.normals, dtype=np.float64, copy=True)
        if found.ndim != 1:
            raise GraspArrayError(f"JawContacts.found must have shape (n,), got {found.shape}")
        n = found.shape[0]
        for name, arr in (("points", points), ("normals", normals)):
            if arr.shape != (n, 2, 3):
                raise GraspArrayError(f"JawContacts.{name} must have shape ({n}, 2, 3), got {arr.shape}")
        object.__setattr__(self, "found", readonly(found))
        object.__setattr__(self, "points", readonly(points))
        object.__setattr__(self, "normals", readonly(normals))

    @classmethod
    def empty(cls) -> JawContacts:
        """A batch of zero grasps."""
        return cls(np.zeros(0, dtype=bool), np.zeros((0, 2, 3)), np.zeros((0, 2, 3)))

    @property
    def jaw_found(self) -> npt.NDArray[np.bool_]:
        """(n, 2) bool: whether each jaw found a contact."""
        return ~np.isnan(self.points[:, :, 0])

    def __len__(self) -> int:
        return int(self.found.shape[0])

    def __getitem__(self, index: Any) -> JawContacts:
        """Select grasps with an int, a slice, a boolean mask or an index array."""
        if isinstance(index, (int, np.integer)):
            index = slice(int(index), int(index) + 1) if int(index) != -1 else slice(-1, None)
        return JawContacts(self.found[index], self.points[index], self.normals[index])

    @classmethod
    def concatenate(cls, parts: Sequence[JawContacts]) -> JawContacts:
        """Join batches in order."""
        if not parts:
            return cls.empty()
        return cls(
            np.concatenate([p.found for p in parts]),
            np.concatenate([p.points for p in parts]),
            np.concatenate([p.normals for p in parts]),
        )


def friction_cone_angles(contacts: JawContacts) -> npt.NDArray[np.float64]:
    """Angle between each contact's normal and the line to the other contact, as dex-net computes it.

    Parameters
    ----------
    contacts : JawContacts
        n grasps.

    Returns
    -------
    (n, 2) float64
        ``alpha`` of jaw 0 and jaw 1, radians, in ``[0, π/2]``. An angle whose ``arccos`` argument
        rounds above 1 is 0 (dex-net passes it). NaN where the grasp has no two distinct contacts
        (not found, or both contacts at the same point).
    """
    n = len(contacts)
    if n == 0:
        return np.zeros((0, 2))
    p = contacts.points
    valid = contacts.found & ~np.all(p[:, 0] == p[:, 1], axis=1)
    alphas = np.full((n, 2), np.nan)
    if not valid.any():
        return alphas
    p = p[valid]
    inward = -contacts.normals[valid]
    with np.errstate(invalid="ignore", divide="ignore"):
        for jaw, other in ((0, 1), (1, 0)):
            diff = p[:, other] - p[:, jaw]
            normal = inward[:, jaw]
            dot = normal[:, 0] * diff[:, 0] + normal[:, 1] * diff[:, 1] + normal[:, 2] * diff[:, 2]
            normal_norm = np.sqrt(normal[:, 0] ** 2 + normal[:, 1] ** 2 + normal[:, 2] ** 2)
            diff_norm = np.sqrt(diff[:, 0] ** 2 + diff[:, 1] ** 2 + diff[:, 2] ** 2)
            alpha = np.arccos((np.abs(dot) / normal_norm) / diff_norm)
            alphas[valid, jaw] = np.where(np.isnan(alpha), 0.0, alpha)
    return alphas


def critical_friction(contacts: JawContacts) -> npt.NDArray[np.float64]:
    """Smallest friction coefficient at which each grasp is in two-contact force closure.

    Parameters
    ----------
    contacts : JawContacts
        n grasps.

    Returns
    -------
    (n,) float64
        ``mu* = tan(max(alpha_0, alpha_1))`` (see :func:`friction_cone_angles`); ``inf`` where the
        grasp has no two distinct contacts. The dex-net test passes at ``mu`` iff
        ``max(alpha) <= arctan(mu)``; near a tie use :func:`friction_grid_score`, which compares
        angles exactly as dex-net does.
    """
    alphas = friction_cone_angles(contacts)
    worst = alphas.max(axis=1) if len(contacts) else np.zeros(0)
    return np.where(np.isnan(worst), np.inf, np.tan(np.where(np.isnan(worst), 0.0, worst)))


def friction_grid_score(
    contacts: JawContacts,
    friction_coefficients: Sequence[float] = GRASPNET_FRICTION_COEFFICIENTS,
) -> npt.NDArray[np.float64]:
    """GraspNet's force-closure score: the smallest listed friction coefficient that passes.

    Parameters
    ----------
    contacts : JawContacts
        n grasps.
    friction_coefficients : sequence of float
        Candidate coefficients (any order); default :data:`GRASPNET_FRICTION_COEFFICIENTS`.

    Returns
    -------
    (n,) float64
        The smallest ``mu`` in the list with ``alpha_j <= arctan(mu)`` for both jaws, else −1.0
        (also −1.0 where the grasp has no two distinct contacts). With fixed contacts the test is
        monotone in ``mu``, so this equals graspnetAPI's ``get_grasp_score`` walk from 1.2 down.
    """
    mus = sorted(float(m) for m in friction_coefficients)
    alphas = friction_cone_angles(contacts)
    score = np.full(len(contacts), -1.0)
    if len(contacts) == 0 or not mus:
        return score
    valid = ~np.isnan(alphas[:, 0])
    unset = valid.copy()
    for mu in mus:
        limit = np.arctan(mu)
        passes = unset & ~(alphas[:, 0] > limit) & ~(alphas[:, 1] > limit)
        score[passes] = mu
        unset &= ~passes
    return score
