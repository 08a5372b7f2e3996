"""Immutable, content-addressed storage of uploaded submissions.

An upload is streamed into a temporary file under ``<root>/tmp`` while its SHA-256 is computed,
then renamed to ``<root>/<sha256[:2]>/<sha256>.zip`` with read-only permissions. The same bytes
uploaded twice are stored once. The size cap is enforced while streaming: the first chunk over
the limit stops the upload, removes the temporary file and raises :class:`UploadTooLarge`, so
nothing past the cap is ever written. A crash leaves at most a file in ``tmp/``, never a
half-written artefact under its final name, and :meth:`ArtefactStore.remove_stale_parts` (run when
the server starts) removes such leftovers.

Every temporary ``*.part`` file is held under an exclusive ``flock`` by the process receiving it,
from its creation until it is stored or dropped (validation included). The kernel drops the lock
when that process ends, however it ends, so a ``.part`` file whose lock can be taken belongs to no
live upload: that is what "stale" means here (no age guess; another server process sharing the
store keeps its uploads).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import re
import stat
import tempfile
import zipfile
from collections.abc import Iterable
from pathlib import Path

from benchmark.server.errors import TooLarge
from graspnet_planar.errors import OutputError, SubmissionError

__all__ = ["ArtefactStore", "PendingUpload", "UploadTooLarge", "zip_folder"]

log = logging.getLogger(__name__)

_SHA256 = re.compile(r"^[0-9a-f]{64}$")


class UploadTooLarge(TooLarge):
    """An upload crossed the size cap (413); nothing of it was kept."""


class PendingUpload:
    """An upload being received: :meth:`write` chunks, then :meth:`commit` (store it) or :meth:`discard`.

    For callers that receive the bytes themselves (an ``async`` web handler); :meth:`ArtefactStore.put_stream`
    wraps it for plain iterables. ``sha256`` and ``size`` are final once writing stops; ``path`` is the
    temporary file until :meth:`commit` moves it.
    """

    def __init__(self, store: ArtefactStore, limit_bytes: int) -> None:
        self.store, self.limit_bytes = store, int(limit_bytes)
        store.tmp.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix="upload-", suffix=".part", dir=store.tmp)
        self._lock = _lock(fd)  # held until commit/discard: marks the file as a live upload
        self._fh: object | None = os.fdopen(fd, "wb")
        self.path = Path(name)
        self.size = 0
        self._hash = hashlib.sha256()
        self.committed = False

    @property
    def sha256(self) -> str:
        """SHA-256 hex digest of the bytes written so far."""
        return self._hash.hexdigest()

    def write(self, chunk: bytes) -> None:
        """Append a chunk.

        Raises
        ------
        UploadTooLarge
            The upload would pass ``limit_bytes``; the temporary file is removed.
        """
        if self._fh is None:
            raise SubmissionError("upload already finished")
        if self.size + len(chunk) > self.limit_bytes:
            self.discard()
            raise UploadTooLarge(f"upload over the limit of {_mib(self.limit_bytes)}", limit_bytes=self.limit_bytes)
        self._hash.update(chunk)
        self.size += len(chunk)
        try:
            self._fh.write(chunk)  # type: ignore[attr-defined]
        except OSError as exc:
            self.discard()
            raise OutputError(f"{self.path}: cannot store the upload ({exc.strerror or exc})") from exc

    def finish(self) -> None:
        """Flush and close the temporary file (idempotent)."""
        if self._fh is not None:
            fh, self._fh = self._fh, None
            try:
                fh.flush()  # type: ignore[attr-defined]
                os.fsync(fh.fileno())  # type: ignore[attr-defined]
            finally:
                fh.close()  # type: ignore[attr-defined]

    def commit(self) -> Path:
        """Move the upload to its final, read-only place; returns that path (the existing one for duplicates)."""
        self.finish()
        if self.committed:
            return self.store.path(self.sha256)
        final = self.store.path(self.sha256)
        final.parent.mkdir(parents=True, exist_ok=True)
        if final.exists():  # the same bytes are already stored
            self.path.unlink(missing_ok=True)
        else:
            os.chmod(self.path, stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
            os.replace(self.path, final)
        self.committed = True
        self.path = final
        self._unlock()
        return final

    def _unlock(self) -> None:
        if self._lock is not None:
            fd, self._lock = self._lock, None
            with contextlib.suppress(OSError):
                os.close(fd)

    def discard(self) -> None:
        """Drop the temporary file (no-op after :meth:`commit`)."""
        if self._fh is not None:
            fh, self._fh = self._fh, None
            with contextlib.suppress(OSError):
                fh.close()  # type: ignore[attr-defined]
        if not self.committed:
            self.path.unlink(missing_ok=True)
        self._unlock()

    def __enter__(self) -> PendingUpload:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is not None or not self.committed:
            self.discard()


def _lock(fd: int) -> int | None:
    """A second descriptor of the open file ``fd`` holding an exclusive ``flock`` (None where there is none)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock; stale files are then never removed automatically
        return None
    dup = os.dup(fd)  # its own descriptor: closing the write handle at finish() keeps the lock
    try:
        fcntl.flock(dup, fcntl.LOCK_EX)
    except OSError:
        os.close(dup)
        return None
    return dup


