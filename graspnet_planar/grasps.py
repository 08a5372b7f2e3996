"""Grasp types: :class:`Grasps6D` (GraspNet's 6-DoF parallel-jaw grasps) and :class:`PlanarGrasps`
(DGCAN's 6-D rectangles ``(u, v, d, w, h, θ)``).

Both are immutable batches of named, equal-length fields, safe when empty (every field is then a
``(0, ...)`` array, never ``None``); indexing with an int, a slice, a boolean mask or an index array
returns the same type. No code outside this module and :mod:`graspnet_planar.conversions` needs to
know a column number. Conventions (frames, units, the θ rule) are in ``docs/conventions.md``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import GraspArrayError, NonFiniteError
from graspnet_planar.geometry.rotations import ROTATION_TOLERANCE, check_rotations
from graspnet_planar.gripper import GripperSpec

__all__ = ["ROTATION_TOLERANCE", "Grasps6D", "PlanarGrasps", "canonical_angle", "check_rotations"]


_T = TypeVar("_T", bound="_GraspBatch")

# field spec: (trailing shape, dtype, rule). Rules: "finite", "nonneg" (finite and >= 0), "positive",
# "friction" (finite or NaN; NaN = not evaluated), "index" (integer).
_FieldSpec = tuple[tuple[int, ...], type, str]

#: Default of an optional field: construction fills it with its ``_DEFAULTS`` value, so after
#: ``__post_init__`` every field is an array (typed as one; ``Any`` only so the default type-checks).
_FILLED: Any = None


def canonical_angle(theta: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Map closing-axis angles to the canonical range ``[-π/2, π/2)`` (a jaw is symmetric under +π).

    Parameters
    ----------
    theta : (n,) float
        Angles, radians.

    Returns
    -------
    (n,) float64
        ``θ`` shifted by a multiple of π into ``[-π/2, π/2)``.
    """
    t = np.asarray(theta, dtype=np.float64)
    out = np.mod(t + np.pi / 2.0, np.pi) - np.pi / 2.0
    # np.mod can return exactly π for tiny negative inputs, i.e. out == π/2; fold it back.
    return np.where(out >= np.pi / 2.0, out - np.pi, out)


