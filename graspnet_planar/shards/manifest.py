"""``manifest.json``: the last file of a shard folder, and :func:`verify_shards`, which checks a folder
against it (files, sizes, SHA-256, counts, and that every shard decodes)."""

from __future__ import annotations

import datetime
import json
import os
import platform
from collections.abc import Sequence
from pathlib import Path, PurePosixPath
from typing import Any

from graspnet_planar.errors import ConfigError, GraspnetPlanarError, SourceDataError
from graspnet_planar.fileio import fsync_dir
from graspnet_planar.shards.shard import ShardReader, ShardSummary, sha256_file
from graspnet_planar.shards.view import READABLE_SCHEMA_VERSIONS, SCHEMA_VERSION, shard_name

__all__ = ["MANIFEST_NAME", "read_manifest", "verify_shards", "write_manifest"]

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "graspnet-planar-shards"
_ENTRY_KEYS = {"file": str, "scene": int, "camera": str, "views": int, "grasps": int, "sha256": str, "bytes": int}


def _relative_file(out_dir: Path, path: Path) -> str:
    try:
        rel = Path(os.path.abspath(path)).relative_to(os.path.abspath(out_dir))
    except ValueError:
        raise GraspnetPlanarError(f"shard {path} is not inside the output folder {out_dir}") from None
    return rel.as_posix()


