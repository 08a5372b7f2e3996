"""Cleaning and repairing user meshes for ``synth --models``.

Real meshes are rarely as tidy as the procedural set. Two kinds of defect are handled here:

**Degenerate faces of a closed surface** (:func:`clean_closed_surface`). After duplicate vertices
are merged, a face can have a repeated vertex index (two corners welded together) or three
distinct but collinear corners (a *sliver*: zero area, typically left where an exporter closed a
T-junction, i.e. a vertex lying on the middle of a neighbour's edge). Dropping a face with a
repeated index is an edge collapse and keeps the surface closed. Dropping a sliver does not: its
long edge ``p–q`` is shared with the face on the other side, its two short edges ``p–r``, ``r–q``
with the faces on this side, and without it three edges have one face each. So a sliver is
instead removed by *flipping its long edge*: the neighbour across ``p–q`` is split at ``r`` into
two faces, which is the same surface (``r`` lies on ``p–q``) with every edge shared by exactly two
faces. A sliver that cannot be flipped (the new edge would already exist) is kept: it has no
area, but the surface stays closed.

**Open or non-manifold meshes** (:func:`repair_watertight`, ``--repair``): scans with holes, web
meshes with missing faces, fins or edges shared by three faces. They are remeshed from a signed
distance field: the unsigned distance to the input's triangles (open3d) on a grid of ``resolution``
cells along the longest side, signed by a majority vote of ray parities over ``rays`` random
directions per grid point (a point is inside when most rays cross the surface an odd number of
times — for a mesh with a hole, rays through the hole say "outside", the rest "inside", so the
vote closes holes smaller than the object's cross-section, and a cube with one side missing comes
back a cube); the zero level set is extracted by manifold3d's marching tetrahedra, which returns
a manifold by construction, then simplified within a tenth of the grid pitch (a result that
touches itself once coincident vertices are merged is retried on a shifted grid, then grown by a
fifth of a pitch). Features thinner than about one grid pitch are lost; the report says how far
the kept surface moved and how much of the input's area ended inside the result (walls of
overlapping parts) or was dropped (fins, thin walls; more than 20 % is an error).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graspnet_planar.arrays import open3d_tensor
from graspnet_planar.errors import GeometryError

__all__ = ["MeshRepairReport", "SurfaceDefects", "clean_closed_surface", "repair_watertight", "surface_defects"]

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: A face whose height over its longest edge is below this fraction of the mesh's size is a sliver.
SLIVER_RELATIVE_HEIGHT = 1e-7


@dataclass(frozen=True)
class SurfaceDefects:
    """What keeps a triangle surface from being closed.

    Attributes
    ----------
    boundary_edges : int
        Edges used by exactly one face.
    holes : int
        Connected groups of boundary edges (one per hole).
    nonmanifold_edges : int
        Edges used by three or more faces.
    """

    boundary_edges: int
    holes: int
    nonmanifold_edges: int

    @property
    def closed(self) -> bool:
        """Every edge is shared by exactly two faces."""
        return self.boundary_edges == 0 and self.nonmanifold_edges == 0

    def describe(self) -> str:
        """E.g. ``"2 boundary edges in 1 hole, 0 edges shared by more than two faces"``."""
        return (
            f"{self.boundary_edges} boundary edges in {self.holes} hole{'s' if self.holes != 1 else ''}, "
            f"{self.nonmanifold_edges} edges shared by more than two faces"
        )


def _undirected_edge_counts(faces: IntArray) -> tuple[IntArray, IntArray]:
    """(e, 2) unique undirected edges (sorted pairs) and (e,) how many faces use each."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    return unique.astype(np.int64), counts.astype(np.int64)