@dataclass(frozen=True, eq=False)
class _GraspBatch:
    """Shared mechanics of the grasp batches: validation, immutability, indexing, concatenation."""

    _FIELDS: ClassVar[dict[str, _FieldSpec]] = {}
    _DEFAULTS: ClassVar[dict[str, Any]] = {}

    def __post_init__(self) -> None:
        n: int | None = None
        for name, (trailing, dtype, rule) in self._FIELDS.items():
            raw = getattr(self, name)
            if raw is None:
                continue
            arr: npt.NDArray[Any] = np.array(raw, dtype=dtype, copy=True)
            if arr.ndim == len(trailing) and trailing == () and arr.ndim == 0:
                arr = arr.reshape(1)
            if arr.ndim != 1 + len(trailing) or arr.shape[1:] != trailing:
                if arr.size == 0:
                    arr = arr.reshape((0, *trailing))
                else:
                    raise GraspArrayError(
                        f"{type(self).__name__}.{name} must have shape (n{''.join(f', {s}' for s in trailing)}), "
                        f"got {np.shape(raw)}"
                    )
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n:
                raise GraspArrayError(
                    f"{type(self).__name__} fields differ in length: {name} has {arr.shape[0]} rows, expected {n}"
                )
            self._check_values(name, arr, rule)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if n is None:
            raise GraspArrayError(f"{type(self).__name__} needs at least its required fields")
        for name, (trailing, dtype, _rule) in self._FIELDS.items():
            if getattr(self, name) is None:
                arr = np.full((n, *trailing), self._default(name), dtype=dtype)
                arr.setflags(write=False)
                object.__setattr__(self, name, arr)

    def _default(self, name: str) -> Any:
        if name not in self._DEFAULTS:
            raise GraspArrayError(f"{type(self).__name__}.{name} is required")
        return self._DEFAULTS[name]

    def _check_values(self, name: str, arr: npt.NDArray[Any], rule: str) -> None:
        cls = type(self).__name__
        if rule == "index":
            return
        if rule == "friction":
            bad = np.isinf(arr)
        else:
            bad = ~np.isfinite(arr)
        if bad.any():
            rows = np.unique(np.nonzero(bad)[0])
            raise NonFiniteError(
                f"{cls}.{name} holds non-finite values in {rows.size} rows (first: {rows[:10].tolist()})"
            )
        if rule in ("nonneg", "positive"):
            low = arr <= 0 if rule == "positive" else arr < 0
            if low.any():
                rows = np.flatnonzero(low)
                word = "positive" if rule == "positive" else "non-negative"
                raise GraspArrayError(
                    f"{cls}.{name} must be {word}; {rows.size} rows are not (first: {rows[:10].tolist()}, "
                    f"value {arr[rows[0]]!r})"
                )

    # ------------------------------------------------------------------ container protocol
    def __len__(self) -> int:
        first = next(iter(self._FIELDS))
        return int(getattr(self, first).shape[0])

    def __getitem__(self: _T, index: int | slice | npt.ArrayLike) -> _T:
        if isinstance(index, (int, np.integer)):
            i = int(index)
            if not -len(self) <= i < len(self):
                raise IndexError(f"index {i} out of range for {type(self).__name__} of length {len(self)}")
            index = slice(i % len(self), i % len(self) + 1) if len(self) else slice(0, 0)
        elif not isinstance(index, slice):
            index = np.asarray(index)
            if index.dtype == bool and index.shape != (len(self),):
                raise IndexError(f"boolean mask of shape {index.shape} for {type(self).__name__} of length {len(self)}")
        return type(self)._from_valid({name: getattr(self, name)[index] for name in self._FIELDS})

    def __iter__(self):  # type: ignore[no-untyped-def]
        raise TypeError(f"iterate over {type(self).__name__} fields, not grasps (index with a mask or slice)")

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(
            np.array_equal(
                getattr(self, k), getattr(other, k), equal_nan=np.issubdtype(getattr(self, k).dtype, np.floating)
            )
            for k in self._FIELDS
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n={len(self)})"

    @classmethod
    def _from_valid(cls: type[_T], fields: dict[str, npt.NDArray[Any]]) -> _T:
        """Build without re-validating values (for slices and concatenations of valid batches)."""
        obj = object.__new__(cls)
        for name, arr in fields.items():
            if arr.flags.writeable:
                arr = arr.copy()
                arr.setflags(write=False)
            object.__setattr__(obj, name, arr)
        return obj

    @classmethod
    def concatenate(cls: type[_T], batches: Sequence[_T]) -> _T:
        """Join batches of this type, in order. An empty sequence gives an empty batch."""
        if not batches:
            return cls.empty()
        for b in batches:
            if type(b) is not cls:
                raise GraspArrayError(f"cannot concatenate {type(b).__name__} into {cls.__name__}")
        return cls._from_valid({k: np.concatenate([getattr(b, k) for b in batches]) for k in cls._FIELDS})

    @classmethod
    def empty(cls: type[_T]) -> _T:
        """A batch with no grasps."""
        return cls._from_valid({k: np.zeros((0, *t), dtype=d) for k, (t, d, _) in cls._FIELDS.items()})

    def replace(self: _T, **changes: Any) -> _T:
        """A copy with some fields replaced (validated like a new batch)."""
        unknown = set(changes) - set(self._FIELDS)
        if unknown:
            raise GraspArrayError(
                f"{type(self).__name__} has no field(s) {sorted(unknown)}; fields: {list(self._FIELDS)}"
            )
        values = {k: getattr(self, k) for k in self._FIELDS}
        values.update(changes)
        return type(self)(**values)

    def fields(self) -> dict[str, npt.NDArray[Any]]:
        """The fields as a dict of read-only arrays."""
        return {k: getattr(self, k) for k in self._FIELDS}


