"""Shared fixtures."""

from __future__ import annotations

import numpy as np
import pytest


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