def _mib(n: int) -> str:
    return f"{n / 2**20:g} MiB"


class ArtefactStore:
    """Uploads by SHA-256 under ``root`` (see the module docstring)."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.tmp = self.root / "tmp"

    def path(self, sha256: str) -> Path:
        """Where the artefact with this SHA-256 lives (``<sha256[:2]>/<sha256>.zip``).

        Raises
        ------
        SubmissionError
            ``sha256`` is not 64 lower-case hex digits (so no name can reach outside the store).
        """
        if not _SHA256.match(sha256):
            raise SubmissionError(f"not a SHA-256 digest: {sha256!r}")
        return self.root / sha256[:2] / f"{sha256}.zip"

    def relative(self, sha256: str) -> str:
        """The artefact's path relative to the store root (what the database records)."""
        return self.path(sha256).relative_to(self.root).as_posix()

    def exists(self, sha256: str) -> bool:
        """Whether the artefact is stored."""
        return self.path(sha256).is_file()

    def remove_stale_parts(self) -> int:
        """Remove the ``tmp/*.part`` files of uploads whose process is gone (their lock is free).

        Run at server start-up: a server killed during an upload leaves its ``.part`` file behind.
        Files of live uploads (any process sharing this store) are kept. Returns how many were removed.
        """
        try:
            import fcntl
        except ImportError:
            return 0
        removed = 0
        for part in sorted(self.tmp.glob("*.part")) if self.tmp.is_dir() else []:
            try:
                fd = os.open(part, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
            except OSError:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # locked: an upload in progress
                os.close(fd)
                continue
            try:
                part.unlink(missing_ok=True)
                removed += 1
            finally:
                os.close(fd)
        if removed:
            log.warning("removed %d stale upload files from %s (uploads interrupted by a crash)", removed, self.tmp)
        return removed

    def begin(self, limit_bytes: int) -> PendingUpload:
        """Start receiving an upload of at most ``limit_bytes``."""
        return PendingUpload(self, limit_bytes)

    def receive(self, chunks: Iterable[bytes], limit_bytes: int) -> PendingUpload:
        """Stream ``chunks`` into a temporary file (not yet stored); see :class:`PendingUpload`."""
        upload = self.begin(limit_bytes)
        try:
            for chunk in chunks:
                upload.write(chunk)
            upload.finish()
        except BaseException:
            upload.discard()
            raise
        return upload

    def put_stream(self, chunks: Iterable[bytes], limit_bytes: int) -> tuple[str, int, Path]:
        """Store a stream of bytes; returns ``(sha256, size in bytes, final path)``.

        Raises
        ------
        UploadTooLarge
            As soon as the stream passes ``limit_bytes`` (nothing is kept).
        """
        upload = self.receive(chunks, limit_bytes)
        path = upload.commit()
        return upload.sha256, upload.size, path


def iter_file(path: str | os.PathLike[str], chunk_bytes: int = 2**20) -> Iterable[bytes]:
    """The bytes of a file in chunks."""
    with open(path, "rb") as fh:
        while chunk := fh.read(chunk_bytes):
            yield chunk


def zip_folder(folder: str | os.PathLike[str], out: str | os.PathLike[str]) -> Path:
    """Zip a submission folder deterministically (sorted names, fixed dates, deflate); written to a temp + rename.

    Only regular files are taken (symlinks are refused), with paths relative to ``folder``.

    Raises
    ------
    SubmissionError
        ``folder`` is not a folder, or holds a symbolic link.
    """
    folder, out = Path(folder), Path(out)
    if not folder.is_dir():
        raise SubmissionError(f"{folder}: not a folder")
    names = []
    for p in sorted(folder.rglob("*")):
        if p.is_symlink():
            raise SubmissionError(f"{p}: symbolic links are not allowed in a submission")
        if p.is_file():
            names.append(p.relative_to(folder).as_posix())
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w") as zf:
            for name in sorted(names):
                info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type, info.create_system = zipfile.ZIP_DEFLATED, 3
                info.external_attr = (stat.S_IFREG | 0o644) << 16
                zf.writestr(info, (folder / name).read_bytes())
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out