@dataclass(frozen=True, eq=False, repr=False)
class Grasps6D(_GraspBatch):
    """A batch of 6-DoF parallel-jaw grasps in the GraspNet convention.

    Rotation columns are the gripper axes in the batch's frame (usually the camera frame):
    x = approach (from the gripper into the object), y = closing axis, z = x × y. The grasp point
    is ``translation``; the fingertips lie on ``translation + depth · approach``.

    Attributes
    ----------
    rotation : (n, 3, 3) float64
        Proper orthonormal matrices (checked to :data:`ROTATION_TOLERANCE`).
    translation : (n, 3) float64
        Grasp points, metres.
    width : (n,) float64
        Jaw opening, metres, ≥ 0.
    depth : (n,) float64
        Fingertip offset past the grasp point along the approach axis, metres, ≥ 0.
    height : (n,) float64
        Finger height, metres (defaults to ``GripperSpec().finger_height``).
    score : (n,) float64
        Ranking score, higher is better (labels: :func:`~graspnet_planar.scoring.contacts.label_score`). Defaults to 0.
    friction_coefficient : (n,) float64
        Smallest friction coefficient μ with force closure; −1 = fails; NaN = not evaluated (default).
    object_id : (n,) int64
        Object the grasp belongs to; −1 = unknown (default).
    source_index : (n,) int64
        Index of the grasp this one was derived from (a label slot, a submission row); −1 = none.
    """

    rotation: npt.NDArray[np.float64]
    translation: npt.NDArray[np.float64]
    width: npt.NDArray[np.float64]
    depth: npt.NDArray[np.float64]
    height: npt.NDArray[np.float64] = _FILLED
    score: npt.NDArray[np.float64] = _FILLED
    friction_coefficient: npt.NDArray[np.float64] = _FILLED
    object_id: npt.NDArray[np.int64] = _FILLED
    source_index: npt.NDArray[np.int64] = _FILLED
    rotation_tolerance: float = field(default=ROTATION_TOLERANCE, repr=False)

    if TYPE_CHECKING:  # the constructor takes anything array-like; the fields are always arrays

        def __init__(
            self,
            rotation: npt.ArrayLike,
            translation: npt.ArrayLike,
            width: npt.ArrayLike,
            depth: npt.ArrayLike,
            height: npt.ArrayLike | None = None,
            score: npt.ArrayLike | None = None,
            friction_coefficient: npt.ArrayLike | None = None,
            object_id: npt.ArrayLike | None = None,
            source_index: npt.ArrayLike | None = None,
            rotation_tolerance: float = ROTATION_TOLERANCE,
        ) -> None: ...

    _FIELDS: ClassVar[dict[str, _FieldSpec]] = {
        "rotation": ((3, 3), np.float64, "finite"),
        "translation": ((3,), np.float64, "finite"),
        "width": ((), np.float64, "nonneg"),
        "depth": ((), np.float64, "nonneg"),
        "height": ((), np.float64, "nonneg"),
        "score": ((), np.float64, "finite"),
        "friction_coefficient": ((), np.float64, "friction"),
        "object_id": ((), np.int64, "index"),
        "source_index": ((), np.int64, "index"),
    }

    def __post_init__(self) -> None:
        super().__post_init__()
        check_rotations(self.rotation, self.rotation_tolerance)

    _DEFAULTS: ClassVar[dict[str, Any]] = {
        "height": GripperSpec().finger_height,
        "score": 0.0,
        "friction_coefficient": np.nan,
        "object_id": -1,
        "source_index": -1,
    }

    @classmethod
    def _from_valid(cls, fields: dict[str, npt.NDArray[Any]]) -> Grasps6D:
        obj = super()._from_valid(fields)
        object.__setattr__(obj, "rotation_tolerance", ROTATION_TOLERANCE)
        return obj

    def replace(self, **changes: Any) -> Grasps6D:
        """A copy with some fields replaced (validated like a new batch)."""
        return super().replace(**changes)

    @property
    def approach_axis(self) -> npt.NDArray[np.float64]:
        """(n, 3) unit approach axes (rotation column 0)."""
        return self.rotation[:, :, 0]

    @property
    def closing_axis(self) -> npt.NDArray[np.float64]:
        """(n, 3) unit closing axes (rotation column 1)."""
        return self.rotation[:, :, 1]

    @property
    def fingertip_center(self) -> npt.NDArray[np.float64]:
        """(n, 3) midpoints of the fingertip line, ``translation + depth · approach``, metres."""
        return self.translation + self.depth[:, None] * self.approach_axis

    def transformed(self, transform: npt.ArrayLike) -> Grasps6D:
        """The same grasps expressed in another frame.

        Parameters
        ----------
        transform : (4, 4) float
            Rigid transform from this batch's frame to the new frame.
        """
        t = np.asarray(transform, dtype=np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise GraspArrayError(f"transform must be a finite 4x4 matrix, got shape {t.shape}")
        check_rotations(t[None, :3, :3])
        rot = np.einsum("ij,njk->nik", t[:3, :3], self.rotation)
        trans = self.translation @ t[:3, :3].T + t[:3, 3]
        out = self.fields()
        out.update(rotation=rot, translation=trans)
        return Grasps6D._from_valid(out)


@dataclass(frozen=True, eq=False, repr=False)
class PlanarGrasps(_GraspBatch):
    """A batch of planar top-down grasps as DGCAN's 6-D rectangles ``(u, v, d, w, h, θ)``.

    The approach is the camera's +z axis. ``(u, v)`` is the projection of the fingertip centre,
    ``d`` its camera-frame depth; ``w`` and ``h`` are the jaw opening and the finger size in pixels
    at depth ``d`` (``w = width · fx / d``); ``θ`` is the angle of the closing axis from +u toward +v,
    stored in the canonical range ``[-π/2, π/2)`` (inputs are folded into it).

    Attributes
    ----------
    u, v : (n,) float64
        Pixel coordinates of the fingertip centre.
    d : (n,) float64
        Fingertip depth in the camera frame, metres, > 0.
    w, h : (n,) float64
        Jaw opening and finger size, pixels, ≥ 0.
    theta : (n,) float64
        Closing-axis angle, radians, in ``[-π/2, π/2)``.
    score, friction_coefficient, object_id, source_index
        As in :class:`Grasps6D`.
    """

    u: npt.NDArray[np.float64]
    v: npt.NDArray[np.float64]
    d: npt.NDArray[np.float64]
    w: npt.NDArray[np.float64]
    h: npt.NDArray[np.float64]
    theta: npt.NDArray[np.float64]
    score: npt.NDArray[np.float64] = _FILLED
    friction_coefficient: npt.NDArray[np.float64] = _FILLED
    object_id: npt.NDArray[np.int64] = _FILLED
    source_index: npt.NDArray[np.int64] = _FILLED

    if TYPE_CHECKING:  # the constructor takes anything array-like; the fields are always arrays

        def __init__(
            self,
            u: npt.ArrayLike,
            v: npt.ArrayLike,
            d: npt.ArrayLike,
            w: npt.ArrayLike,
            h: npt.ArrayLike,
            theta: npt.ArrayLike,
            score: npt.ArrayLike | None = None,
            friction_coefficient: npt.ArrayLike | None = None,
            object_id: npt.ArrayLike | None = None,
            source_index: npt.ArrayLike | None = None,
        ) -> None: ...

    _FIELDS: ClassVar[dict[str, _FieldSpec]] = {
        "u": ((), np.float64, "finite"),
        "v": ((), np.float64, "finite"),
        "d": ((), np.float64, "positive"),
        "w": ((), np.float64, "nonneg"),
        "h": ((), np.float64, "nonneg"),
        "theta": ((), np.float64, "finite"),
        "score": ((), np.float64, "finite"),
        "friction_coefficient": ((), np.float64, "friction"),
        "object_id": ((), np.int64, "index"),
        "source_index": ((), np.int64, "index"),
    }

    def __post_init__(self) -> None:
        super().__post_init__()
        theta = canonical_angle(self.theta)
        theta.setflags(write=False)
        object.__setattr__(self, "theta", theta)

    _DEFAULTS: ClassVar[dict[str, Any]] = {
        "score": 0.0,
        "friction_coefficient": np.nan,
        "object_id": -1,
        "source_index": -1,
    }

    def replace(self, **changes: Any) -> PlanarGrasps:
        """A copy with some fields replaced (validated like a new batch)."""
        return super().replace(**changes)

    @property
    def center(self) -> npt.NDArray[np.float64]:
        """(n, 2) pixel centres ``(u, v)``."""
        return np.stack([self.u, self.v], axis=1)

    def corners(self) -> npt.NDArray[np.float64]:
        """(n, 4, 2) rectangle corners in pixels, for drawing.

        With ``a = (w/2)(cos θ, sin θ)`` along the closing axis and ``n = (h/2)(−sin θ, cos θ)``
        across it, the corners are ``c − a − n, c + a − n, c + a + n, c − a + n``; the jaws are the
        sides 1–2 and 3–0.
        """
        axis = np.stack([np.cos(self.theta), np.sin(self.theta)], axis=1) * (self.w[:, None] / 2.0)
        normal = np.stack([-np.sin(self.theta), np.cos(self.theta)], axis=1) * (self.h[:, None] / 2.0)
        c = self.center
        return np.stack([c - axis - normal, c + axis - normal, c + axis + normal, c - axis + normal], axis=1)


del dataclasses
