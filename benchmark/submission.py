"""Prediction submissions: the formats, safe reading of folders and zips, validation, a writer.

A submission is a folder, or a ``.zip`` of one, holding ``submission.json`` and one
``scene_XXXX/<camera>/NNNN.npy`` per view. ``submission.json`` *declares* the format: it is never
guessed from the column count (graspnetAPI rects and planar-v1 both have 7 columns). Nothing is
extracted: zip entries are judged from the zip directory before any byte is decompressed, ``.npy``
headers are checked before ``np.load(allow_pickle=False)``, and :func:`validate` reports every
problem at once. Layout, schema, limits and rules: ``docs/submissions.md``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import shutil
import stat
import tempfile
import zipfile
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmark.protocol import Protocol
from graspnet_planar.camera import CameraIntrinsics
from graspnet_planar.conversions import (
    GRASPNET_ROW_COLUMNS,
    center_depths_from_image,
    grasps6d_from_dgcan_rects,
    grasps6d_from_graspnetapi_rects,
    grasps6d_from_rows,
    grasps6d_to_rows,
    planar_from_grasps6d,
    planar_to_dgcan_rects,
    planar_to_graspnetapi_rects,
    planar_to_grasps6d,
)
from graspnet_planar.errors import ConfigError, SubmissionError
from graspnet_planar.geometry.views import camera_tilt_deg
from graspnet_planar.grasps import ROTATION_TOLERANCE, Grasps6D, PlanarGrasps
from graspnet_planar.gripper import GRASPNETAPI_GRASP_DEPTH
from graspnet_planar.ranges import format_id_ranges
from graspnet_planar.sources.graspnet import CAMERAS, NUM_VIEWS, GraspNetDataset

__all__ = [
    "FORMATS", "LIMITS", "META_NAME", "ROW_CAP", "SCHEMA_VERSION", "FormatSpec", "Problem", "Submission",
    "SubmissionLimits", "SubmissionWriter", "ValidationReport", "meta_problems", "to_grasps6d", "validate", "view_path",
]  # fmt: skip

#: Version of the ``submission.json`` schema written and read here.
SCHEMA_VERSION = 1
#: The metadata file at the submission root.
META_NAME = "submission.json"

#: A view file's name. ASCII digits only (``\d`` would take any Unicode digit: a full-width
#: ``０000.npy`` would count as view 0) and matched with ``fullmatch`` (``$`` accepts a trailing
#: newline), so one (scene, camera, view) has exactly one spelling.
_VIEW_NAME = re.compile(r"scene_([0-9]{4})/([A-Za-z0-9_-]+)/([0-9]{4})\.npy", re.ASCII)
_ZIP_METHODS = (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA)


def view_path(scene: int, camera: str, view: int) -> str:
    """Relative path of a view's file: ``scene_XXXX/<camera>/NNNN.npy``."""
    return f"scene_{scene:04d}/{camera}/{view:04d}.npy"


@dataclass(frozen=True)
class SubmissionLimits:
    """Every limit and tolerance of reading and validating a submission (sizes in bytes, lengths in metres)."""

    row_cap: int = 10_000  #: most rows (grasps) per view file
    max_entry_bytes: int = 16 * 2**20  #: largest file / zip entry, uncompressed
    max_meta_bytes: int = 64 * 2**10  #: largest submission.json
    max_total_bytes: int = 8 * 2**30  #: largest submission, uncompressed
    max_entries: int = 100_000  #: most files / zip entries
    max_compression_ratio: float = 100.0  #: largest uncompressed/compressed size of a zip entry ...
    ratio_floor_bytes: int = 64 * 2**10  #: ... of at least this many uncompressed bytes
    min_fingertip_depth: float = 0.1  #: fingertip depths (camera z) must lie in (min, max)
    max_fingertip_depth: float = 3.0
    max_width: float = 0.3  #: absurd jaw opening (the protocol clips at 0.1; wider is legal up to this)
    max_height: float = 0.2  #: absurd finger height
    max_grasp_depth: float = 0.2  #: absurd 6-DoF depth column
    rotation_tolerance: float = ROTATION_TOLERANCE  #: largest max|RᵀR − I| (graspnetAPI fails beyond 1e-5)
    rows_listed: int = 10  #: bad rows listed one by one per file and rule; the rest are counted


