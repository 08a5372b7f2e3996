"""The benchmark TOML: a full file loads into the dataclasses; every kind of mistake names its key."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import pytest

from benchmark import __version__
from benchmark.server.config import PhaseConfig, ServerConfig, derived_evaluator_version
from graspnet_planar.errors import ConfigError
from graspnet_planar.sources.graspnet import SPLITS

FULL = """
schema = 1
[benchmark]
name = "graspnet-planar-demo"
title = "GraspNet-Planar demo challenge"
ground_truth = "data/graspnet"
[server]
database = "sqlite:///server-data/bench.db"
artefacts = "server-data/artefacts"
upload_limit_mb = 64
evaluator_version = ""
[queue]
heartbeat_s = 5
job_timeout_s = 60
max_attempts = 4
[[phase]]
name = "test"
title = "Test (seen / similar / novel)"
start = 2026-12-01T00:00:00Z
end = 2027-03-01T00:00:00+01:00
split = "test"
cameras = ["realsense", "kinect"]
protocol = "graspnet-planar-v1"
visibility = "blind"
max_per_day = 5
max_total = 100
row_cap = 2000
[[phase]]
name = "dev"
start = "2026-11-01T00:00:00Z"
end = 2026-12-01T00:00:00Z
scenes = [101, 100]
cameras = ["kinect"]
protocol = "graspnet-1billion-v1"
"""

HEAD = """schema = 1
[benchmark]
name = "b"
ground_truth = "gt"
"""
PHASE = """
[[phase]]
name = "p"
start = 2026-01-01T00:00:00Z
end = 2026-02-01T00:00:00Z
scenes = [0]
protocol = "graspnet-1billion-v1"
"""


def load(tmp_path: Path, text: str) -> ServerConfig:
    path = tmp_path / "benchmark.toml"
    path.write_text(text)
    return ServerConfig.load(path)


def test_full_file(tmp_path):
    cfg = load(tmp_path, FULL)
    assert cfg.name == "graspnet-planar-demo" and cfg.title.startswith("GraspNet-Planar")
    assert cfg.ground_truth == tmp_path / "data/graspnet"  # relative to the TOML file
    assert cfg.database == f"sqlite:///{tmp_path / 'server-data/bench.db'}"
    assert cfg.artefacts == tmp_path / "server-data/artefacts"
    assert cfg.upload_limit_bytes == 64 * 2**20 and cfg.is_sqlite
    assert (cfg.queue.heartbeat_s, cfg.queue.job_timeout_s, cfg.queue.max_attempts) == (5.0, 60.0, 4)
    test, dev = cfg.phases
    assert isinstance(test, PhaseConfig) and cfg.phase("dev") is dev
    assert test.scenes == tuple(SPLITS["test"]) and test.split == "test" and test.blind
    assert test.end == dt.datetime(2027, 2, 28, 23, 0, tzinfo=dt.UTC) and test.end.tzinfo is dt.UTC
    assert test.row_cap == 2000 and test.protocol_object.max_view_tilt_deg == 15.0
    assert dev.scenes == (100, 101) and dev.split == "custom" and dev.cameras == ("kinect",)
    assert dev.title == "dev" and dev.visibility == "public" and not dev.blind
    assert dev.start == dt.datetime(2026, 11, 1, tzinfo=dt.UTC)  # a string date-time works too
    assert dev.is_open(dt.datetime(2026, 11, 30, 23, 59, tzinfo=dt.UTC))
    assert not dev.is_open(dt.datetime(2026, 12, 1, tzinfo=dt.UTC))  # the end is exclusive
    # empty evaluator_version: derived from the package version, the protocols and each phase's scenes
    assert cfg.evaluator_version == derived_evaluator_version([p.protocol for p in cfg.phases],
                                                              [p.scenes for p in cfg.phases])  # fmt: skip
    assert cfg.evaluator_version.startswith(f"{__version__}+graspnet-1billion-v1+graspnet-planar-v1+scenes.")
    with pytest.raises(ConfigError, match="unknown phase 'nope'; phases: test, dev"):
        cfg.phase("nope")


def test_defaults_and_explicit_version(tmp_path):
    cfg = load(
        tmp_path, HEAD + '[server]\nevaluator_version = "v7"\ndatabase = "postgresql+psycopg://u@h/db"\n' + PHASE
    )
    assert cfg.evaluator_version == "v7" and cfg.database == "postgresql+psycopg://u@h/db" and not cfg.is_sqlite
    assert cfg.upload_limit_mb == 512 and cfg.artefacts == tmp_path / "server-data/artefacts"
    assert cfg.queue.max_attempts == 3 and cfg.phases[0].cameras == ("realsense", "kinect")
    assert (cfg.phases[0].max_per_day, cfg.phases[0].max_total, cfg.phases[0].row_cap) == (5, 100, 10_000)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (HEAD.replace("schema = 1\n", "") + PHASE, r"schema: required"),
        (HEAD.replace("schema = 1", "schema = 2") + PHASE, r"schema: this toolkit reads schema 1, got 2"),
        (HEAD + "[servr]\n" + PHASE, r"unknown key 'servr'; did you mean 'server'\?"),
        (HEAD + "[server]\ndatabse = 'x'\n" + PHASE, r"unknown key 'server.databse'; did you mean 'database'\?"),
        (HEAD + "[queue]\nheartbeats = 3\n" + PHASE, r"'queue.heartbeats'; did you mean 'heartbeat_s'\?"),
        (HEAD + PHASE + "max_per_dy = 3\n", r"'phase\[0\].max_per_dy'; did you mean 'max_per_day'\?"),
        (HEAD.replace('name = "b"', 'name = "Bad Name"') + PHASE, r"benchmark.name: 'Bad Name' is not a slug"),
        (HEAD.replace('ground_truth = "gt"\n', "") + PHASE, r"benchmark.ground_truth: required"),
        (HEAD, r"phase: at least one \[\[phase\]\] table is required"),
        (HEAD + PHASE + PHASE, r"phase names must be unique: p repeated"),
        (HEAD + PHASE.replace("Z\nend", "\nend"), r"start: 2026-01-01T00:00:00 has no time zone; append Z"),
        (HEAD + PHASE.replace("2026-02-01", "2025-02-01"), r"end: .* is not after start"),
        (HEAD + PHASE.replace("scenes = [0]", "scenes = [0]\nsplit = 'test'"), r"exactly one of split .* or scenes"),
        (HEAD + PHASE.replace("scenes = [0]", ""), r"exactly one of split"),
        (HEAD + PHASE.replace("scenes = [0]", "split = 'test_sen'"), r"unknown split 'test_sen'.*'test_seen'\?"),
        (HEAD + PHASE.replace("scenes = [0]", "scenes = [0, 0]"), r"scenes: lists a scene twice"),
        (HEAD + PHASE.replace("scenes = [0]", "scenes = ['a']"), r"scenes: expected a non-empty list"),
        (HEAD + PHASE + "cameras = ['zed']\n", r"cameras: expected a non-empty list of realsense / kinect"),
        (HEAD + PHASE.replace("graspnet-1billion-v1", "graspnet-v0"), r"protocol: unknown protocol 'graspnet-v0'"),
        (HEAD + PHASE + "visibility = 'secret'\n", r"visibility: expected one of public, blind"),
        (HEAD + PHASE + "row_cap = 20000\n", r"row_cap: must be in \[1, 10000\], got 20000"),
        (HEAD + PHASE + "max_total = -1\n", r"max_total: must be >= 0"),
        (HEAD + PHASE + "max_total = 1.5\n", r"max_total: expected an integer"),
        (HEAD + PHASE.replace('name = "p"', 'name = "P 1"'), r"phase\[0\].name: 'P 1' is not a slug"),
        (HEAD + "[queue]\nheartbeat_s = 10\njob_timeout_s = 15\n" + PHASE, r"job_timeout_s: 15 s is under two"),
        (HEAD + "[queue]\nheartbeat_s = -1\n" + PHASE, r"queue.heartbeat_s: must be positive"),
        (HEAD + "[server]\ndatabase = 'mysql://x'\n" + PHASE, r"server.database: expected a sqlite:/// or postgresql"),
        (HEAD + "[server]\nupload_limit_mb = 0\n" + PHASE, r"upload_limit_mb: must be >= 1"),
        ("schema = 1\nbenchmark = 3\n" + PHASE, r"benchmark: expected a table"),
        ("schema = [", r"invalid TOML"),
    ],
)
def test_mistakes_name_the_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message) as info:
        load(tmp_path, text)
    assert str(tmp_path / "benchmark.toml") in str(info.value)  # the file is named


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="benchmark config not found"):
        ServerConfig.load(tmp_path / "nope.toml")


def test_absolute_paths_kept(tmp_path):
    cfg = load(tmp_path, HEAD.replace('"gt"', f'"{tmp_path}/elsewhere"') + '[server]\nartefacts = "/srv/a"\n' + PHASE)
    assert cfg.ground_truth == tmp_path / "elsewhere" and cfg.artefacts == Path("/srv/a")
