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


def open3d_tensor(array: npt.NDArray[Any]) -> Any:
    """``open3d.core.Tensor(array)``: open3d's type stubs miss the ndarray constructor it has at run time,
    so the one call that type-checks as ``Any`` lives here (open3d is imported on first use)."""
    import open3d as o3d

    return o3d.core.Tensor(array)  # type: ignore[call-overload]
