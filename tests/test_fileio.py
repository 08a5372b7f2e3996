"""graspnet_planar.fileio."""

from __future__ import annotations

import pytest

from graspnet_planar.errors import OutputError
from graspnet_planar.fileio import write_text_atomic


def test_write_text_atomic_replaces_whole_and_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "report.json"
    target.write_text("old")
    write_text_atomic(target, "new ✓")
    assert target.read_text(encoding="utf-8") == "new ✓"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]
    with pytest.raises(OutputError, match="missing"):
        write_text_atomic(tmp_path / "missing" / "x.json", "text")  # its folder does not exist
    assert not (tmp_path / "missing").exists()
