"""MCAP shard files: :class:`ShardWriter` (atomic) and :class:`ShardReader` (random access, untrusted input).

The layout is specified in ``docs/shards.md``; the ``mcap`` library is imported only when a shard
is opened, so ``import graspnet_planar`` stays light.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from graspnet_planar.errors import ConfigError, GraspnetPlanarError, OutputError, SourceDataError
from graspnet_planar.fileio import AtomicFile
from graspnet_planar.shards.view import (
    ARRAY_TOPICS,
    CAMERA_INFO_SCHEMA,
    CAMERA_INFO_TOPIC,
    DRAWN_GRASPS,
    DRAWN_TOPICS,
    FOXGLOVE_TOPICS,
    PROTOBUF_ENCODING,
    READABLE_SCHEMA_VERSIONS,
    SCHEMA_VERSION,
    TOPICS_BY_VERSION,
    ShardView,
    channel_metadata,
    check_camera,
    check_scene,
    check_schema_version,
    decode_view,
    encode_view,
    foxglove_class,
    topic_encoding,
    view_log_time,
)

__all__ = ["RECORD_SIZE_LIMIT", "ShardReader", "ShardSummary", "ShardWriter", "sha256_file"]

log = logging.getLogger(__name__)

#: Largest MCAP record a reader loads (corrupt length fields fail cleanly instead of allocating).
RECORD_SIZE_LIMIT = 256 * 2**20
#: Largest view the writer accepts (sum of its message bytes); keeps every chunk under the limit.
MAX_VIEW_BYTES = 96 * 2**20
#: Safety cap on a chunk; the writer closes one chunk per view, so this only splits huge views.
CHUNK_SIZE = 32 * 2**20
#: Names of the two file-level metadata records.
SHARD_METADATA = "graspnet_planar.shard"
CONTENTS_METADATA = "graspnet_planar.contents"
FORMAT_NAME = "graspnet-planar-shard"
_RESERVED_KEYS = ("format", "schema_version", "scene", "camera", "package_version")


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError as exc:
        raise SourceDataError(f"{os.fspath(path)}: cannot read ({exc})") from exc
    return h.hexdigest()


@dataclass(frozen=True)
class ShardSummary:
    """What :meth:`ShardWriter.close` wrote: the inputs of a manifest entry.

    Attributes
    ----------
    path : Path
        The finished shard file.
    scene, camera
        Its scene and camera.
    views, grasps : int
        Number of views and of grasps over all views.
    sha256 : str
        Hex SHA-256 of the file.
    bytes : int
        File size.
    view_ids : tuple of int
        The views, ascending.
    schema_version : int
        The shard's layout version.
    """

    path: Path
    scene: int
    camera: str
    views: int
    grasps: int
    sha256: str
    bytes: int
    view_ids: tuple[int, ...] = ()
    schema_version: int = SCHEMA_VERSION


class _HashingStream:
    """Write-through wrapper that hashes and counts what the MCAP writer emits (it never seeks)."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f
        self.sha = hashlib.sha256()

    def write(self, data: bytes) -> int:
        self.sha.update(data)
        return self._f.write(data)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        self._f.flush()


