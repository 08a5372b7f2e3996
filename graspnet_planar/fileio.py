"""Small file helpers shared by the packages (the one home for "write a text file atomically")."""

from __future__ import annotations

import os
from pathlib import Path

from graspnet_planar.errors import OutputError

__all__ = ["write_text_atomic"]


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through ``<name>.tmp`` and a rename, so readers see the old
    file or the whole new one, never a part; the temporary file is removed on failure.

    Raises
    ------
    OutputError
        The file cannot be written (names the path).
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write ({exc})") from exc
    return path