def surface_defects(faces: npt.ArrayLike) -> SurfaceDefects:
    """Count boundary and non-manifold edges of a triangle list.

    Parameters
    ----------
    faces : (f, 3) int
        Vertex indices (duplicate vertices merged beforehand).
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return SurfaceDefects(0, 0, 0)
    edges, counts = _undirected_edge_counts(f)
    boundary = edges[counts == 1]
    holes = 0
    if len(boundary):
        # connected components of the boundary-edge graph (union-find over its vertices)
        nodes, inverse = np.unique(boundary.ravel(), return_inverse=True)
        parent = np.arange(len(nodes))

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = int(parent[i])
            return i

        for a, b in inverse.reshape(-1, 2):
            ra, rb = find(int(a)), find(int(b))
            if ra != rb:
                parent[ra] = rb
        holes = len({find(i) for i in range(len(nodes))})
    return SurfaceDefects(len(boundary), holes, int((counts > 2).sum()))


def _merged(vertices: FloatArray, faces: IntArray) -> tuple[FloatArray, IntArray]:
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)  # geometry only: UV seams must not stop the merge
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _heights(vertices: FloatArray, faces: IntArray) -> tuple[FloatArray, IntArray]:
    """(f,) height of each face over its longest edge and (f,) which corner is opposite that edge."""
    tri = vertices[faces]
    # edge k runs from corner k to corner k+1; it is opposite corner k+2
    edge_vectors = np.roll(tri, -1, axis=1) - tri
    lengths = np.linalg.norm(edge_vectors, axis=2)
    longest = np.argmax(lengths, axis=1)
    area2 = np.linalg.norm(np.cross(edge_vectors[:, 0], edge_vectors[:, 1]), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        height = np.where(lengths.max(axis=1) > 0, area2 / lengths.max(axis=1), 0.0)
    return height, (longest + 2) % 3


def clean_closed_surface(vertices: npt.ArrayLike, faces: npt.ArrayLike) -> tuple[FloatArray, IntArray, dict[str, int]]:
    """Merge duplicate vertices and collapse degenerate faces without opening the surface.

    Parameters
    ----------
    vertices : (v, 3) float
    faces : (f, 3) int

    Returns
    -------
    vertices : (v', 3) float64
    faces : (f', 3) int64
        The same surface; faces with a repeated vertex index and repeated triangles dropped,
        slivers flipped away (see
        the module docstring). A closed input stays closed: every edge that was shared by two
        faces still is.
    stats : dict
        ``collapsed`` (faces with a repeated index dropped), ``duplicates`` (second copies of a
        triangle dropped: double-sided exports write each face twice), ``flipped`` (slivers removed by an
        edge flip), ``kept_slivers`` (zero-area faces kept because no flip was possible).
    """
    v, f = _merged(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64).reshape(-1, 3))
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    f = f[~repeated]
    # a triangle written twice (double-sided exports write each face once per side) keeps one copy
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    duplicates = len(f) - len(first)
    f = f[np.sort(first)]
    stats = {"collapsed": int(repeated.sum()), "duplicates": duplicates, "flipped": 0, "kept_slivers": 0}
    if len(f) == 0:
        return v, f, stats
    size = float(np.max(v.max(axis=0) - v.min(axis=0))) if len(v) else 0.0
    height, opposite = _heights(v, f)
    slivers = np.flatnonzero(height <= SLIVER_RELATIVE_HEIGHT * size)
    if len(slivers) == 0:
        return v, f, stats
    faces_list = [tuple(int(x) for x in row) for row in f]
    alive = [True] * len(faces_list)
    half_edges: dict[tuple[int, int], int] = {}
    for i, (a, b, c) in enumerate(faces_list):
        for edge in ((a, b), (b, c), (c, a)):
            half_edges.setdefault(edge, i)
    edges = {(min(e), max(e)) for e in half_edges}

    def is_sliver(face: tuple[int, int, int]) -> tuple[bool, int]:
        h, o = _heights(v, np.array([face], dtype=np.int64))
        return bool(h[0] <= SLIVER_RELATIVE_HEIGHT * size), int(o[0])

    work = [(int(i), int(opposite[i])) for i in slivers]
    budget = 10 * len(work) + 10
    kept: set[int] = set()
    while work and budget > 0:
        budget -= 1
        i, corner = work.pop()
        if not alive[i]:
            continue
        face = faces_list[i]
        r = face[corner]
        p, q = face[(corner + 1) % 3], face[(corner + 2) % 3]  # face i = (p, q, r) up to rotation
        j = half_edges.get((q, p))
        if j is None or j == i or not alive[j]:
            kept.add(i)
            continue
        s = next(x for x in faces_list[j] if x not in (p, q))
        if s == r or (min(r, s), max(r, s)) in edges:
            kept.add(i)
            continue
        for a, b in ((p, q), (q, r), (r, p)):
            half_edges.pop((a, b), None)
        for a, b in ((q, p), (p, s), (s, q)):
            half_edges.pop((a, b), None)
        edges.discard((min(p, q), max(p, q)))
        edges.add((min(r, s), max(r, s)))
        new_a, new_b = (r, p, s), (s, q, r)  # the neighbour (q, p, s) split at r, same winding
        faces_list[i], faces_list[j] = new_a, new_b
        for k, nf in ((i, new_a), (j, new_b)):
            a, b, c = nf
            for edge in ((a, b), (b, c), (c, a)):
                half_edges[edge] = k
            degenerate, o = is_sliver(nf)
            if degenerate:
                work.append((k, o))
            kept.discard(k)
        stats["flipped"] += 1
    # faces_list keeps its length: each flip turns the sliver and its neighbour into the two halves
    # of the neighbour, so one face of the pair is the other half, not a sliver; recount what is left
    out = np.array(faces_list, dtype=np.int64)
    h_out, _ = _heights(v, out)
    degenerate_out = h_out <= SLIVER_RELATIVE_HEIGHT * size
    stats["kept_slivers"] = int(degenerate_out.sum())
    if stats["kept_slivers"]:
        log.debug("kept %d zero-area faces that no edge flip could remove", stats["kept_slivers"])
    return v, out, stats


@dataclass(frozen=True)
class MeshRepairReport:
    """What :func:`repair_watertight` did to one mesh (lengths in metres, volumes in m³).

    Attributes
    ----------
    defects : SurfaceDefects
        The input's defects (after merging vertices and collapsing degenerate faces).
    input_volume : float or None
        Volume of the input with each hole closed by a flat fan from the hole's centroid; ``None``
        when the holes are not simple loops or the winding is inconsistent (non-manifold input).
    output_volume : float
        Volume of the watertight result.
    input_to_output : float
        Largest distance from the input surface to the result, over the input's surface samples
        that are neither deep inside it nor dropped (below): how far the kept surface moved.
    hausdorff : float
        Symmetric Hausdorff distance between input and result; it includes the new surface over
        each hole (about the hole's inradius), so it is large where a big hole was closed.
    pitch : float
        Grid pitch of the remesh.
    input_faces, output_faces : int
    outset : float
        How far the surface was grown to undo a pinch (0 on the first try).
    internal_area : float
        Share of the input's surface samples more than two pitches inside the result (the walls
        of overlapping parts, which the remesh removes); they are left out of ``input_to_output``.
    dropped_area : float
        Share of the input's surface samples more than three pitches outside the result (fins,
        walls thinner than the pitch); also left out of ``input_to_output``. Over 20 % is an error.
    pinched : bool
        The result touches itself at a vertex or an edge: closed by vertex index, but not once
        coincident vertices are merged.
    """

    defects: SurfaceDefects
    input_volume: float | None
    output_volume: float
    input_to_output: float
    hausdorff: float
    pitch: float
    input_faces: int
    output_faces: int
    outset: float = 0.0
    internal_area: float = 0.0
    dropped_area: float = 0.0
    pinched: bool = False

    @property
    def volume_change(self) -> float | None:
        """Relative volume change (output / input − 1), or ``None`` where the input has no volume."""
        if self.input_volume is None or self.input_volume <= 0:
            return None
        return self.output_volume / self.input_volume - 1.0

    def describe(self) -> str:
        """One line for the CLI."""
        change = self.volume_change
        volume = (
            f"volume {self.input_volume * 1e6:.2f} → {self.output_volume * 1e6:.2f} cm³ ({change * 100:+.1f} %)"
            if change is not None and self.input_volume is not None
            else f"volume {self.output_volume * 1e6:.2f} cm³ (input volume undefined)"
        )
        holes = f"{self.defects.holes} hole{'s' if self.defects.holes != 1 else ''} closed"
        if self.defects.nonmanifold_edges:
            holes += f", {self.defects.nonmanifold_edges} non-manifold edges removed"
        return (
            f"{holes}; {volume}; Hausdorff {self.hausdorff * 1e3:.2f} mm "
            f"(input surface moved ≤ {self.input_to_output * 1e3:.2f} mm); "
            f"{self.input_faces} → {self.output_faces} faces, grid pitch {self.pitch * 1e3:.2f} mm"
            + (f", grown by {self.outset * 1e3:.2f} mm to undo a pinch" if self.outset else "")
            + (
                f"; {self.internal_area * 100:.0f} % of the input's area was inside the result"
                if self.internal_area >= 0.005
                else ""
            )
            + (
                f"; {self.dropped_area * 100:.0f} % of it dropped (thinner than the pitch)"
                if self.dropped_area >= 0.005
                else ""
            )
            + ("; touches itself at a vertex or edge" if self.pinched else "")
        )


def _capped_volume(vertices: FloatArray, faces: IntArray) -> float | None:
    """Volume with every boundary loop closed by a fan from its centroid; None if undefined."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.fix_normals()
    f = np.asarray(mesh.faces, dtype=np.int64)
    if not mesh.is_winding_consistent:
        return None
    directed = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    keys = {(int(a), int(b)) for a, b in directed}
    boundary = [(a, b) for a, b in keys if (b, a) not in keys]
    successor: dict[int, int] = {}
    for a, b in boundary:
        if a in successor:
            return None  # two boundary edges leave one vertex: the loops are ambiguous
        successor[a] = b
    caps = []
    cap_vertices: list[npt.NDArray[np.float64]] = []
    seen: set[int] = set()
    base = len(vertices)
    for start in successor:
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        while successor.get(loop[-1], start) != start:
            nxt = successor[loop[-1]]
            if nxt in seen:
                return None
            loop.append(nxt)
            seen.add(nxt)
        centre = base + len(cap_vertices)
        cap_vertices.append(vertices[loop].mean(axis=0))
        for a in loop:
            caps.append((centre, successor[a], a))  # the reverse of each boundary half-edge
    all_v = np.vstack([vertices, np.array(cap_vertices).reshape(-1, 3)])
    all_f = np.vstack([f, np.array(caps, dtype=np.int64).reshape(-1, 3)])
    tri = all_v[all_f] - all_v.mean(axis=0)
    volume = float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)
    return abs(volume)