class ShardWriter:
    """Write one scene and camera's views into an MCAP shard, atomically.

    Bytes go to ``<path>.tmp``; a clean :meth:`close` (or leaving the ``with`` block normally)
    finishes the MCAP summary, fsyncs and renames it to ``path``. An exception inside the ``with``
    block deletes the temporary file, so a complete-looking half shard never exists; a killed
    process leaves only the ``.tmp`` (which :func:`verify_shards` reports).

    Parameters
    ----------
    path : path-like
        Final shard path; conventionally ``out_dir / shard_name(scene, camera)``.
    scene : int
        Scene id of every view.
    camera : str
        Camera name of every view.
    metadata : dict of str to str
        Extra file-level metadata; must hold ``config_hash``. Keys ``format``, ``schema_version``,
        ``scene``, ``camera`` and ``package_version`` are written by the writer itself.
    schema_version : int, optional
        Layout to write: :data:`SCHEMA_VERSION` (2, Foxglove messages) by default; 1 writes the
        previous layout (for tools and benchmarks that compare the two).
    max_drawn_grasps : int or None
        Schema 2: each view's annotations and grippers show its best-scored ``max_drawn_grasps``
        labels (:data:`DRAWN_GRASPS` by default; None = all); recorded in those channels' metadata.
        The label arrays always hold every label.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        scene: int,
        camera: str,
        metadata: dict[str, str],
        schema_version: int | None = None,
        max_drawn_grasps: int | None = DRAWN_GRASPS,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        from graspnet_planar import __version__

        self.path = Path(path)
        self.scene = check_scene(scene)
        self.camera = check_camera(camera)
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in metadata.items()):
            raise ConfigError(f"{self.path}: shard metadata must map str to str, got {metadata!r}")
        if "config_hash" not in metadata:
            raise ConfigError(f"{self.path}: shard metadata must hold 'config_hash'")
        clash = sorted(set(metadata) & set(_RESERVED_KEYS))
        if clash:
            raise ConfigError(f"{self.path}: shard metadata keys {clash} are reserved for the writer")
        self.schema_version = SCHEMA_VERSION if schema_version is None else check_schema_version(schema_version)
        if max_drawn_grasps is not None and (isinstance(max_drawn_grasps, bool) or int(max_drawn_grasps) < 0):
            raise ConfigError(f"{self.path}: max_drawn_grasps must be a non-negative int or None")
        self.max_drawn_grasps = None if max_drawn_grasps is None else int(max_drawn_grasps)
        self.summary: ShardSummary | None = None
        self._view_ids: list[int] = []
        self._grasps = 0
        self._out = AtomicFile(self.path)
        self.tmp_path = self._out.tmp_path
        try:
            self._stream = _HashingStream(self._out.file)
            self._writer = Writer(self._stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)  # type: ignore[arg-type]
            self._writer.start(profile="", library=f"graspnet-planar/{__version__}")
            self._writer.add_metadata(
                SHARD_METADATA,
                {
                    "format": FORMAT_NAME,
                    "schema_version": str(self.schema_version),
                    "scene": str(self.scene),
                    "camera": self.camera,
                    "package_version": __version__,
                    **metadata,
                },
            )
            schemas = {
                CAMERA_INFO_TOPIC: self._writer.register_schema(
                    "graspnet_planar.CameraIntrinsics", "jsonschema", json.dumps(CAMERA_INFO_SCHEMA).encode()
                )
            }
            if self.schema_version == 2:
                from mcap_protobuf.schema import register_schema

                by_type: dict[str, int] = {}
                for topic, (type_name, _) in FOXGLOVE_TOPICS.items():
                    if type_name not in by_type:
                        by_type[type_name] = register_schema(self._writer, foxglove_class(type_name))
                    schemas[topic] = by_type[type_name]
            self._topics = TOPICS_BY_VERSION[self.schema_version]
            self._channels: dict[str, int] = {}
            for topic in self._topics:
                channel_md = channel_metadata(topic, self.schema_version)
                if topic in ("/grasps/annotations", "/grasps/grippers"):
                    channel_md["drawn_grasps"] = "all" if self.max_drawn_grasps is None else str(self.max_drawn_grasps)
                self._channels[topic] = self._writer.register_channel(
                    topic, topic_encoding(topic, self.schema_version), schemas.get(topic, 0), channel_md
                )
        except BaseException:
            self.abort()
            raise

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def write_view(self, view: ShardView) -> None:
        """Append one view (its own MCAP chunk). Views must come in ascending view-id order."""
        if self._out.file.closed:
            raise GraspnetPlanarError(f"{self.path}: the shard writer is closed")
        if (view.scene, view.camera) != (self.scene, self.camera):
            raise GraspnetPlanarError(
                f"{self.path}: view {view.view} is of scene {view.scene} {view.camera}, "
                f"the shard holds scene {self.scene} {self.camera}"
            )
        if self._view_ids and view.view <= self._view_ids[-1]:
            raise GraspnetPlanarError(
                f"{self.path}: views must be written in ascending order; "
                f"got view {view.view} after {self._view_ids[-1]}"
            )
        messages = encode_view(view, self.schema_version, self.max_drawn_grasps)
        size = sum(len(m) for m in messages.values())
        if size > MAX_VIEW_BYTES:
            raise GraspnetPlanarError(f"{self.path}: view {view.view} is {size} bytes, over the {MAX_VIEW_BYTES} limit")
        time = view_log_time(view.view, self.schema_version)
        try:
            for topic in self._topics:
                if topic == DRAWN_TOPICS[0]:
                    self._writer.flush()  # schema 2: the drawings get their own chunk, readers of values skip it
                self._writer.add_message(
                    self._channels[topic],
                    log_time=time,
                    publish_time=time,
                    sequence=view.view,
                    data=messages[topic],
                )
            self._writer.flush()  # closes the chunk: one view's values = one chunk = one decompression to read it
        except OSError as exc:
            self.abort()
            raise OutputError(
                f"{self.tmp_path}: cannot write view {view.view} ({exc.strerror or exc}); shard discarded"
            ) from exc
        except BaseException:
            self.abort()
            raise
        self._view_ids.append(view.view)
        self._grasps += len(view.grasps)

    def close(self) -> ShardSummary:
        """Finish the file, fsync it, rename it to :attr:`path` and return its :class:`ShardSummary`."""
        if self.summary is not None:
            return self.summary
        if self._out.file.closed:
            raise GraspnetPlanarError(f"{self.path}: the shard write was aborted")
        try:
            self._writer.add_metadata(
                CONTENTS_METADATA,
                {
                    "views": str(len(self._view_ids)),
                    "grasps": str(self._grasps),
                    "view_ids": json.dumps(self._view_ids),
                },
            )
            self._writer.finish()
            size = self._out.commit()
        except OSError as exc:
            self.abort()
            raise OutputError(
                f"{self.tmp_path}: cannot finish the shard ({exc.strerror or exc}); shard discarded"
            ) from exc
        except BaseException:
            self.abort()
            raise
        self.summary = ShardSummary(
            self.path,
            self.scene,
            self.camera,
            len(self._view_ids),
            self._grasps,
            self._stream.sha.hexdigest(),
            size,
            tuple(self._view_ids),
            self.schema_version,
        )
        log.debug("wrote %s: %d views, %d grasps, %d bytes", self.path, len(self._view_ids), self._grasps, size)
        return self.summary

    def abort(self) -> None:
        """Discard the shard: close and delete the temporary file (the final path is untouched)."""
        self._out.discard()


class _BoundedFile:
    """Read-only file view whose ``read(n)`` never asks for more than what is left (a corrupt
    length field then yields a short read, never a giant allocation)."""

    def __init__(self, f: IO[bytes], size: int) -> None:
        self._f = f
        self._size = size

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        return self._f.seek(offset, whence)

    def tell(self) -> int:
        return self._f.tell()

    def read(self, n: int | None = -1) -> bytes:
        left = max(0, self._size - self._f.tell())
        return self._f.read(left if n is None or n < 0 else min(n, left))


@contextlib.contextmanager
def _corrupt(path: Path, view: int | None = None) -> Iterator[None]:
    """Turn any failure of decoding an untrusted file into a SourceDataError naming the file (and view)."""
    try:
        yield
    except SourceDataError as exc:
        raise SourceDataError(f"{path}: {exc}") from exc
    except Exception as exc:  # the mcap library, zstd, lz4, struct, MemoryError... on a corrupt file
        where = f"{path}: view {view}" if view is not None else str(path)
        raise SourceDataError(f"{where}: corrupt or truncated shard ({type(exc).__name__}: {exc})") from exc


class ShardReader:
    """Read an MCAP shard: metadata, view ids, one view by id, or all views in order.

    Treats the file as untrusted: records over :data:`RECORD_SIZE_LIMIT` are refused, chunk CRCs
    are checked, and any decoding failure raises :class:`SourceDataError` naming the file (and
    the view).

    Parameters
    ----------
    path : path-like
        A shard written by :class:`ShardWriter` (or by anyone following ``docs/shards.md``).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self._file: IO[bytes] = open(self.path, "rb")
        except FileNotFoundError:
            raise SourceDataError(f"{self.path}: shard file is missing") from None
        except OSError as exc:
            raise SourceDataError(f"{self.path}: cannot open shard ({exc})") from exc
        try:
            with _corrupt(self.path):
                self._open()
        except BaseException:
            self._file.close()
            raise

    def _open(self) -> None:
        from mcap.reader import SeekingReader

        size = os.fstat(self._file.fileno()).st_size
        bounded: Any = _BoundedFile(self._file, size)  # duck-types the IO[bytes] calls SeekingReader makes
        self._reader = SeekingReader(bounded, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT)
        summary = self._reader.get_summary()
        if summary is None:
            raise SourceDataError("the MCAP file has no summary section (was its write finished?)")
        for ci in summary.chunk_indexes:
            if ci.chunk_start_offset + ci.chunk_length > size or ci.uncompressed_size > RECORD_SIZE_LIMIT:
                raise SourceDataError(f"chunk index at offset {ci.chunk_start_offset} points outside the file")
        records = {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
        shard = records.get(SHARD_METADATA)
        if shard is None or shard.get("format") != FORMAT_NAME:
            raise SourceDataError(f"not a GraspNet-Planar shard (no {SHARD_METADATA!r} metadata record)")
        known = {str(v): v for v in READABLE_SCHEMA_VERSIONS}
        if shard.get("schema_version") not in known:
            raise SourceDataError(
                f"unknown shard schema version {shard.get('schema_version')!r} (this reader knows {', '.join(known)})"
            )
        self.schema_version: int = known[shard["schema_version"]]
        topics = TOPICS_BY_VERSION[self.schema_version]
        contents = records.get(CONTENTS_METADATA)
        if contents is None:
            raise SourceDataError(f"no {CONTENTS_METADATA!r} metadata record")
        self.scene = int(shard["scene"])
        self.camera = shard["camera"]
        view_ids = json.loads(contents["view_ids"])
        if not (isinstance(view_ids, list) and all(type(v) is int for v in view_ids)) or view_ids != sorted(
            set(view_ids)
        ):
            raise SourceDataError(f"metadata view_ids is not an ascending list of ints: {contents['view_ids'][:80]!r}")
        self._view_ids: list[int] = view_ids
        self._metadata = {**shard, **contents}
        self._topics: dict[int, str] = {}
        for channel in summary.channels.values():
            if channel.topic in topics:
                self._topics[channel.id] = channel.topic
                encoding = topic_encoding(channel.topic, self.schema_version)
                if channel.message_encoding != encoding:
                    raise SourceDataError(
                        f"channel {channel.topic} has message encoding {channel.message_encoding!r}, "
                        f"expected {encoding!r}"
                    )
                if encoding == PROTOBUF_ENCODING:
                    schema = summary.schemas.get(channel.schema_id)
                    want_type = FOXGLOVE_TOPICS[channel.topic][0]
                    if schema is None or (schema.name, schema.encoding) != (want_type, "protobuf"):
                        got_type = None if schema is None else (schema.name, schema.encoding)
                        raise SourceDataError(f"channel {channel.topic} has schema {got_type}, expected {want_type}")
                if channel.topic in ARRAY_TOPICS:
                    want = {k: channel_metadata(channel.topic, self.schema_version)[k] for k in ("dtype", "shape")}
                    got = {k: channel.metadata.get(k) for k in ("dtype", "shape")}
                    if got != want:
                        raise SourceDataError(f"channel {channel.topic} has layout {got}, expected {want}")
        missing = set(topics) - set(self._topics.values())
        self._value_topics = [t for t in topics if t not in DRAWN_TOPICS]
        if missing and self._view_ids:
            raise SourceDataError(f"the shard lacks the channel(s) {sorted(missing)}")
        stats = summary.statistics
        if stats is not None:  # every view has one message per channel, and there are no other views
            for channel_id, topic in self._topics.items():
                count = stats.channel_message_counts.get(channel_id, 0)
                if count != len(self._view_ids):
                    raise SourceDataError(f"{count} {topic} messages for {len(self._view_ids)} views")

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> ShardReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the file."""
        self._file.close()

    # ------------------------------------------------------------------ access
    @property
    def metadata(self) -> dict[str, str]:
        """File-level metadata: ``format, schema_version, scene, camera, package_version, config_hash``,
        the writer's extra keys, and ``views, grasps, view_ids`` (strings, as MCAP stores them)."""
        return dict(self._metadata)

    def view_ids(self) -> list[int]:
        """The shard's view ids, ascending."""
        return list(self._view_ids)

    def __len__(self) -> int:
        return len(self._view_ids)

    def read_view(self, view_id: int) -> ShardView:
        """One view; only the chunk(s) holding it are read and decompressed."""
        if self._file.closed:
            raise GraspnetPlanarError(f"{self.path}: the shard reader is closed")
        if view_id not in self._view_ids:
            raise SourceDataError(
                f"{self.path}: view {view_id}: no such view (the shard has {len(self._view_ids)} views)"
            )
        with _corrupt(self.path, view_id):
            time = view_log_time(view_id, self.schema_version)
            messages = self._reader.iter_messages(topics=self._value_topics, starting_at=time, ending_before=time + 1)
            return self._decode(view_id, ((self._topics.get(c.id), m) for _, c, m in messages))

    def __iter__(self) -> Iterator[ShardView]:
        """All views in ascending view-id order (each chunk is read once)."""
        for view_id in self._view_ids:
            yield self.read_view(view_id)

    def _decode(self, view_id: int, messages: Any) -> ShardView:
        data: dict[str, bytes] = {}
        for topic, message in messages:
            if topic is None:
                continue  # a channel this schema version does not know: ignored
            if topic in data:
                raise SourceDataError(f"view {view_id} has two {topic} messages")
            data[topic] = message.data
        return decode_view(self.scene, self.camera, view_id, data, self.schema_version)