def write_manifest(
    out_dir: str | os.PathLike[str],
    *,
    config: dict[str, Any],
    config_hash: str,
    shards: Sequence[ShardSummary],
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``out_dir/manifest.json`` atomically (temp file, fsync, rename); call it after every shard.

    Parameters
    ----------
    out_dir : path-like
        The shard folder; every shard must lie inside it.
    config : dict
        The resolved build configuration (JSON-serialisable).
    config_hash : str
        Its hash, as recorded in every shard's metadata.
    shards : sequence of ShardSummary
        What :meth:`ShardWriter.close` returned, one per shard.
    extra : dict, optional
        Free-form JSON-serialisable information stored under ``"extra"``.

    Returns
    -------
    Path
        The manifest path.
    """
    import mcap.writer
    import numpy

    from graspnet_planar import __version__

    out = Path(out_dir)
    versions = {s.schema_version for s in shards}
    if len(versions) > 1:
        raise GraspnetPlanarError(f"the shards mix schema versions {sorted(versions)}; a manifest has one")
    schema_version = versions.pop() if versions else SCHEMA_VERSION
    entries: list[dict[str, Any]] = []
    for s in sorted(shards, key=lambda s: (s.scene, s.camera, str(s.path))):
        try:
            size = os.stat(s.path).st_size
        except OSError as exc:
            raise SourceDataError(f"{s.path}: shard listed for the manifest cannot be read ({exc})") from exc
        if size != s.bytes:
            raise SourceDataError(f"{s.path}: the file has {size} bytes, its summary says {s.bytes}")
        entries.append(
            {
                "file": _relative_file(out, s.path),
                "scene": s.scene,
                "camera": s.camera,
                "views": s.views,
                "grasps": s.grasps,
                "sha256": s.sha256,
                "bytes": s.bytes,
            }
        )
    files = [e["file"] for e in entries]
    keys = [(e["scene"], e["camera"]) for e in entries]
    if len(set(files)) != len(files) or len(set(keys)) != len(keys):
        raise GraspnetPlanarError("the manifest would list a shard file, or a scene and camera, twice")
    manifest = {
        "format": MANIFEST_FORMAT,
        "schema_version": schema_version,
        "package_version": __version__,
        "config_hash": config_hash,
        "config": config,
        "created": {
            "utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "python": platform.python_version(),
            "platform": platform.platform(),
            "mcap": mcap.writer.__version__,
            "numpy": numpy.__version__,
        },
        "totals": {
            "shards": len(entries),
            "views": sum(e["views"] for e in entries),
            "grasps": sum(e["grasps"] for e in entries),
            "bytes": sum(e["bytes"] for e in entries),
        },
        "shards": entries,
        "extra": extra or {},
    }
    try:
        text = json.dumps(manifest, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"the manifest's config or extra is not JSON-serialisable: {exc}") from exc
    path = out / MANIFEST_NAME
    tmp = out / (MANIFEST_NAME + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(out)
    return path


def read_manifest(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The parsed ``manifest.json`` of a shard folder, checked for format, schema version and entries.

    Raises
    ------
    SourceDataError
        If it is missing, not JSON, of another format or schema version, or an entry is malformed.
    """
    path = Path(out_dir) / MANIFEST_NAME
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SourceDataError(
            f"{path}: no manifest (the build did not finish, or this is not a shard folder)"
        ) from None
    except (OSError, ValueError) as exc:
        raise SourceDataError(f"{path}: corrupt manifest ({exc})") from exc
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        raise SourceDataError(f"{path}: not a GraspNet-Planar shard manifest (format must be {MANIFEST_FORMAT!r})")
    version = manifest.get("schema_version")
    if type(version) is not int or version not in READABLE_SCHEMA_VERSIONS:
        known = ", ".join(map(str, READABLE_SCHEMA_VERSIONS))
        raise SourceDataError(f"{path}: unknown schema version {version!r} (this reader knows {known})")
    top: dict[str, type] = {"config_hash": str, "config": dict, "shards": list, "package_version": str}
    for key, kind in top.items():
        if not isinstance(manifest.get(key), kind):
            raise SourceDataError(f"{path}: {key!r} must be a {kind.__name__}")
    for i, entry in enumerate(manifest["shards"]):
        if not isinstance(entry, dict):
            raise SourceDataError(f"{path}: shards[{i}] is not an object")
        for key, kind in _ENTRY_KEYS.items():
            if type(entry.get(key)) is not kind:
                raise SourceDataError(f"{path}: shards[{i}].{key} must be a {kind.__name__}, got {entry.get(key)!r}")
        rel = PurePosixPath(entry["file"])
        if rel.is_absolute() or ".." in rel.parts or "\\" in entry["file"]:
            raise SourceDataError(f"{path}: shards[{i}].file {entry['file']!r} is not a path inside the folder")
    return manifest


def verify_shards(out_dir: str | os.PathLike[str]) -> list[str]:
    """Check a shard folder against its manifest; returns the problems found (empty = OK).

    Checks: the manifest parses; every listed shard exists with the listed size and SHA-256 and the
    name :func:`shard_name` gives; no unlisted ``.mcap`` and no leftover ``.tmp`` file is on disk;
    every shard opens, has the manifest's scene, camera, schema version and config hash, and every
    view decodes with consistent array shapes; view and grasp counts match the manifest.
    """
    out = Path(out_dir)
    try:
        manifest = read_manifest(out)
    except SourceDataError as exc:
        return [str(exc)]
    problems: list[str] = []
    listed = {e["file"] for e in manifest["shards"]}
    if len(listed) != len(manifest["shards"]):
        problems.append(f"{out / MANIFEST_NAME}: a shard file is listed twice")
    for p in sorted(out.rglob("*.mcap")):
        if p.relative_to(out).as_posix() not in listed:
            problems.append(f"{p}: shard on disk is not listed in {MANIFEST_NAME}")
    for p in sorted(out.rglob("*.tmp")):
        problems.append(f"{p}: leftover temporary file (an interrupted write)")
    for entry in manifest["shards"]:
        problems.extend(_verify_entry(out, entry, manifest["config_hash"], manifest["schema_version"]))
    return problems


def _verify_entry(out: Path, entry: dict[str, Any], config_hash: str, schema_version: int) -> list[str]:
    path = out / entry["file"]
    if not path.is_file():
        return [f"{path}: shard listed in {MANIFEST_NAME} is missing"]
    problems = []
    try:
        expected_name = shard_name(entry["scene"], entry["camera"])
    except GraspnetPlanarError as exc:
        expected_name = None
        problems.append(f"{path}: manifest entry: {exc}")
    if expected_name is not None and path.name != expected_name:
        problems.append(f"{path}: the name should be {expected_name} for scene {entry['scene']} {entry['camera']}")
    size = path.stat().st_size
    if size != entry["bytes"]:
        problems.append(f"{path}: {size} bytes on disk, the manifest says {entry['bytes']}")
    digest = sha256_file(path)
    if digest != entry["sha256"]:
        problems.append(f"{path}: SHA-256 {digest} differs from the manifest's {entry['sha256']}")
    try:
        with ShardReader(path) as reader:
            meta = reader.metadata
            checks = (
                ("scene", entry["scene"]),
                ("camera", entry["camera"]),
                ("config_hash", config_hash),
                ("schema_version", schema_version),
            )
            for key, want in checks:
                if meta.get(key) != str(want):
                    problems.append(f"{path}: shard metadata {key}={meta.get(key)!r}, the manifest says {want!r}")
            views = grasps = 0
            for view in reader:
                views += 1
                grasps += len(view.grasps)
    except SourceDataError as exc:
        return [*problems, str(exc)]
    for what, got, listed_meta in (("views", views, meta["views"]), ("grasps", grasps, meta["grasps"])):
        if got != entry[what]:
            problems.append(f"{path}: {got} {what} in the shard, the manifest says {entry[what]}")
        if str(got) != listed_meta:
            problems.append(f"{path}: {got} {what} in the shard, its own metadata says {listed_meta}")
    return problems
