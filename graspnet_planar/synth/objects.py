"""Objects for synthetic datasets: a built-in procedural set, or user meshes.

Every object is a watertight triangle mesh in metres, centred on its bounding-box centre. The
procedural set covers the shapes household objects are made of — boxes, cylinders, capsules,
cones, ellipsoids, random convex hulls — plus non-convex ones (mugs, L-brackets, bowls), with
sizes between 3 and 20 cm. Object ``i`` of a seed is always the same shape.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import GeometryError, SourceDataError
from graspnet_planar.synth.meshes import MeshRepairReport, clean_closed_surface, repair_watertight, surface_defects

__all__ = ["MODEL_EXTENSIONS", "SynthObject", "load_mesh_folder", "procedural_objects", "tessellate"]

log = logging.getLogger(__name__)

#: Mesh files ``--models DIR`` accepts.
MODEL_EXTENSIONS = (".obj", ".stl", ".ply")

#: Shape families of the procedural set, in the order object ids cycle through them.
FAMILIES = ("box", "cylinder", "mug", "ellipsoid", "capsule", "cone", "hull", "l_bracket", "bowl", "flat_box")


@dataclass(frozen=True, eq=False)
class SynthObject:
    """A model for a synthetic dataset.

    Attributes
    ----------
    name : str
        Human-readable description (family and size).
    vertices : (v, 3) float64
        Object frame (bounding-box centred), metres.
    faces : (f, 3) int64
        Watertight, outward-wound triangles.
    color : (3,) float64
        Base colour in [0, 1] for rendering.
    repair : MeshRepairReport or None
        What ``--repair`` did to a user mesh that was open or non-manifold; ``None`` otherwise.
    """

    name: str
    vertices: npt.NDArray[np.float64]
    faces: npt.NDArray[np.int64]
    color: npt.NDArray[np.float64]
    repair: MeshRepairReport | None = None

    @property
    def extents(self) -> npt.NDArray[np.float64]:
        """(3,) bounding-box size, metres."""
        return self.vertices.max(axis=0) - self.vertices.min(axis=0)


def _trimesh() -> Any:
    import trimesh

    return trimesh


def _finish(name: str, mesh: Any, color: npt.NDArray[np.float64]) -> SynthObject:
    mesh.merge_vertices()
    mesh.fix_normals()
    if not mesh.is_watertight:
        raise GeometryError(f"procedural object {name!r} is not watertight")
    lo, hi = mesh.bounds
    mesh.apply_translation(-(lo + hi) / 2.0)
    return SynthObject(name, np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64), color)


def _make(family: str, rng: np.random.Generator) -> tuple[str, Any]:
    tm = _trimesh()
    u = rng.uniform
    if family == "box":
        ext = np.sort(u([0.03, 0.04, 0.05], [0.08, 0.12, 0.18]))
        return f"box {ext[0] * 100:.0f}x{ext[1] * 100:.0f}x{ext[2] * 100:.0f} cm", tm.creation.box(extents=ext)
    if family == "flat_box":
        ext = np.array([u(0.08, 0.2), u(0.06, 0.14), u(0.03, 0.05)])
        return f"flat box {ext[0] * 100:.0f}x{ext[1] * 100:.0f}x{ext[2] * 100:.0f} cm", tm.creation.box(extents=ext)
    if family == "cylinder":
        r, h = u(0.015, 0.045), u(0.04, 0.2)
        return f"cylinder r{r * 100:.1f} h{h * 100:.0f} cm", tm.creation.cylinder(radius=r, height=h, sections=48)
    if family == "capsule":
        r, h = u(0.015, 0.035), u(0.02, 0.12)
        return f"capsule r{r * 100:.1f} l{(h + 2 * r) * 100:.0f} cm", tm.creation.capsule(
            radius=r, height=h, count=[24, 24]
        )
    if family == "cone":
        r, h = u(0.02, 0.05), u(0.04, 0.15)
        return f"cone r{r * 100:.1f} h{h * 100:.0f} cm", tm.creation.cone(radius=r, height=h, sections=48)
    if family == "ellipsoid":
        axes = u([0.015, 0.015, 0.015], [0.06, 0.05, 0.04])
        mesh = tm.creation.icosphere(subdivisions=3, radius=1.0)
        mesh.apply_scale(axes)
        return f"ellipsoid {axes[0] * 200:.0f}x{axes[1] * 200:.0f}x{axes[2] * 200:.0f} cm", mesh
    if family == "hull":
        scale = u([0.015, 0.015, 0.015], [0.07, 0.05, 0.04])
        mesh = tm.convex.convex_hull(rng.uniform(-1.0, 1.0, size=(24, 3)) * scale)
        return f"convex hull {2 * scale.max() * 100:.0f} cm", mesh
    if family == "mug":
        r, h = u(0.03, 0.045), u(0.07, 0.11)
        wall = u(0.004, 0.007)
        outer = tm.creation.cylinder(radius=r, height=h, sections=48)
        inner = tm.creation.cylinder(radius=r - wall, height=h, sections=48)
        inner.apply_translation([0, 0, wall + 1e-4])
        handle = tm.creation.torus(major_radius=h * 0.28, minor_radius=wall * 1.2, major_sections=32, minor_sections=12)
        handle.apply_transform(tm.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
        handle.apply_translation([r + h * 0.12, 0, 0])
        mesh = outer.difference(inner).union(handle)
        return f"mug r{r * 100:.1f} h{h * 100:.0f} cm", mesh
    if family == "bowl":
        r = u(0.04, 0.08)
        outer = tm.creation.icosphere(subdivisions=3, radius=r)
        inner = tm.creation.icosphere(subdivisions=3, radius=r * 0.88)
        cut = tm.creation.box(extents=(3 * r, 3 * r, 2 * r))
        cut.apply_translation([0, 0, r * 0.95])
        shell = outer.difference(inner).difference(cut)
        return f"bowl r{r * 100:.0f} cm", shell
    if family == "l_bracket":
        a, b, t, w = u(0.06, 0.14), u(0.04, 0.1), u(0.008, 0.02), u(0.03, 0.06)
        leg1 = tm.creation.box(extents=(a, w, t))
        leg1.apply_translation([a / 2, 0, t / 2])
        leg2 = tm.creation.box(extents=(t, w, b))
        leg2.apply_translation([t / 2, 0, b / 2])
        return f"L-bracket {a * 100:.0f}x{b * 100:.0f} cm", leg1.union(leg2)
    raise GeometryError(f"unknown shape family {family!r}; expected one of {FAMILIES}")


def procedural_objects(count: int, seed: int = 0) -> list[SynthObject]:
    """The first ``count`` objects of the procedural set for ``seed``.

    Families cycle in :data:`FAMILIES` order; sizes and proportions are drawn per object from a
    generator seeded by ``(seed, object index)``, so object ``i`` does not depend on ``count``.
    """
    out = []
    for i in range(count):
        rng = np.random.default_rng([seed, i])
        name, mesh = _make(FAMILIES[i % len(FAMILIES)], rng)
        color = rng.uniform(0.15, 0.95, 3)
        out.append(_finish(name, mesh, color))
    return out


def load_mesh_folder(
    folder: str | os.PathLike[str],
    *,
    scale: float | None = None,
    repair: bool = False,
    repair_resolution: int = 64,
) -> list[SynthObject]:
    """User meshes (``.obj``, ``.stl``, ``.ply``) from a folder, sorted by file name.

    Each mesh is validated (triangles, finite, at most 0.5 m after scaling) and centred on its
    bounding-box centre. Duplicate vertices are merged (by position only, so UV seams do not
    count as holes) and degenerate faces collapsed without opening the surface
    (:func:`~graspnet_planar.synth.meshes.clean_closed_surface`); the result must then be closed,
    every edge shared by exactly two faces. With ``repair``, an open or non-manifold mesh is
    replaced by a watertight remesh (:func:`~graspnet_planar.synth.meshes.repair_watertight`,
    ``repair_resolution`` grid cells along its longest side) and the object carries the
    :class:`~graspnet_planar.synth.meshes.MeshRepairReport`. Units are taken as metres; ``scale``
    multiplies coordinates (e.g. 0.001 for millimetre files) — meshes are never rescaled silently.

    Raises
    ------
    SourceDataError
        Naming the file and what is wrong with it (an open mesh without ``repair`` says to pass
        ``--repair``; a mesh the repair cannot close says why).
    """
    tm = _trimesh()
    root = Path(folder)
    if not root.is_dir():
        raise SourceDataError(f"{root}: models folder does not exist")
    files = sorted(p for p in root.iterdir() if p.suffix.lower() in MODEL_EXTENSIONS)
    if not files:
        raise SourceDataError(f"{root}: no {'/'.join(MODEL_EXTENSIONS)} meshes found")
    out = []
    for i, path in enumerate(files):
        try:
            loaded = tm.load(path, force="mesh", process=False)
        except Exception as exc:  # trimesh raises many types on bad files
            raise SourceDataError(f"{path}: cannot read mesh ({exc})") from exc
        if not isinstance(loaded, tm.Trimesh) or len(loaded.faces) == 0:
            raise SourceDataError(f"{path}: holds no triangles")
        vertices = np.asarray(loaded.vertices, dtype=np.float64)
        if not np.all(np.isfinite(vertices)):
            raise SourceDataError(f"{path}: vertices hold NaN or infinity")
        if scale is not None:
            vertices = vertices * float(scale)
        vertices, faces, cleaned = clean_closed_surface(vertices, np.asarray(loaded.faces, dtype=np.int64))
        if len(faces) == 0:
            raise SourceDataError(f"{path}: holds no triangles with three distinct corners")
        used = vertices[np.unique(faces)]
        size = float(np.max(used.max(axis=0) - used.min(axis=0)))
        if not 0.005 <= size <= 0.5:
            raise SourceDataError(
                f"{path}: largest extent {size:.4g} m is outside 0.005–0.5 m; pass --scale (0.001 for millimetres)"
            )
        if cleaned["collapsed"] or cleaned["duplicates"] or cleaned["flipped"]:
            log.info(
                "%s: %d degenerate faces collapsed, %d repeated triangles dropped, %d slivers flipped away",
                path, cleaned["collapsed"], cleaned["duplicates"], cleaned["flipped"],
            )  # fmt: skip
        defects = surface_defects(faces)
        report = None
        if not defects.closed:
            if not repair:
                raise SourceDataError(
                    f"{path}: mesh is not watertight ({defects.describe()}); force closure and collision "
                    "labels need a closed surface; pass --repair to close it with a watertight remesh"
                )
            try:
                vertices, faces, report = repair_watertight(vertices, faces, resolution=repair_resolution, seed=i)
            except GeometryError as exc:
                raise SourceDataError(f"{path}: mesh is open and cannot be repaired: {exc}") from exc
        mesh = tm.Trimesh(vertices, faces, process=False)
        mesh.remove_unreferenced_vertices()
        mesh.fix_normals()
        if not (mesh.is_winding_consistent and mesh.volume > 0):
            raise SourceDataError(
                f"{path}: the closed surface cannot be wound consistently (non-orientable)"
                + ("" if repair else "; pass --repair to remesh it")
            )
        color = np.random.default_rng([7, i]).uniform(0.15, 0.95, 3)
        lo, hi = mesh.bounds
        mesh.apply_translation(-(lo + hi) / 2.0)
        out.append(
            SynthObject(
                path.stem,
                np.asarray(mesh.vertices, dtype=np.float64),
                np.asarray(mesh.faces, dtype=np.int64),
                color,
                repair=report,
            )
        )
    return out


def tessellate(obj: SynthObject, max_edge: float = 0.003) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """The object's surface with no edge longer than ``max_edge`` metres.

    GraspNet's ``nontextured.ply`` vertices serve as the model point cloud of the evaluation
    (voxelised to 8 mm), so the written models must have vertices every few millimetres.
    """
    tm = _trimesh()
    v, f = tm.remesh.subdivide_to_size(obj.vertices, obj.faces, max_edge=max_edge)
    mesh = tm.Trimesh(v, f, process=True)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