def _surface_samples(vertices: FloatArray, faces: IntArray, count: int, rng: np.random.Generator) -> FloatArray:
    """(count + v, 3) area-weighted points on the triangles plus every used vertex."""
    tri = vertices[faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pts = vertices[np.unique(faces)]
    if area.sum() <= 0:
        return pts
    pick = rng.choice(len(faces), size=count, p=area / area.sum())
    a, b = rng.random(count), rng.random(count)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = tri[pick]
    samples = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
    return np.vstack([samples, pts])


def _raycasting_scene(vertices: FloatArray, faces: IntArray) -> object:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        open3d_tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
        open3d_tensor(np.ascontiguousarray(faces, dtype=np.uint32)),
    )
    return scene


def _distances(scene: object, points: FloatArray) -> FloatArray:

    query = open3d_tensor(np.ascontiguousarray(points, dtype=np.float32))
    return np.asarray(scene.compute_distance(query).numpy(), dtype=np.float64)  # type: ignore[attr-defined]


def _signed_distances(scene: object, points: FloatArray) -> FloatArray:
    """Distances to a watertight scene, negative inside (parity of 3 rays)."""

    query = open3d_tensor(np.ascontiguousarray(points, dtype=np.float32))
    return np.asarray(scene.compute_signed_distance(query, nsamples=3).numpy(), dtype=np.float64)  # type: ignore[attr-defined]


