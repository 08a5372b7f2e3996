"""Test helpers shared across the suite (importable as ``helpers``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from graspnet_planar import Grasps6D


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3, 3) uniformly random proper rotations (QR of Gaussian matrices, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    flip = np.linalg.det(q) < 0
    q[flip, :, 2] *= -1
    return q


def random_grasps(rng: np.random.Generator, n: int, *, center=(0.0, 0.0, 0.5), spread=0.1) -> Grasps6D:
    return Grasps6D(
        rotation=random_rotations(rng, n),
        translation=np.asarray(center) + rng.uniform(-spread, spread, size=(n, 3)),
        width=rng.uniform(0.01, 0.1, n),
        depth=rng.choice([0.01, 0.02, 0.03, 0.04], n),
        score=rng.uniform(0, 1, n),
        friction_coefficient=rng.choice([0.2, 0.4, 1.2, -1.0, np.nan], n),
        object_id=rng.integers(0, 88, n),
        source_index=np.arange(n),
    )


REPO = Path(__file__).resolve().parents[1]


def oracle_python() -> str:
    """The graspnetAPI oracle interpreter: $GRASPNET_PLANAR_ORACLE (set by `make test`) or .oracle-venv.

    Skips only when neither is there; a variable pointing nowhere is a failure.
    """
    path = os.environ.get("GRASPNET_PLANAR_ORACLE") or str(REPO / ".oracle-venv" / "bin" / "python")
    if not Path(path).exists():
        if os.environ.get("GRASPNET_PLANAR_ORACLE"):
            pytest.fail(f"GRASPNET_PLANAR_ORACLE={path} does not exist")
        pytest.skip("no graspnetAPI oracle venv: run `make oracle` (make test builds it)")
    return path
