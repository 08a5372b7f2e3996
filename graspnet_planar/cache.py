"""A cache of arrays parsed from slow source files (the one home for "parse once, load binary later").

GraspNet's ``textured.sdf`` files are text (one value per line, ~3 million lines an object): parsing
eight of them costs a scoring run more than a second. :class:`ArrayCache` keeps what a parser made
of a file as an uncompressed ``.npz`` and gives it back on the next run.

Keys and invalidation
---------------------
An entry is named by the **SHA-256 of the source file's bytes** (and a ``kind`` that carries the
parser's format version), so a copied or moved tree reuses it and a changed file never does. To
avoid hashing every file on every run, a small index records, per source path, the file's size,
``st_mtime_ns`` and digest: when size and mtime still match, the recorded digest is trusted (git's
index rule); otherwise the file is read, hashed and looked up again. A file modified less than
:data:`RACY_SECONDS` before it was indexed is not indexed (its mtime could repeat after a rewrite of
the same size), so it is hashed again next time.

Entries are written through :class:`~graspnet_planar.fileio.AtomicFile` under a unique temporary
name (two processes may fill the same entry at once; both write the same bytes, one rename wins).
An entry that cannot be read back whole (truncated, a flipped byte: the zip CRC, a missing array, a
digest that does not match) is logged as a warning, removed and rebuilt from the source. A cache
folder that cannot be written only costs speed (a warning, then the parsed arrays are used).

Where the cache lives: :func:`default_cache_dir` — ``$GRASPNET_PLANAR_CACHE_DIR`` if set (``off``
or an empty value disables caching), else the platform's user cache folder
(``$XDG_CACHE_HOME/graspnet-planar``, ``~/.cache/graspnet-planar``; ``~/Library/Caches`` on macOS,
``%LOCALAPPDATA%`` on Windows). The CLI's ``--cache-dir`` / ``--no-cache`` override it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import sys
import time
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.fileio import read_npz, write_bytes_atomic, write_npz_atomic

__all__ = ["CACHE_ENV_VAR", "ArrayCache", "default_cache"]

log = logging.getLogger(__name__)

#: Environment variable naming the cache folder (``off`` or empty: no cache).
CACHE_ENV_VAR = "GRASPNET_PLANAR_CACHE_DIR"
#: A source modified this recently (seconds) when it is indexed is hashed again next time.
RACY_SECONDS = 2.0
_DIGEST_KEY = "__source_sha256__"
_OFF = ("", "off", "none", "0", "false", "no")

Arrays = dict[str, npt.NDArray[Any]]


def default_cache_dir() -> Path | None:
    """The cache folder from ``$GRASPNET_PLANAR_CACHE_DIR`` or the user cache folder; ``None`` = off."""
    value = os.environ.get(CACHE_ENV_VAR)
    if value is not None:
        return None if value.strip().lower() in _OFF else Path(value).expanduser()
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
    elif sys.platform == "darwin":
        base = Path.home() / "Library" / "Caches"
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "graspnet-planar"


def default_cache() -> ArrayCache | None:
    """An :class:`ArrayCache` in :func:`default_cache_dir`, or ``None`` when caching is off."""
    folder = default_cache_dir()
    return None if folder is None else ArrayCache(folder)


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@dataclass(frozen=True)
class ArrayCache:
    """Parsed arrays of source files, stored as ``<folder>/<kind>/<sha256>.npz``.

    Parameters
    ----------
    folder : path
        Created on first write.
    """

    folder: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "folder", Path(self.folder))

    def _index_path(self, kind: str, source: Path) -> Path:
        key = _sha256(str(source.resolve()).encode("utf-8", "surrogateescape"))[:40]
        return self.folder / kind / "index" / f"{key}.json"

    def entry_path(self, kind: str, digest: str) -> Path:
        """Where the entry of a source whose bytes hash to ``digest`` lives."""
        return self.folder / kind / f"{digest}.npz"

    def load(self, source: str | os.PathLike[str], kind: str, parse: Callable[[bytes], Mapping[str, Any]]) -> Arrays:
        """The arrays ``parse(source bytes)`` returns, from the cache when the source is unchanged.

        Parameters
        ----------
        source : path
            The source file. Errors reading it propagate from ``parse``'s caller path unchanged
            (``OSError``), so the caller words them.
        kind : str
            Entry family and parser version, e.g. ``"sdf-v1"`` (bump it when the parser changes).
        parse : callable
            ``bytes → {name: array}``; its errors propagate (nothing is cached then).
        """
        source = Path(source)
        stat = source.stat()
        index_path = self._index_path(kind, source)
        digest = self._indexed_digest(index_path, stat)
        if digest is not None:
            arrays = self._read_entry(kind, digest)
            if arrays is not None:
                return arrays
        data = source.read_bytes()
        digest = _sha256(data)
        arrays = self._read_entry(kind, digest)
        if arrays is None:
            arrays = {name: np.asarray(value) for name, value in parse(data).items()}
            self._write_entry(kind, digest, arrays)
        self._write_index(index_path, stat, digest)
        return arrays

    # ------------------------------------------------------------------ index
    @staticmethod
    def _indexed_digest(index_path: Path, stat: os.stat_result) -> str | None:
        try:
            record = json.loads(index_path.read_text(encoding="utf-8"))
            if record["size"] == stat.st_size and record["mtime_ns"] == stat.st_mtime_ns:
                digest = str(record["sha256"])
                return digest if len(digest) == 64 else None
        except (OSError, ValueError, KeyError, TypeError):
            pass
        return None

    def _write_index(self, index_path: Path, stat: os.stat_result, digest: str) -> None:
        if time.time() - stat.st_mtime < RACY_SECONDS:
            return  # the mtime could repeat after a same-size rewrite: hash again next time
        record = {"size": stat.st_size, "mtime_ns": stat.st_mtime_ns, "sha256": digest}
        self._write_atomic(index_path, json.dumps(record).encode())

    # ------------------------------------------------------------------ entries
    def _read_entry(self, kind: str, digest: str) -> Arrays | None:
        path = self.entry_path(kind, digest)
        try:
            arrays = read_npz(path)
            if str(arrays.pop(_DIGEST_KEY)) != digest:
                raise ValueError("the entry records another source digest")
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            log.warning("cache entry %s is unreadable (%s); rebuilding it from the source", path, exc)
            with contextlib.suppress(OSError):
                path.unlink()
            return None
        return arrays

    def _write_entry(self, kind: str, digest: str, arrays: Arrays) -> None:
        path = self.entry_path(kind, digest)
        try:
            write_npz_atomic(path, {**arrays, _DIGEST_KEY: np.array(digest)})
        except OSError as exc:
            log.warning("cannot write the cache file %s (%s); continuing without it", path, exc)

    def _write_atomic(self, path: Path, data: bytes) -> None:
        try:
            write_bytes_atomic(path, data)
        except OSError as exc:
            log.warning("cannot write the cache file %s (%s); continuing without it", path, exc)
