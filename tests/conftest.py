"""Shared fixtures."""

from __future__ import annotations

import os
import shutil
import tempfile

import numpy as np
import pytest

# the caches of this test run (parsed SDFs, prepared zoo views): a fresh folder, never the
# user's ~/.cache (removed at the end)
_CACHE_DIR = tempfile.mkdtemp(prefix="graspnet-planar-test-cache-")
os.environ["GRASPNET_PLANAR_CACHE_DIR"] = _CACHE_DIR


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    shutil.rmtree(_CACHE_DIR, ignore_errors=True)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def tiny_tree(tmp_path_factory: pytest.TempPathFactory):
    """A tiny synthetic GraspNet tree (scenes 0 and 1, 4 views, 3 objects), written once per session
    by the real generator."""
    from graspnet_planar.synth.generate import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("graspnet_tiny")
    config = SynthConfig(scenes=(0, 1), views=4, objects_per_scene=3, num_objects=3, label_density="tiny", seed=7)
    generate_dataset(root, config, jobs=2)
    return root
