"""Fixtures of the model-zoo tests: shards built once per session from the tiny synthetic tree."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

#: Cameras of the ``tiny_shards`` build (both GraspNet cameras, scenes 0 and 1).
TINY_CAMERAS = ("realsense", "kinect")
TINY_SCENES = (0, 1)


@pytest.fixture(scope="session")
def tiny_shards(tiny_tree, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A shard folder built by the real label pipeline from ``tiny_tree``: scenes 0 and 1, both cameras,
    1280×720 views (those under the 15° tilt rule), ``manifest.json`` last. Read-only for tests."""
    from graspnet_planar.build import plan_shards, run_build
    from graspnet_planar.config import load_config

    out = tmp_path_factory.mktemp("zoo_shards")
    config = load_config()
    plans = [p for camera in TINY_CAMERAS for p in plan_shards(tiny_tree, camera, list(TINY_SCENES), config)]
    with ProcessPoolExecutor(2) as pool:
        result = run_build(tiny_tree, out, plans, config, pool)
    assert not result.failed, result.failed
    return out


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Every zoo test runs torch on one intra-op thread: on the shared 2-core test machine, small CPU
    convolutions ran 5-30x slower with two threads competing with the other processes (a GG-CNN2
    step on 80x48: 28 ms with one thread, 270 ms with two, under load 7)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
