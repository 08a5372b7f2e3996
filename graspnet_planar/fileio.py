"""Small file helpers shared by the packages: the one home for "write a file atomically"."""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import OutputError

__all__ = ["AtomicFile", "fsync_dir", "read_npz", "write_bytes_atomic", "write_npz_atomic", "write_text_atomic"]


def fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (no-op where directories cannot be opened, i.e. Windows)."""
    if os.name == "nt":
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class AtomicFile:
    """A binary file written to ``<name>.tmp`` and renamed into place by :meth:`commit`.

    Readers see no file or the whole file, never a part (the MCAP writers of shards and Foxglove
    files write through it); :meth:`discard` removes the temporary file and leaves ``path`` untouched.
    With ``unique_tmp`` the temporary file gets a unique name (``<name>.<random>.tmp``), for files
    that several processes may write at once (cache entries): the last rename wins, whole.

    Raises
    ------
    OutputError
        The temporary file cannot be created (names it).
    """

    def __init__(self, path: str | os.PathLike[str], *, unique_tmp: bool = False) -> None:
        self.path = Path(path)
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        try:
            if unique_tmp:
                fd, tmp = tempfile.mkstemp(prefix=self.path.name + ".", suffix=".tmp", dir=self.path.parent)
                self.tmp_path = Path(tmp)
                self.file: IO[bytes] = os.fdopen(fd, "wb")
            else:
                self.file = open(self.tmp_path, "wb")
        except OSError as exc:
            raise OutputError(f"{self.tmp_path}: cannot write ({exc.strerror or exc})") from exc
        self._committed = False

    def commit(self) -> int:
        """Flush, fsync, close and rename to :attr:`path` (the rename made durable); returns the size.

        An ``OSError`` propagates with the temporary file still there: call :meth:`discard`.
        """
        if self.file.closed:
            raise OutputError(f"{self.path}: the write was already committed or discarded")
        self.file.flush()
        os.fsync(self.file.fileno())
        size = self.file.tell()
        self.file.close()
        os.replace(self.tmp_path, self.path)
        self._committed = True
        fsync_dir(self.path.parent)
        return size

    def discard(self) -> None:
        """Close and delete the temporary file (idempotent; a committed file stays)."""
        self.file.close()
        if not self._committed:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.tmp_path)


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


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` (parents created) through a uniquely named temporary file and a
    rename, so several processes may write the same file at once: the last rename wins, whole.

    Raises
    ------
    OSError
        The file cannot be written (an :class:`~graspnet_planar.errors.OutputError` naming it when
        the temporary file cannot be created); nothing is left behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = AtomicFile(path, unique_tmp=True)
    try:
        out.file.write(data)
        out.commit()
    finally:
        out.discard()


def write_npz_atomic(path: str | os.PathLike[str], arrays: Mapping[str, Any]) -> None:
    """Write ``arrays`` as an uncompressed ``.npz`` with :func:`write_bytes_atomic` (the cache entries'
    format: readers see no entry or a whole one)."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    write_bytes_atomic(path, buffer.getvalue())


def read_npz(path: str | os.PathLike[str]) -> dict[str, npt.NDArray[Any]]:
    """Every array of the ``.npz`` at ``path``, read through our own handle (closed whatever happens;
    ``np.load`` given a path leaks it on a corrupt archive), no pickles.

    Raises
    ------
    FileNotFoundError
        No file there.
    OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile
        Not a whole ``.npz`` archive (truncated, a flipped byte caught by the zip CRC, a ``.npy``).
    """
    with open(path, "rb") as file:
        archive = np.load(file, allow_pickle=False)
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise ValueError("not an .npz archive")
        with archive:
            return {name: archive[name] for name in archive.files}