def _inside_vote(scene: object, points: FloatArray, rays: int, rng: np.random.Generator) -> FloatArray:
    """(n,) fraction of ``rays`` random directions along which a point crosses the surface an odd number of times."""

    n = len(points)
    odd = np.zeros(n, dtype=np.int64)
    for _ in range(rays):
        directions = rng.normal(size=(n, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        query = np.hstack([points, directions]).astype(np.float32)
        hits = scene.count_intersections(open3d_tensor(query)).numpy()  # type: ignore[attr-defined]
        odd += np.asarray(hits, dtype=np.int64) % 2
    return odd / rays


def _regularised_inside(vote: FloatArray) -> npt.NDArray[np.bool_]:
    """Inside mask from a (nx, ny, nz) grid of inside votes, without the noise of the vote.

    Near a hole the vote is close to one half on both sides of where the surface should close,
    and its sampling noise (about ``0.5 / sqrt(rays)``) would flip single grid points, which the
    level set turns into bumps and pinches. The vote is smoothed over about one cell, then islands
    (inside components under 1 % of the largest) and small enclosed pockets are removed.
    """
    from scipy import ndimage

    inside = ndimage.gaussian_filter(vote, sigma=1.0, mode="nearest") > 0.5
    labels, count = ndimage.label(inside)
    if count > 1:
        sizes = np.bincount(labels.ravel())[1:]
        inside = np.isin(labels, 1 + np.flatnonzero(sizes >= 0.01 * sizes.max()))
    outside, count = ndimage.label(~inside)
    if count > 1:
        border = np.unique(np.concatenate([
            outside[0].ravel(), outside[-1].ravel(), outside[:, 0].ravel(), outside[:, -1].ravel(),
            outside[:, :, 0].ravel(), outside[:, :, -1].ravel(),
        ]))  # fmt: skip
        sizes = np.bincount(outside.ravel())
        pockets = [k for k in range(1, count + 1) if k not in border and sizes[k] < 0.01 * inside.sum()]
        inside |= np.isin(outside, pockets)
    return inside


def _level_set(
    scene: object,
    lo: FloatArray,
    hi: FloatArray,
    pitch: float,
    offset: float,
    level: float,
    rays: int,
    rng: np.random.Generator,
) -> tuple[FloatArray, IntArray, float, bool]:
    """Remesh on a grid starting ``offset`` pitches below ``lo``: vertices, faces, volume, pinched."""
    import manifold3d

    origin = lo - offset * pitch  # off the grid: axis-aligned input faces must not fall on grid points
    shape = np.ceil((hi + 3 * pitch - origin) / pitch).astype(np.int64) + 1
    axes = [origin[k] + pitch * np.arange(shape[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    distance = np.maximum(_distances(scene, grid), 1e-4 * pitch)  # no exact zeros: they pinch the level set
    vote = _inside_vote(scene, grid, rays, rng)
    close = np.flatnonzero(np.abs(vote - 0.5) < 0.25)
    if len(close):  # settle close votes with more rays
        more = _inside_vote(scene, grid[close], 4 * rays, rng)
        vote[close] = (vote[close] * rays + more * 4 * rays) / (5 * rays)
    inside = _regularised_inside(vote.reshape(*shape))
    field = np.where(inside.ravel(), distance, -distance).reshape(*shape)  # positive inside, as manifold3d wants
    field[0, :, :] = field[-1, :, :] = field[:, 0, :] = field[:, -1, :] = field[:, :, 0] = field[:, :, -1] = -pitch
    values = field.ravel().tolist()
    nx, ny, nz = (int(x) for x in shape)
    ox, oy, oz = (float(x) for x in origin)
    inv = 1.0 / pitch
    stride_x = ny * nz

    def sdf(x: float, y: float, z: float) -> float:  # trilinear interpolation of the grid
        fx, fy, fz = (x - ox) * inv, (y - oy) * inv, (z - oz) * inv
        i, j, k = int(fx), int(fy), int(fz)
        if i < 0 or j < 0 or k < 0 or i >= nx - 1 or j >= ny - 1 or k >= nz - 1:
            return -pitch
        tx, ty, tz = fx - i, fy - j, fz - k
        b = i * stride_x + j * nz + k
        c00 = values[b] + (values[b + 1] - values[b]) * tz
        c01 = values[b + nz] + (values[b + nz + 1] - values[b + nz]) * tz
        b += stride_x
        c10 = values[b] + (values[b + 1] - values[b]) * tz
        c11 = values[b + nz] + (values[b + nz + 1] - values[b + nz]) * tz
        c0 = c00 + (c01 - c00) * ty
        c1 = c10 + (c11 - c10) * ty
        return c0 + (c1 - c0) * tx

    bounds = [*(origin + pitch), *(origin + pitch * (shape - 2))]
    solid = manifold3d.Manifold.level_set(sdf, [float(b) for b in bounds], pitch, level)
    solid = solid.simplify(pitch * 0.1)
    if solid.is_empty() or solid.volume() <= 0:
        raise GeometryError(
            f"nothing encloses a volume at a grid pitch of {pitch * 1e3:.2f} mm (a flat sheet or an open patch, "
            "or parts thinner than the pitch: a higher --repair-resolution keeps thinner parts)"
        )
    mesh = solid.to_mesh64()
    out_v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    out_f = np.asarray(mesh.tri_verts, dtype=np.int64)
    merged_v, merged_f = _merged(out_v, out_f)
    if len(merged_f) != len(out_f) or not surface_defects(merged_f).closed:
        # manifold3d's result is closed by index; it must stay closed once coincident vertices are
        # merged, as every later reader of the file does
        log.debug("remesh pinched at offset %.2f, level %.3g", offset, level)
        return out_v, out_f, float(solid.volume()), True
    return merged_v, merged_f, float(solid.volume()), False


def repair_watertight(
    vertices: npt.ArrayLike,
    faces: npt.ArrayLike,
    *,
    resolution: int = 64,
    rays: int = 15,
    seed: int = 0,
) -> tuple[FloatArray, IntArray, MeshRepairReport]:
    """A watertight remesh of an open or non-manifold surface (see the module docstring).

    Parameters
    ----------
    vertices : (v, 3) float
        Metres.
    faces : (f, 3) int
    resolution : int
        Grid cells along the longest side of the bounding box; the pitch is ``size / resolution``.
    rays : int
        Random ray directions per grid point for the inside vote (more are cast where the vote is
        close).
    seed : int
        Seeds the ray directions and the surface samples of the Hausdorff estimate.

    Returns
    -------
    vertices : (v', 3) float64
    faces : (f', 3) int64
        A closed, consistently wound surface (every edge shared by exactly two faces).
    report : MeshRepairReport

    Raises
    ------
    GeometryError
        When nothing encloses a volume at this resolution (a flat sheet, a single open patch).
    """
    v, f, _ = clean_closed_surface(vertices, faces)
    if len(f) == 0:
        raise GeometryError("the mesh holds no faces with distinct corners")
    defects = surface_defects(f)
    rng = np.random.default_rng(seed)
    lo, hi = v[np.unique(f)].min(axis=0), v[np.unique(f)].max(axis=0)
    size = float(np.max(hi - lo))
    if not size > 0:
        raise GeometryError("the mesh has no extent")
    pitch = size / resolution
    scene = _raycasting_scene(v, f)
    # a pinch (two parts of the result meeting at a vertex or an edge, as where two lobes of the
    # input touch) is retried on a shifted grid, then with the surface grown by a fifth of a pitch
    attempts = ((3.37, 0.0), (3.71, 0.0), (3.37, -0.2 * pitch))
    for offset, level in attempts:
        out_v, out_f, output_volume, pinched = _level_set(scene, lo, hi, pitch, offset, level, rays, rng)
        if not pinched:
            break
    # still pinched: closed by index (every reader in this toolkit keeps the indices), said in the report
    out_scene = _raycasting_scene(out_v, out_f)
    samples_in = _surface_samples(v, f, 20000, rng)
    signed_in = _signed_distances(out_scene, samples_in)  # negative inside the (watertight) result
    internal = signed_in < -2 * pitch  # input surface deep inside the result: walls of overlapping parts
    dropped = signed_in > 3 * pitch  # input surface far outside it: fins and walls thinner than the pitch
    kept = np.abs(signed_in[~internal & ~dropped])
    input_to_output = float(kept.max()) if len(kept) else 0.0
    if dropped.mean() > 0.2:
        raise GeometryError(
            f"the remesh at a grid pitch of {pitch * 1e3:.2f} mm loses {dropped.mean() * 100:.0f} % of the object's "
            "surface (parts thinner than the pitch); a higher --repair-resolution keeps thinner parts"
        )
    samples_out = _surface_samples(out_v, out_f, 20000, rng)
    output_to_input = float(_distances(scene, samples_out).max())
    report = MeshRepairReport(
        defects=defects,
        input_volume=_capped_volume(v, f) if defects.nonmanifold_edges == 0 else None,
        output_volume=output_volume,
        input_to_output=input_to_output,
        hausdorff=max(float(np.abs(signed_in).max()), output_to_input),
        pitch=pitch,
        input_faces=len(f),
        output_faces=len(out_f),
        outset=max(0.0, -level),
        internal_area=float(internal.mean()),
        dropped_area=float(dropped.mean()),
        pinched=pinched,
    )
    log.info("repaired mesh: %s", report.describe())
    return out_v, out_f, report