#: The default limits.
LIMITS = SubmissionLimits()
#: Most rows per view. graspnet-baseline dumps ≤ 1024 and GraspNet's rect labels hold up to ~8k per
#: view; the evaluation's NMS is O(n·kept) and its object assignment allocates n × model points.
ROW_CAP = LIMITS.row_cap


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a submission.

    ``file`` is relative to the submission root (``scene_0100/realsense/0003.npy``,
    ``submission.json``), a zip entry name as stored, or the zip/folder name for the whole;
    ``row`` is the 0-based row of a view file, or None.
    """

    file: str
    row: int | None
    message: str
    #: A warning: a row the protocol scores as graspnetAPI does although it is implausible; it does
    #: not refuse the submission.
    warning: bool = False

    def __str__(self) -> str:
        tag = "warning: " if self.warning else ""
        return f"{self.file}{'' if self.row is None else f' row {self.row}'}: {tag}{self.message}"


class ValidationReport(list[Problem]):
    """The problems :func:`validate` found (a list of refusals; empty = valid), plus the ``views`` and
    ``grasps`` it read and the ``warnings``: implausible rows the protocol scores anyway."""

    def __init__(
        self, problems: Iterable[Problem] = (), *, views: int = 0, grasps: int = 0, warnings: Iterable[Problem] = ()
    ) -> None:
        super().__init__(problems)
        self.views, self.grasps = views, grasps
        self.warnings: list[Problem] = list(warnings)


# ----------------------------------------------------------------------------- row checks
class _Rows:
    """Row checks of one view file: keeps the first ``rows_listed`` bad rows per rule, then a count."""

    def __init__(
        self, file: str, lim: SubmissionLimits, camera: CameraIntrinsics, depth: Any, *, warn_implausible: bool = False
    ) -> None:
        self.file, self.lim, self.camera, self.depth = file, lim, camera, depth
        self.warn_implausible = warn_implausible
        self.problems: list[Problem] = []
        self.warnings: list[Problem] = []

    def flag(self, mask: Any, what: str, describe: Callable[[int], str], *, implausible: bool = False) -> None:
        """List the rows of ``mask``; ``implausible`` rules are warnings where the protocol says so."""
        warning = implausible and self.warn_implausible
        out = self.warnings if warning else self.problems
        rows, n = np.flatnonzero(mask), self.lim.rows_listed
        out += [Problem(self.file, int(r), describe(int(r)), warning) for r in rows[:n]]
        if rows.size > n:
            more = f"{rows.size - n} more rows {what} (the first {n} are listed)"
            out.append(Problem(self.file, None, more, warning))

    def finite(self, a: npt.NDArray[np.float64], columns: tuple[str, ...]) -> Any:
        bad = ~np.isfinite(a)
        ok = ~bad.any(axis=1)
        self.flag(~ok, "with NaN or infinity", lambda r: "non-finite " + ", ".join(
            f"{columns[j]} = {a[r, j]}" for j in np.flatnonzero(bad[r])))  # fmt: skip
        a[~ok] = 0.0  # the other rules look at finite rows only; zeros keep the arithmetic quiet
        return ok

    def center(self, ok: npt.NDArray[np.bool_], u: npt.NDArray[np.float64], v: npt.NDArray[np.float64]) -> Any:
        w, h = self.camera.width, self.camera.height
        inside = (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)
        self.flag(ok & ~inside, "with the centre outside the image",
                  lambda r: f"centre ({u[r]:.1f}, {v[r]:.1f}) px is outside the {w}×{h} image")  # fmt: skip
        return ok & inside

    def fingertip(self, ok: npt.NDArray[np.bool_], d: npt.NDArray[np.float64], describe: Callable[[int], str]) -> Any:
        lo, hi = self.lim.min_fingertip_depth, self.lim.max_fingertip_depth
        good, bounds = (d > lo) & (d < hi), f"outside ({lo:g}, {hi:g}) m"
        self.flag(ok & ~good, f"with a fingertip depth {bounds}", lambda r: f"{describe(r)} is {bounds}",
                  implausible=True)  # fmt: skip
        return ok & good

    def extent(self, ok: Any, raw: Any, unit: str, metres: Any, name: str, bound: float) -> None:
        """Negative ``raw`` values; ``metres`` (NaN = unknown) over the absurd ``bound``."""
        self.flag(ok & (raw < 0), f"with a negative {name}", lambda r: f"{name} {raw[r]:.4g} {unit} is negative")

        def too_big(r: int) -> str:
            shown = "" if unit == "m" else f" ({raw[r]:.4g} {unit})"
            return f"{name} {metres[r]:.4g} m{shown} is over {bound:g} m (a unit or decoding mistake?)"

        self.flag(ok & ~(raw < 0) & (np.nan_to_num(metres) > bound), f"with a {name} over {bound:g} m", too_big,
                  implausible=True)  # fmt: skip

    def ids(self, ok: npt.NDArray[np.bool_], ids: npt.NDArray[np.float64]) -> None:
        self.flag(ok & (np.abs(np.rint(ids) - ids) > 1e-3), "with a non-integral object_id",
                  lambda r: f"object_id {ids[r]:.6g} is not an integer")  # fmt: skip


def _check_planar(c: _Rows, a: npt.NDArray[np.float64], columns: tuple[str, ...]) -> None:
    ok = c.finite(a, columns)
    u, v, d, w, h = a[:, :5].T
    c.center(ok, u, v)
    good = c.fingertip(ok, d, lambda r: f"fingertip depth d {d[r]:.4g} m")
    c.extent(ok, w, "px", np.where(good, w * d / c.camera.fx, np.nan), "width", c.lim.max_width)
    c.extent(ok, h, "px", np.where(good, h * d / c.camera.fx, np.nan), "height", c.lim.max_height)


def _check_rect_rows(c: _Rows, a: npt.NDArray[np.float64], columns: tuple[str, ...]) -> tuple[Any, Any]:
    """The rules both rect formats share; returns (finite rows, rows whose centre is in the image)."""
    ok = c.finite(a, columns)
    inside = c.center(ok, a[:, 0], a[:, 1])
    c.flag(ok & (a[:, 4] < 0), "with a negative height", lambda r: f"height {a[r, 4]:.4g} px is negative")
    c.ids(ok, a[:, 6])
    return ok, inside


def _check_dgcan_rect(c: _Rows, a: npt.NDArray[np.float64], columns: tuple[str, ...]) -> None:
    ok, _ = _check_rect_rows(c, a, columns)
    d = a[:, 7] / 1000.0  # depth_mm is the fingertip depth
    known = c.fingertip(ok, d, lambda r: f"depth_mm {a[r, 7]:.4g} (fingertip depth {d[r]:.4g} m)")
    z, where = d - GRASPNETAPI_GRASP_DEPTH, f"at depth_mm/1000 − {GRASPNETAPI_GRASP_DEPTH}"
    _check_rect_sizes(c, a, ok, known, z, where)


def _check_graspnetapi_rect(c: _Rows, a: npt.NDArray[np.float64], columns: tuple[str, ...]) -> None:
    ok, inside = _check_rect_rows(c, a, columns)
    if c.depth is None:
        return  # no depth column and no depth image: no metric sizes to check
    # the grasp point lies on the observed surface under the centre
    z = np.where(inside, center_depths_from_image(c.depth, a[:, 0:2], c.camera), 0.0)
    _check_rect_sizes(c, a, ok, inside & (z > 0), z, "at the observed depth under the centre")


def _check_rect_sizes(c: _Rows, a: npt.NDArray[np.float64], ok: Any, known: Any, z: Any, where: str) -> None:
    """Metric width and height of rects whose grasp point depth ``z`` is ``known``, against the bounds."""
    # as rects_to_grasps6d builds them: back-projected jaw end and "upper" point at depth z
    du, dv = a[:, 2] - a[:, 0], a[:, 3] - a[:, 1]
    length = np.hypot(du, dv)
    length[length == 0] = np.nan  # a zero opening is dropped by the conversion (as graspnetAPI does)
    width = np.where(known, 2.0 * z * np.hypot(du / c.camera.fx, dv / c.camera.fy), np.nan)
    height = z * np.abs(a[:, 4]) * np.hypot(dv / length / c.camera.fx, du / length / c.camera.fy)
    height = np.where(known, height, np.nan)
    for name, metres, bound in (("width", width, c.lim.max_width), ("height", height, c.lim.max_height)):

        def too_big(r: int, m: Any = metres, n: str = name, b: float = bound) -> str:
            return f"{n} {m[r]:.4g} m ({where}) is over {b:g} m (a unit or decoding mistake?)"

        c.flag(ok & (np.nan_to_num(metres) > bound), f"with a {name} over {bound:g} m", too_big, implausible=True)


def _check_6dof(c: _Rows, a: npt.NDArray[np.float64], columns: tuple[str, ...]) -> None:
    ok, lim = c.finite(a, columns), c.lim
    for col, name in enumerate(("width", "height", "depth"), start=1):
        bound = {"width": lim.max_width, "height": lim.max_height, "depth": lim.max_grasp_depth}[name]
        c.extent(ok, a[:, col], "m", a[:, col], name, bound)
    rot = a[:, 4:13].reshape(-1, 3, 3)
    dev = np.abs(np.einsum("nji,njk->nik", rot, rot) - np.eye(3)).max(axis=(1, 2))
    det, tol = np.linalg.det(rot), lim.rotation_tolerance
    c.flag(ok & ((dev > tol) | (det <= 0)), "with a rotation that is not proper orthonormal", lambda r: (
        f"rotation is not proper orthonormal: max |RᵀR − I| = {dev[r]:.3g} (tolerance {tol:g}), "
        f"det = {det[r]:.4g}"))  # fmt: skip
    z = a[:, 15] + a[:, 3] * rot[:, 2, 0]
    c.fingertip(ok, z, lambda r: f"fingertip depth (t + depth·approach)_z {z[r]:.4g} m")
    c.ids(ok, a[:, 16])


# ----------------------------------------------------------------------------- formats
def _planar_v1(a: npt.NDArray[np.float64]) -> PlanarGrasps:
    u, v, d, w, h, theta, score = a.T
    return PlanarGrasps(u=u, v=v, d=d, w=w, h=h, theta=theta, score=score, source_index=np.arange(len(a)))


def _planar_v1_rows(p: PlanarGrasps) -> npt.NDArray[np.float64]:
    columns: list[Any] = [p.u, p.v, p.d, p.w, p.h, p.theta, p.score]
    return np.stack(columns, axis=1)


def _depth(depth_image: npt.ArrayLike | None) -> npt.ArrayLike:
    if depth_image is None:
        raise SubmissionError("graspnetapi-rect has no depth column: give the view's depth image (depth_image=...)")
    return depth_image


def _planar(g: PlanarGrasps | Grasps6D, camera: CameraIntrinsics) -> PlanarGrasps:
    return planar_from_grasps6d(g, camera) if isinstance(g, Grasps6D) else g


def _six(g: PlanarGrasps | Grasps6D, camera: CameraIntrinsics, delta: float) -> Grasps6D:
    return g if isinstance(g, Grasps6D) else planar_to_grasps6d(g, camera, grasp_depth=delta)


@dataclass(frozen=True)
class FormatSpec:
    """One submission format: ``(n, len(columns))`` rows of one of ``dtypes`` (any byte order).

    ``to_grasps6d(rows, camera, depth_image, grasp_depth) -> Grasps6D`` reads the format,
    ``from_grasps(PlanarGrasps | Grasps6D, camera, grasp_depth) -> rows`` writes it (both through
    :mod:`graspnet_planar.conversions`), ``check`` holds its row rules; ``needs_depth_image``: the
    conversion reads the view's depth image. The writer stores ``write_dtype``.
    """

    name: str
    columns: tuple[str, ...]
    description: str
    needs_depth_image: bool
    to_grasps6d: Callable[..., Grasps6D] = field(repr=False)
    from_grasps: Callable[..., npt.NDArray[np.float64]] = field(repr=False)
    check: Callable[[_Rows, npt.NDArray[np.float64], tuple[str, ...]], None] = field(repr=False)
    dtypes: tuple[str, ...] = ("float32", "float64")
    write_dtype: str = "float32"

    @property
    def num_columns(self) -> int:
        """C, the number of columns."""
        return len(self.columns)


_RECT = ("center_x", "center_y", "open_x", "open_y", "height", "score", "object_id")

#: The formats graspnetAPI itself scores: under a protocol with ``implausible_rows = "warn"`` their
#: implausible rows (fingertips outside the working range, absurd sizes) are warnings, scored as
#: graspnetAPI scores them. planar-v1 and dgcan-rect keep every rule a refusal.
_LENIENT_FORMATS = ("graspnet-6dof", "graspnetapi-rect")

#: The submission formats by name (``docs/submissions.md``; conversions in ``docs/conventions.md``).
FORMATS: dict[str, FormatSpec] = {
    s.name: s
    for s in (
        FormatSpec(
            "planar-v1", ("u", "v", "d", "w", "h", "theta", "score"),
            "fingertip-centre pixel (u, v), fingertip depth d (m), opening w and finger size h (px at d), θ (rad)",
            False,
            lambda a, k, depth, delta: planar_to_grasps6d(_planar_v1(a), k, grasp_depth=delta),
            lambda g, k, delta: _planar_v1_rows(_planar(g, k)),
            _check_planar,
        ),
        FormatSpec(
            "dgcan-rect", (*_RECT, "depth_mm"),
            "DGCAN rect: centre = grasp point (px), jaw end (px), height (px), depth_mm = fingertip depth (mm)",
            False,
            lambda a, k, depth, delta: grasps6d_from_dgcan_rects(a, k),
            lambda g, k, delta: planar_to_dgcan_rects(_planar(g, k), k),
            _check_dgcan_rect,
        ),
        FormatSpec(
            "graspnetapi-rect", _RECT,
            "graspnetAPI RectGraspGroup: no depth; the centre is back-projected at the depth image's reading",
            True,
            lambda a, k, depth, delta: grasps6d_from_graspnetapi_rects(a, k, depth_image=_depth(depth)),
            lambda g, k, delta: planar_to_graspnetapi_rects(_planar(g, k), k)[0],
            _check_graspnetapi_rect,
        ),
        FormatSpec(
            "graspnet-6dof", GRASPNET_ROW_COLUMNS,
            "graspnetAPI GraspGroup rows: score, width, height, depth (m), R (row-major), t (m), object_id",
            False,
            lambda a, k, depth, delta: grasps6d_from_rows(a),
            lambda g, k, delta: grasps6d_to_rows(_six(g, k, delta)),
            _check_6dof,
        ),
    )
}  # fmt: skip


def _spec(fmt: str) -> FormatSpec:
    try:
        return FORMATS[fmt]
    except KeyError:
        raise SubmissionError(f"unknown submission format {fmt!r}; expected one of {', '.join(FORMATS)}") from None


def _shape_problems(array: npt.NDArray[Any], spec: FormatSpec) -> list[str]:
    out = []
    if array.dtype.kind != "f" or array.dtype.itemsize not in (4, 8):
        out.append(f"dtype {array.dtype} is not accepted ({spec.name} takes {' or '.join(spec.dtypes)})")
    if array.ndim != 2 or array.shape[1] != spec.num_columns:
        out.append(f"shape {array.shape} is not (n, {spec.num_columns}) ({spec.name}: {', '.join(spec.columns)}; "
                   f"an empty view is a (0, {spec.num_columns}) array)")  # fmt: skip
    return out


def to_grasps6d(
    array: npt.ArrayLike,
    fmt: str,
    *,
    camera_intrinsics: CameraIntrinsics,
    depth_image: npt.ArrayLike | None = None,
    grasp_depth: float = GRASPNETAPI_GRASP_DEPTH,
) -> Grasps6D:
    """Turn a validated view into camera-frame 6-DoF grasps through :mod:`graspnet_planar.conversions`.

    planar-v1 → ``planar_to_grasps6d``; dgcan-rect, graspnetapi-rect → ``grasps6d_from_*_rects``
    (graspnetAPI's own ``to_grasp_group``: the closing axis points to the open point, δ is the
    formats' 0.02 m); graspnet-6dof → ``grasps6d_from_rows``. The input is never modified.

    Parameters
    ----------
    array : (n, C) float
        The view's rows in format ``fmt`` (a key of :data:`FORMATS`).
    fmt : str
    camera_intrinsics : CameraIntrinsics
    depth_image : (H, W) array, optional
        Raw depth (``camera_intrinsics.depth_scale`` units per metre); graspnetapi-rect needs it.
    grasp_depth : float
        δ of the planar → 6-DoF step, metres (planar-v1 only: the rect formats fix δ at 0.02 m
        and graspnet-6dof rows carry their own).

    Returns
    -------
    Grasps6D
        ``source_index`` = the submission row; the rect formats drop rows without depth or with a
        zero opening, as graspnetAPI does.
    """
    spec = _spec(fmt)
    a = np.asarray(array)
    a = a.reshape(0, spec.num_columns) if a.size == 0 else a
    if a.dtype.kind not in "fiu" or a.ndim != 2 or a.shape[1] != spec.num_columns:
        raise SubmissionError(f"{fmt} rows must be a real (n, {spec.num_columns}) array, got {a.shape} {a.dtype}")
    return spec.to_grasps6d(a.astype(np.float64), camera_intrinsics, depth_image, float(grasp_depth))


def meta_problems(meta: dict[str, Any]) -> list[str]:
    """What is wrong with a parsed ``submission.json`` (schema :data:`SCHEMA_VERSION`); empty when valid."""
    out, fmt, cam = [], meta.get("format"), meta.get("camera")
    if "schema" not in meta:
        out.append(f'missing "schema" (this toolkit reads schema {SCHEMA_VERSION})')
    elif type(meta["schema"]) is not int or meta["schema"] != SCHEMA_VERSION:
        out.append(f'"schema" is {meta["schema"]!r}; this toolkit reads schema {SCHEMA_VERSION}')
    if fmt is None:
        out.append(f'missing "format" (one of {", ".join(FORMATS)}; it is declared, never guessed)')
    elif fmt not in FORMATS:
        out.append(f'unknown "format" {fmt!r}; expected one of {", ".join(FORMATS)}')
    if cam is None:
        out.append(f'missing "camera" ({" or ".join(CAMERAS)})')
    elif cam not in CAMERAS:
        out.append(f'unknown "camera" {cam!r}; expected {" or ".join(CAMERAS)}')
    for key in ("method", "paper_url", "code_url"):
        if key in meta and not isinstance(meta[key], str):
            out.append(f'"{key}" must be a string, got {meta[key]!r}')
        elif key.endswith("_url") and key in meta and not meta[key].startswith(("http://", "https://")):
            out.append(f'"{key}" must be an http(s) URL, got {meta[key]!r}')
    if "extra_data" in meta and not isinstance(meta["extra_data"], bool):
        out.append(f'"extra_data" must be true or false, got {meta["extra_data"]!r}')
    return out


# ----------------------------------------------------------------------------- reading
class _Unreadable(Exception):
    """An entry cannot be read within the limits (becomes a Problem)."""


def _unsafe_name(name: str) -> str | None:
    parts = re.split(r"[\\/]", name.rstrip("/"))
    if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name) or ".." in parts:
        return "entry escapes the submission root (an absolute path or '..'); refused"
    if "\\" in name:
        return "entry name holds a backslash (zip names use '/'); refused"
    if any(p in ("", ".") for p in parts):
        return "entry name is not a canonical path (empty or '.' parts); refused"
    return None


class Submission:
    """A submission opened for reading from a folder or a ``.zip`` (a context manager: closes the zip).

    Opening never fails on content: unsafe or refused entries, unexpected files and a bad
    ``submission.json`` become :attr:`problems`, which :func:`validate` reports. A zip whose files
    all sit in one top-level folder (``zip -r sub.zip sub/``) reads as that folder.

    Attributes
    ----------
    path : Path
    kind : str
        ``"folder"`` or ``"zip"``.
    meta : dict
        The parsed ``submission.json`` (empty when missing or unreadable).
    limits : SubmissionLimits
    """

    def __init__(self, path: Path, limits: SubmissionLimits, archive: zipfile.ZipFile | None) -> None:
        self.path, self.limits, self._zip = path, limits, archive
        self.kind = "folder" if archive is None else "zip"
        self._problems: list[Problem] = []
        self._refused: set[str] = set()
        self._refused_all = False
        # accepted entries: name relative to the root -> (uncompressed size, zip entry or None)
        self._entries = self._scan_folder() if archive is None else self._scan_zip(archive)
        self._views: dict[tuple[int, str, int], str] = {}
        for name in sorted(self._entries):
            if m := _VIEW_NAME.fullmatch(name):
                key = (int(m[1]), m[2], int(m[3]))
                if (first := self._views.get(key)) is not None:  # cannot happen with the pattern above; kept as a rule
                    self._refuse(name, f"names the same view as {first}; refused")
                    continue
                self._views[key] = name
            elif name != META_NAME:
                self._problems.append(Problem(name, None, "unexpected file (a submission holds only submission.json "
                                                          "and scene_XXXX/<camera>/NNNN.npy files)"))  # fmt: skip
        self.meta: dict[str, Any] = {}
        self._meta_problems = self._read_meta()
        self._sha256: str | None = None

    @classmethod
    def open(cls, path: str | os.PathLike[str], *, limits: SubmissionLimits = LIMITS) -> Submission:
        """Open a submission folder or zip.

        Raises
        ------
        SubmissionError
            ``path`` is neither a folder nor a readable zip file.
        """
        p = Path(path)
        if p.is_dir():
            return cls(p, limits, None)
        if not p.is_file():
            raise SubmissionError(f"{p}: no such submission (expected a folder or a .zip file)")
        try:
            archive = zipfile.ZipFile(p)
        except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
            raise SubmissionError(f"{p}: not a readable zip file ({exc}); a submission is a folder or a .zip") from exc
        try:
            return cls(p, limits, archive)
        except BaseException:
            archive.close()
            raise

    def close(self) -> None:
        """Close the zip file (a no-op for folders)."""
        if self._zip is not None:
            self._zip.close()

    def __enter__(self) -> Submission:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Submission({str(self.path)!r}, kind={self.kind!r}, format={self.format!r}, views={len(self._views)})"

    def _refuse(self, name: str, *messages: str) -> None:
        self._problems += [Problem(name, None, m) for m in messages]
        self._refused.add(name)

    def _refuse_all(self, message: str) -> dict[str, Any]:
        self._problems.append(Problem(self.path.name, None, message))
        self._refused_all = True
        return {}

    def _scan_folder(self) -> dict[str, Any]:
        lim, entries, stack = self.limits, {}, [(self.path, "")]
        while stack:
            folder, prefix = stack.pop()
            try:
                with os.scandir(folder) as it:
                    items = sorted(it, key=lambda e: e.name)
            except OSError as exc:
                raise SubmissionError(f"{folder}: cannot list the submission folder ({exc})") from exc
            for item in items:
                rel = prefix + item.name
                if item.is_symlink():
                    self._refuse(rel, "symbolic link: links are never followed (copy the file in); refused")
                elif item.is_dir(follow_symlinks=False):
                    stack.append((Path(item.path), rel + "/"))
                elif not item.is_file(follow_symlinks=False):
                    self._refuse(rel, "not a regular file; refused")
                elif (size := item.stat(follow_symlinks=False).st_size) > lim.max_entry_bytes:
                    self._refuse(rel, f"{size:,} bytes, over the per-file limit of {lim.max_entry_bytes:,}; refused")
                else:
                    entries[rel] = (size, None)
                if len(entries) > lim.max_entries:
                    return self._refuse_all(f"more than {lim.max_entries:,} files; refused")
        total = sum(size for size, _ in entries.values())
        if total > lim.max_total_bytes:
            return self._refuse_all(f"{total:,} bytes in all, over the limit of {lim.max_total_bytes:,}; refused")
        return entries

    def _scan_zip(self, archive: zipfile.ZipFile) -> dict[str, Any]:
        """Judge every entry from the zip directory alone: nothing is decompressed here."""
        lim, infos = self.limits, archive.infolist()
        if len(infos) > lim.max_entries:
            return self._refuse_all(f"{len(infos):,} entries, over the limit of {lim.max_entries:,}; refused")
        if (total := sum(i.file_size for i in infos)) > lim.max_total_bytes:
            return self._refuse_all(f"declares {total:,} bytes uncompressed in all, over the limit of "
                                    f"{lim.max_total_bytes:,}; refused without extracting")  # fmt: skip
        unsafe = {i.filename: _unsafe_name(i.filename) for i in infos}
        names = [i.filename for i in infos if not unsafe[i.filename] and not i.is_dir()]
        tops, prefix = {n.split("/", 1)[0] for n in names}, ""
        if len(tops) == 1 and all("/" in n for n in names) and not re.fullmatch(r"scene_[0-9]{4}", top := tops.pop()):
            prefix = top + "/"  # the zip of a folder, folder name included

        def rel(info: zipfile.ZipInfo) -> str:
            return info.filename[len(prefix) :] if info.filename.startswith(prefix) else info.filename

        safe = []
        for info in infos:
            mode = info.external_attr >> 16
            if unsafe[info.filename]:
                self._refuse(info.filename, unsafe[info.filename] or "")
            elif stat.S_ISLNK(mode):
                self._refuse(rel(info), "symbolic-link entry: links are never followed; refused")
            elif not info.is_dir() and stat.S_IFMT(mode) not in (0, stat.S_IFREG):
                self._refuse(rel(info), "entry is not a regular file; refused")
            elif not info.is_dir():
                safe.append(info)
        counts, entries = Counter(rel(i) for i in safe), {}
        for info in safe:
            name, problems = rel(info), []
            if counts[name] > 1:
                problems.append(f"duplicate entry ({counts[name]} copies; readers disagree on which wins); refused")
            if info.flag_bits & 0x1:
                problems.append("encrypted entry; refused")
            if info.compress_type not in _ZIP_METHODS:
                problems.append(f"compression method {info.compress_type} is not supported (use deflate); refused")
            if info.file_size > lim.max_entry_bytes:
                problems.append(f"declares {info.file_size:,} bytes uncompressed, over the per-entry limit of "
                                f"{lim.max_entry_bytes:,}; refused without extracting")  # fmt: skip
            ratio, most = info.file_size / max(info.compress_size, 1), lim.max_compression_ratio
            if info.file_size >= lim.ratio_floor_bytes and ratio > most:
                problems.append(f"compression ratio {ratio:,.0f}:1 is over the limit of {most:g}:1 (a zip bomb?); "
                                "refused without extracting")  # fmt: skip
            if not problems:
                entries[name] = (info.file_size, info)
            elif name not in self._refused:  # one report per duplicated name
                self._refuse(name, *problems)
        return {k: v for k, v in entries.items() if k not in self._refused}

    def _read(self, name: str, limit: int) -> bytes:
        """The bytes of an accepted entry: at most its declared size, itself ≤ ``limit`` (else ``_Unreadable``)."""
        size, info = self._entries[name]
        if size > limit:
            raise _Unreadable(f"{size:,} bytes, over the limit of {limit:,}")
        try:
            if info is None:
                with os.fdopen(os.open(self.path / name, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0)), "rb") as f:
                    data = f.read(size + 1)
            else:
                with self._zip.open(info) as f:  # type: ignore[union-attr]
                    data = f.read(size + 1)
        except Exception as exc:  # a hostile archive can raise zlib, lzma, BadZipFile, OSError, ...
            raise _Unreadable(f"cannot read ({type(exc).__name__}: {exc})") from exc
        if len(data) > size:
            raise _Unreadable(f"holds more than its declared {size:,} bytes; refused")
        return data

    def _read_meta(self) -> list[str]:
        if META_NAME not in self._entries:
            if META_NAME in self._refused or self._refused_all:
                return []
            return [f'missing (it declares the format: {{"schema": {SCHEMA_VERSION}, "format": ..., "camera": ...}})']
        try:
            meta = json.loads(self._read(META_NAME, self.limits.max_meta_bytes).decode("utf-8"))
        except _Unreadable as exc:
            return [str(exc)]
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            return [f"not valid UTF-8 JSON ({exc})"]
        if not isinstance(meta, dict):
            return [f"must be a JSON object, got {type(meta).__name__}"]
        self.meta = meta
        return meta_problems(meta)

    def _load(self, name: str, spec: FormatSpec | None) -> tuple[npt.NDArray[Any] | None, list[str]]:
        """Read one view file: size, ``.npy`` header, no pickles, row cap, then dtype and shape."""
        try:
            data = self._read(name, self.limits.max_entry_bytes)
        except _Unreadable as exc:
            return None, [str(exc)]
        if data[:1] == b"\x80":
            return None, ["a pickle, not a .npy array (pickles are never loaded)"]
        buf = io.BytesIO(data)
        try:
            major, _ = np.lib.format.read_magic(buf)
            read_header = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
            shape, _, dtype = read_header(buf)
        except (ValueError, OSError, EOFError, SyntaxError) as exc:
            return None, [f"not a .npy file ({exc})"]
        if dtype.hasobject:
            return None, ["holds Python objects (a pickled object array); only float arrays are accepted, "
                          "and pickles are never loaded"]  # fmt: skip
        if shape and shape[0] > self.limits.row_cap:
            return None, [f"{shape[0]:,} rows, over the cap of {self.limits.row_cap:,} per view"]
        try:
            array = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            return None, [f"cannot load with allow_pickle=False ({exc})"]
        bad = _shape_problems(array, spec) if spec is not None else []
        return (None, bad) if bad else (array, [])

    @property
    def format(self) -> str | None:
        """The declared format, or None when ``submission.json`` is missing or names no known format."""
        fmt = self.meta.get("format")
        return fmt if isinstance(fmt, str) and fmt in FORMATS else None

    @property
    def problems(self) -> list[Problem]:
        """Problems found while opening (:func:`validate` includes them)."""
        return [*self._problems, *(Problem(META_NAME, None, m) for m in self._meta_problems)]

    def files(self) -> dict[tuple[int, str, int], str]:
        """``{(scene, camera, view): relative path}`` of every accepted view file."""
        return dict(self._views)

    def load_view(self, scene: int, camera: str, view: int) -> npt.NDArray[Any]:
        """One view's array, loaded safely (``allow_pickle=False``, size and row limits, dtype and shape).

        Raises
        ------
        SubmissionError
            No such file, or it fails those checks (the message names the file and why).
        """
        name = self._views.get((scene, camera, view))
        if name is None:
            raise SubmissionError(f"{self.path}: no file {view_path(scene, camera, view)}")
        array, problems = self._load(name, FORMATS.get(self.format or ""))
        if array is None:
            raise SubmissionError(f"{self.path}: {name}: " + "; ".join(problems))
        return array

    @property
    def sha256(self) -> str:
        """Canonical SHA-256, the same for a folder and its zip.

        The SHA-256 of the lines ``"<sha256 of the file's bytes>  <name>\\n"`` of every accepted
        file, sorted by name: what ``sha256sum`` prints for the sorted file list.
        """
        if self._sha256 is None:
            lines = []
            for name in sorted(self._entries):
                try:
                    data = self._read(name, self.limits.max_entry_bytes)
                except _Unreadable as exc:
                    raise SubmissionError(f"{self.path}: {name}: {exc}") from exc
                lines.append(f"{hashlib.sha256(data).hexdigest()}  {name}\n")
            self._sha256 = hashlib.sha256("".join(lines).encode("utf-8")).hexdigest()
        return self._sha256


# ----------------------------------------------------------------------------- validation
def _expected_views(
    dataset: GraspNetDataset | None,
    scenes: list[int],
    camera: str,
    views: dict[int, list[int]] | None,
    protocol: Protocol | None,
) -> tuple[dict[int, list[int]], dict[int, set[int]]]:
    """Views required per scene, and views that may have a file."""
    expected, allowed = {}, {}
    tilt_limit = protocol.max_view_tilt_deg if protocol is not None else None
    for scene in scenes:
        present = dataset.view_ids(scene, camera) if dataset is not None else list(range(NUM_VIEWS))
        if views is not None and scene in views:
            exp = sorted(set(views[scene]))
        elif tilt_limit is not None:
            if dataset is None:
                raise ConfigError(f"the protocol selects views by camera tilt (< {tilt_limit:g}°): give the dataset")
            tilt = camera_tilt_deg(dataset.camera_to_table(scene, camera))
            exp = [v for v in present if v < len(tilt) and tilt[v] < tilt_limit]
        else:
            exp = present
        expected[scene], allowed[scene] = exp, set(present) | set(exp)
    return expected, allowed


def validate(
    submission: Submission,
    *,
    dataset: GraspNetDataset | None = None,
    scenes: list[int],
    camera: str,
    views: dict[int, list[int]] | None = None,
    protocol: Protocol | None = None,
) -> ValidationReport:
    """Every problem of a submission at once (rules and limits: ``docs/submissions.md``).

    Parameters
    ----------
    submission : Submission
    dataset : GraspNetDataset, optional
        The GraspNet tree: view ids, ``camK`` intrinsics (image size, focal lengths) and, for
        graspnetapi-rect, depth images. Without it: views 0–255 and the preset intrinsics.
    scenes : list of int
        The evaluated scenes; each needs a file for every expected view.
    camera : str
        ``"realsense"`` or ``"kinect"``; ``submission.json`` must say the same.
    views : dict, optional
        ``{scene: [view ids]}`` required, overriding the default (every view) for those scenes.
    protocol : benchmark.protocol.Protocol, optional
        With ``max_view_tilt_deg`` (the planar track) only the views it scores are required
        (needs ``dataset``); files of the other views are still checked.

    Returns
    -------
    ValidationReport
        :class:`Problem` s sorted by file and row, with ``.views`` and ``.grasps``: the view files
        and rows that were read.
    """
    if camera not in CAMERAS:
        raise ConfigError(f"unknown camera {camera!r}; expected {' or '.join(CAMERAS)}")
    problems, lim = submission.problems, submission.limits
    if (declared := submission.meta.get("camera")) in CAMERAS and declared != camera:
        problems.append(Problem(META_NAME, None, f'"camera" is {declared!r}, but the evaluation is for {camera!r}'))
    spec = FORMATS.get(submission.format or "")
    expected, allowed = _expected_views(dataset, scenes, camera, views, protocol)
    warn = protocol is not None and protocol.implausible_rows == "warn" and submission.format in _LENIENT_FORMATS
    warnings: list[Problem] = []
    files, intrinsics = submission.files(), {}
    n_views = n_grasps = 0
    for (scene, cam, view), name in sorted(files.items()):
        if cam != camera:
            why = f"extra file: camera {cam!r}, but the evaluation is for {camera!r}"
        elif scene not in allowed:
            why = f"extra file: scene {scene} is not evaluated (scenes {format_id_ranges(scenes) or 'none'})"
        elif view not in allowed[scene]:
            why = f"extra file: scene {scene} has no view {view}"
        else:
            why = None
        if why:
            problems.append(Problem(name, None, why))
            continue
        array, messages = submission._load(name, spec)
        problems += [Problem(name, None, m) for m in messages]
        if array is None or spec is None:
            continue
        n_views, n_grasps = n_views + 1, n_grasps + len(array)
        if scene not in intrinsics:
            k = dataset.intrinsics(scene, camera) if dataset is not None else CameraIntrinsics.preset(camera)
            intrinsics[scene] = k
        depth = dataset.depth(scene, camera, view) if spec.needs_depth_image and dataset is not None else None
        rows = _Rows(name, lim, intrinsics[scene], depth, warn_implausible=warn)
        with np.errstate(all="ignore"):
            spec.check(rows, array.astype(np.float64), spec.columns)
        problems += rows.problems
        warnings += rows.warnings
    empty, n = f"(0, {spec.num_columns})" if spec else "(0, C)", lim.rows_listed
    for scene in [] if submission._refused_all else scenes:
        missing = [v for v in expected[scene] if (scene, camera, v) not in files
                   and view_path(scene, camera, v) not in submission._refused]  # fmt: skip
        problems += [Problem(view_path(scene, camera, v), None, f"missing: every expected view needs a file (no "
                             f"grasps: an empty {empty} array)") for v in missing[:n]]  # fmt: skip
        if len(missing) > n:
            problems.append(Problem(f"scene_{scene:04d}/{camera}", None, f"{len(missing) - n} more views missing "
                                    f"(the first {n} are listed): {format_id_ranges(missing[n:])}"))  # fmt: skip
    problems.sort(key=lambda p: (p.file, -1 if p.row is None else p.row, p.message))
    warnings.sort(key=lambda p: (p.file, -1 if p.row is None else p.row, p.message))
    return ValidationReport(problems, views=n_views, grasps=n_grasps, warnings=warnings)


# ----------------------------------------------------------------------------- writer
class SubmissionWriter:
    """Write a submission: views go to a temporary folder, renamed (or zipped) into place by :meth:`close`.

    Parameters
    ----------
    path : path
        The submission folder, or the ``.zip`` file.
    format : str
        A key of :data:`FORMATS`.
    camera : str
    meta : dict, optional
        More ``submission.json`` keys (``method``, ``paper_url``, ``code_url``, ``extra_data``, ...).
    as_zip : bool, optional
        Write a zip (deterministic bytes); defaults to whether ``path`` ends in ``.zip``.
    intrinsics : CameraIntrinsics, optional
        Used to encode grasp objects into rows; defaults to the camera's preset.
    grasp_depth : float
        δ when planar grasps are written as 6-DoF rows, metres.
    overwrite : bool
        Replace an existing ``path`` at close (otherwise refused up front).

    As a context manager it closes on success and leaves nothing behind on an exception.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        format: str = "planar-v1",
        *,
        camera: str,
        meta: dict[str, Any] | None = None,
        as_zip: bool | None = None,
        intrinsics: CameraIntrinsics | None = None,
        grasp_depth: float = GRASPNETAPI_GRASP_DEPTH,
        overwrite: bool = False,
    ) -> None:
        self.spec, extra = _spec(format), dict(meta or {})
        if reserved := sorted({"schema", "format", "camera"} & extra.keys()):
            raise SubmissionError(f"meta may not set {', '.join(reserved)} (the writer's own arguments)")
        self.meta = {"schema": SCHEMA_VERSION, "format": format, "camera": camera, **extra}
        if bad := meta_problems(self.meta):
            raise SubmissionError("submission.json would be invalid: " + "; ".join(bad))
        try:
            self._meta_bytes = (json.dumps(self.meta, indent=2, sort_keys=True, allow_nan=False) + "\n").encode()
        except (TypeError, ValueError) as exc:
            raise SubmissionError(f"meta is not JSON-serialisable ({exc})") from exc
        self.path, self.camera, self.overwrite = Path(path), camera, overwrite
        self.as_zip = self.path.suffix.lower() == ".zip" if as_zip is None else as_zip
        self.intrinsics, self.grasp_depth = intrinsics or CameraIntrinsics.preset(camera), float(grasp_depth)
        if self.path.exists() and not overwrite:
            raise SubmissionError(f"{self.path} exists (pass overwrite=True to replace it)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        self._tmp: Path | None = Path(tmp)
        self._written: set[tuple[int, int]] = set()

    def write_view(self, scene: int, camera: str, view: int, grasps: PlanarGrasps | Grasps6D | npt.ArrayLike, *,
                   intrinsics: CameraIntrinsics | None = None) -> str:  # fmt: skip
        """Write one view; returns its relative path.

        ``grasps``: :class:`PlanarGrasps` or :class:`Grasps6D` (encoded through
        :mod:`graspnet_planar.conversions` with ``intrinsics``; 6-DoF grasps must be top-down for
        the planar formats), or ``(n, C)`` rows already in the format. Stored as float32.
        """
        if self._tmp is None:
            raise SubmissionError(f"{self.path}: the writer is closed")
        if camera != self.camera:
            raise SubmissionError(f"this submission is for {self.camera!r}, not {camera!r}")
        if (scene, view) in self._written:
            raise SubmissionError(f"scene {scene} view {view} was already written")
        spec = self.spec
        if isinstance(grasps, (PlanarGrasps, Grasps6D)):
            rows = spec.from_grasps(grasps, intrinsics or self.intrinsics, self.grasp_depth)
        else:
            rows = np.asarray(grasps)
            rows = rows.reshape(0, spec.num_columns) if rows.size == 0 else rows
            if rows.dtype.kind not in "fiu" or rows.ndim != 2 or rows.shape[1] != spec.num_columns:
                raise SubmissionError(f"{spec.name} rows must be a real (n, {spec.num_columns}) array, got "
                                      f"{rows.shape} {rows.dtype}")  # fmt: skip
        rel = view_path(scene, camera, view)
        (self._tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        np.save(self._tmp / rel, np.asarray(rows, dtype=spec.write_dtype), allow_pickle=False)
        self._written.add((scene, view))
        return rel

    def close(self) -> Path:
        """Write ``submission.json`` and move the submission into place; returns its path."""
        if self._tmp is None:
            return self.path
        tmp, self._tmp = self._tmp, None
        try:
            (tmp / META_NAME).write_bytes(self._meta_bytes)
            if self.as_zip:
                names = sorted(p.relative_to(tmp).as_posix() for p in tmp.rglob("*") if p.is_file())
                with zipfile.ZipFile(tmp / ".partial.zip", "w") as zf:
                    for name in names:
                        info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
                        info.compress_type, info.create_system = zipfile.ZIP_DEFLATED, 3
                        info.external_attr = (stat.S_IFREG | 0o644) << 16
                        zf.writestr(info, (tmp / name).read_bytes())
            if self.overwrite and self.path.is_dir():
                shutil.rmtree(self.path)
            elif self.overwrite and self.path.exists() and not self.as_zip:
                self.path.unlink()
            os.replace(tmp / ".partial.zip" if self.as_zip else tmp, self.path)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Drop everything written so far: nothing appears at ``path``."""
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> SubmissionWriter:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
