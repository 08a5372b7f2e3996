"""Typed errors of the toolkit.

Every error raised on bad user input derives from :class:`GraspnetPlanarError`, so a caller can
catch the toolkit's own failures without catching programming errors. The message names what is
wrong (the field, the row, the file, the scene or the view) and, where it helps, how to fix it.
"""

from __future__ import annotations


class GraspnetPlanarError(Exception):
    """Base class of every error the toolkit raises on bad input or bad data."""


class GraspArrayError(GraspnetPlanarError, ValueError):
    """A grasp array has the wrong shape or dtype, or fields of unequal length."""


class NonFiniteError(GraspnetPlanarError, ValueError):
    """An array that must be finite holds NaN or infinity."""


class RotationError(GraspnetPlanarError, ValueError):
    """A rotation matrix is not orthonormal or not right-handed."""


class ConversionError(GraspnetPlanarError, ValueError):
    """A grasp cannot be expressed in the requested representation."""


class CameraError(GraspnetPlanarError, ValueError):
    """Camera intrinsics are malformed or unknown."""


class ConfigError(GraspnetPlanarError, ValueError):
    """A configuration key or value is invalid."""


class SourceDataError(GraspnetPlanarError):
    """A file of a dataset is missing, unreadable or malformed."""


class SubmissionError(GraspnetPlanarError):
    """A prediction submission is malformed."""


class GeometryError(GraspnetPlanarError, ValueError):
    """A mesh, a pose or another piece of scene geometry is malformed."""


class OutputError(GraspnetPlanarError, OSError):
    """An output file cannot be written (a full disk, missing permissions); names the file."""
