"""Typed errors of the benchmark server, each with the HTTP status the web app answers with.

Every one derives from :class:`~graspnet_planar.errors.GraspnetPlanarError`, so the CLI prints
them as one-line messages, and from :class:`ServiceError`, so the web app maps them to
``status`` without knowing each kind.
"""

from __future__ import annotations

import datetime
from typing import Any

from graspnet_planar.errors import GraspnetPlanarError

__all__ = [
    "Conflict",
    "Forbidden",
    "Invalid",
    "NotFound",
    "PhaseClosed",
    "QuotaExceeded",
    "ServiceError",
    "TooLarge",
    "Unauthorized",
]


class ServiceError(GraspnetPlanarError):
    """A request the server refuses; ``status`` is the HTTP status code to answer with."""

    status: int = 400


class Unauthorized(ServiceError):
    """No token, an unknown token, or a revoked one (401)."""

    status = 401


class Forbidden(ServiceError):
    """The caller is known but may not do this (403)."""

    status = 403


class NotFound(ServiceError):
    """No such thing, or the caller may not know it exists (404)."""

    status = 404


class Conflict(ServiceError):
    """The request does not fit the current state (409): cancel a finished submission, a duplicate name."""

    status = 409


class PhaseClosed(Conflict):
    """The phase does not accept submissions now (409): before its start, after its end, or frozen."""


class TooLarge(ServiceError):
    """An upload over the size cap (413); ``limit_bytes`` is the cap."""

    status = 413

    def __init__(self, message: str, *, limit_bytes: int) -> None:
        super().__init__(message)
        self.limit_bytes = limit_bytes


class Invalid(ServiceError):
    """A submission that does not validate (422); ``problems`` lists every problem.

    ``problems`` are dicts ``{"file": str, "row": int | None, "message": str}`` (JSON-able).
    """

    status = 422

    def __init__(self, message: str, problems: list[dict[str, Any]]) -> None:
        super().__init__(message)
        self.problems = problems


class QuotaExceeded(ServiceError):
    """The team used its submissions of the day or of the phase (429).

    ``reset_at`` is when one becomes available again (the next UTC midnight), or None when the
    phase total is used up; ``remaining`` is what :func:`~benchmark.server.services.quota_status`
    returned at the check.
    """

    status = 429

    def __init__(self, message: str, *, reset_at: datetime.datetime | None, remaining: dict[str, Any]) -> None:
        super().__init__(message)
        self.reset_at = reset_at
        self.remaining = remaining
