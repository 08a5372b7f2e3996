"""The parsed-array cache (graspnet_planar.cache) and the cached SDF reader: round trips equal the
text parse exactly; a changed source is re-parsed; a corrupt entry is rebuilt with a warning; the
cache folder is the one the user names."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np
import pytest

from graspnet_planar.cache import CACHE_ENV_VAR, RACY_SECONDS, ArrayCache, default_cache_dir
from graspnet_planar.errors import SourceDataError
from graspnet_planar.scoring.sdf import SDF_CACHE_KIND, SignedDistanceField


def _age(path: Path, seconds: float = 10 * RACY_SECONDS) -> None:
    """Set a file's mtime into the past (an indexed file is one not modified just now)."""
    t = time.time() - seconds
    os.utime(path, (t, t))


class CountingParser:
    """A real parser (float64 of the bytes' text) that counts its calls."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, data: bytes) -> dict[str, np.ndarray]:
        self.calls += 1
        return {"values": np.array([float(t) for t in data.split()])}


@pytest.fixture
def sdf_file(tmp_path, rng):
    values = rng.normal(scale=0.01, size=(6, 7, 8))
    values[0, 0, 0] = 1e-300
    values[2, 2, 2] = 0.0
    sdf = SignedDistanceField(values, [0.1 / 3, -2.0 / 7, 1e-9], 0.0011)
    path = tmp_path / "tree" / "textured.sdf"
    path.parent.mkdir()
    sdf.write(path)
    _age(path)
    return path, sdf


def _entries(cache: ArrayCache, kind: str) -> list[Path]:
    return sorted((cache.folder / kind).glob("*.npz"))


def test_cached_sdf_equals_the_text_parse_exactly(tmp_path, sdf_file):
    path, sdf = sdf_file
    cache = ArrayCache(tmp_path / "cache")
    first = SignedDistanceField.read(path, cache=cache)  # parses, writes the entry
    assert len(_entries(cache, SDF_CACHE_KIND)) == 1
    second = SignedDistanceField.read(path, cache=cache)  # from the entry
    text = SignedDistanceField.read(path)
    for got in (first, second):
        np.testing.assert_array_equal(got.values, text.values)
        np.testing.assert_array_equal(got.values, sdf.values)
        assert got.values.dtype == np.float64 and got.values.flags.c_contiguous
        np.testing.assert_array_equal(got.origin, text.origin)
        assert got.resolution == text.resolution
        assert not got.values.flags.writeable


def test_second_load_does_not_parse_and_does_not_read_the_source(tmp_path, sdf_file, monkeypatch):
    path, _ = sdf_file
    cache, parse = ArrayCache(tmp_path / "cache"), CountingParser()
    cache.load(path, "t-v1", parse)
    assert parse.calls == 1
    reads = []
    original = Path.read_bytes
    monkeypatch.setattr(Path, "read_bytes", lambda self: reads.append(self) or original(self))
    again = cache.load(path, "t-v1", parse)
    assert parse.calls == 1 and reads == []  # size and mtime matched: the index's digest, no hashing
    np.testing.assert_array_equal(again["values"], parse(path.read_bytes())["values"])


def test_a_changed_source_is_parsed_again(tmp_path, sdf_file):
    path, sdf = sdf_file
    cache = ArrayCache(tmp_path / "cache")
    SignedDistanceField.read(path, cache=cache)
    changed = SignedDistanceField(sdf.values * 2.0, sdf.origin, sdf.resolution)
    changed.write(path)
    _age(path, 5 * RACY_SECONDS)  # another mtime (and here the same size is possible too)
    got = SignedDistanceField.read(path, cache=cache)
    np.testing.assert_array_equal(got.values, changed.values)
    assert len(_entries(cache, SDF_CACHE_KIND)) == 2


def test_same_size_rewrite_with_restored_mtime_is_caught_by_the_racy_rule(tmp_path):
    """A file indexed within RACY_SECONDS of its modification is hashed again next time."""
    path = tmp_path / "v.txt"
    path.write_text("1 2 3")
    cache, parse = ArrayCache(tmp_path / "cache"), CountingParser()
    assert cache.load(path, "t-v1", parse)["values"].tolist() == [1, 2, 3]
    stat = path.stat()
    path.write_text("4 5 6")  # same size
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # and the same mtime
    assert cache.load(path, "t-v1", parse)["values"].tolist() == [4, 5, 6]


def test_touched_but_unchanged_source_is_rehashed_not_reparsed(tmp_path, sdf_file):
    path, _ = sdf_file
    cache, parse = ArrayCache(tmp_path / "cache"), CountingParser()
    cache.load(path, "t-v1", parse)
    _age(path, 3 * RACY_SECONDS)
    cache.load(path, "t-v1", parse)
    assert parse.calls == 1


def test_a_copied_tree_reuses_the_entry(tmp_path, sdf_file):
    path, _ = sdf_file
    cache, parse = ArrayCache(tmp_path / "cache"), CountingParser()
    cache.load(path, "t-v1", parse)
    copy = tmp_path / "copy.sdf"
    copy.write_bytes(path.read_bytes())
    cache.load(copy, "t-v1", parse)
    assert parse.calls == 1


@pytest.mark.parametrize("damage", ["flip", "truncate", "garbage", "empty"])
def test_a_corrupt_entry_is_rebuilt_with_a_warning(tmp_path, sdf_file, caplog, damage):
    path, sdf = sdf_file
    cache = ArrayCache(tmp_path / "cache")
    SignedDistanceField.read(path, cache=cache)
    (entry,) = _entries(cache, SDF_CACHE_KIND)
    data = bytearray(entry.read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 0x40  # inside the values array: only the zip CRC can tell
    elif damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "garbage":
        data = bytearray(b"not a zip file at all" * 10)
    else:
        data = bytearray()
    entry.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="graspnet_planar.cache"):
        got = SignedDistanceField.read(path, cache=cache)
    np.testing.assert_array_equal(got.values, sdf.values)
    assert any("unreadable" in r.getMessage() and str(entry) in r.getMessage() for r in caplog.records)
    # rebuilt: the next read is clean
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="graspnet_planar.cache"):
        again = SignedDistanceField.read(path, cache=cache)
    np.testing.assert_array_equal(again.values, sdf.values)
    assert caplog.records == []


def test_an_entry_of_another_source_is_refused(tmp_path, sdf_file, caplog):
    """An entry renamed to another digest (a bad copy) is not trusted."""
    path, sdf = sdf_file
    cache = ArrayCache(tmp_path / "cache")
    SignedDistanceField.read(path, cache=cache)
    other = tmp_path / "other.sdf"
    SignedDistanceField(sdf.values + 0.001, sdf.origin, sdf.resolution).write(other)
    _age(other)
    import hashlib

    (entry,) = _entries(cache, SDF_CACHE_KIND)
    entry.rename(cache.entry_path(SDF_CACHE_KIND, hashlib.sha256(other.read_bytes()).hexdigest()))
    with caplog.at_level(logging.WARNING, logger="graspnet_planar.cache"):
        got = SignedDistanceField.read(other, cache=cache)
    np.testing.assert_array_equal(got.values, sdf.values + 0.001)
    assert any("another source digest" in r.getMessage() for r in caplog.records)


def test_an_unwritable_cache_folder_only_warns(tmp_path, sdf_file, caplog):
    path, sdf = sdf_file
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with caplog.at_level(logging.WARNING, logger="graspnet_planar.cache"):
        got = SignedDistanceField.read(path, cache=ArrayCache(blocker / "cache"))
    np.testing.assert_array_equal(got.values, sdf.values)
    assert any("cannot write the cache file" in r.getMessage() for r in caplog.records)


def test_bad_source_errors_are_unchanged_with_a_cache(tmp_path):
    cache = ArrayCache(tmp_path / "cache")
    with pytest.raises(SourceDataError, match="not found"):
        SignedDistanceField.read(tmp_path / "nope.sdf", cache=cache)
    bad = tmp_path / "bad.sdf"
    bad.write_text("2 2 2\n0 0 0\n0.01\n" + "0\n" * 7)
    with pytest.raises(SourceDataError, match="wrong value count") as info:
        SignedDistanceField.read(bad, cache=cache)
    assert str(bad) in str(info.value)
    assert _entries(cache, SDF_CACHE_KIND) == []


def test_default_cache_dir_honours_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path / "mine"))
    assert default_cache_dir() == tmp_path / "mine"
    for off in ("off", "", "none", "0"):
        monkeypatch.setenv(CACHE_ENV_VAR, off)
        assert default_cache_dir() is None
    monkeypatch.delenv(CACHE_ENV_VAR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    if os.name == "posix" and os.uname().sysname == "Linux":
        assert default_cache_dir() == tmp_path / "xdg" / "graspnet-planar"


def test_the_dataset_reads_sdfs_through_the_cache_it_is_given(tiny_tree, tmp_path, monkeypatch):
    from graspnet_planar.sources.graspnet import GraspNetDataset

    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path / "env-cache"))
    ds = GraspNetDataset(tiny_tree)  # default: the environment's folder
    assert ds.cache is not None and ds.cache.folder == tmp_path / "env-cache"
    a = ds.model_sdf(0)
    assert len(_entries(ds.cache, SDF_CACHE_KIND)) == 1
    b = GraspNetDataset(tiny_tree, cache=None).model_sdf(0)
    np.testing.assert_array_equal(a.values, b.values)
