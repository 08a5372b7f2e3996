"""Small array helpers shared by the packages (numpy only)."""

from __future__ import annotations

from typing import Any, TypeVar

import numpy.typing as npt

__all__ = ["readonly"]

_A = TypeVar("_A", bound=npt.NDArray[Any])


def readonly(array: _A) -> _A:
    """The same array, marked read-only (no copy): how the immutable batch types hand out fields."""
    array.setflags(write=False)
    return array




