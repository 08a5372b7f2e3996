"""graspnet_planar.fileio."""

from __future__ import annotations

import pytest

from graspnet_planar.errors import OutputError
from graspnet_planar.fileio import AtomicFile, write_text_atomic


def test_write_text_atomic_replaces_whole_and_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "report.json"
    target.write_text("old")
    write_text_atomic(target, "new ✓")
    assert target.read_text(encoding="utf-8") == "new ✓"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]
    with pytest.raises(OutputError, match="missing"):
        write_text_atomic(tmp_path / "missing" / "x.json", "text")  # its folder does not exist
    assert not (tmp_path / "missing").exists()


def test_atomic_file_commit_and_discard(tmp_path):
    out = AtomicFile(tmp_path / "a.bin")
    out.file.write(b"abc")
    assert out.tmp_path.exists() and not out.path.exists()  # nothing half-written at the final name
    assert out.commit() == 3
    assert out.path.read_bytes() == b"abc" and not out.tmp_path.exists()
    out.discard()  # after a commit: the file stays
    assert out.path.exists()
    with pytest.raises(OutputError, match="already committed"):
        out.commit()
    dropped = AtomicFile(tmp_path / "b.bin")
    dropped.file.write(b"x")
    dropped.discard()
    dropped.discard()  # idempotent
    assert not dropped.tmp_path.exists() and not dropped.path.exists()
    with pytest.raises(OutputError, match="no-such-dir"):
        AtomicFile(tmp_path / "no-such-dir" / "c.bin")
