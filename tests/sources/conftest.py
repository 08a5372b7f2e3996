"""A tiny synthetic GraspNet tree, written once per test session by the real generator."""

from __future__ import annotations

from pathlib import Path

import pytest

from graspnet_planar.synth.generate import SynthConfig, generate_dataset

TINY = SynthConfig(scenes=(0,), views=2, objects_per_scene=3, num_objects=3, label_density="tiny", seed=7)


@pytest.fixture(scope="session")
def tiny_tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("graspnet_tiny")
    generate_dataset(root, TINY, jobs=2)
    return root
