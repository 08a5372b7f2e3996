"""User meshes for ``synth --models``: degenerate faces of closed meshes, ``--repair`` of open ones."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from graspnet_planar import SourceDataError
from graspnet_planar.cli import main
from graspnet_planar.synth.meshes import SurfaceDefects, clean_closed_surface, surface_defects
from graspnet_planar.synth.objects import load_mesh_folder

SIDE = 0.05  # the test cube, metres
RESOLUTION = 32  # repair grid for the tests (pitch 1.6 mm on the cube): coarse, to keep them fast


def edge_face_counts(faces) -> Counter:
    """Slow reference: how many faces use each undirected edge, after merging vertices by position."""
    counts: Counter = Counter()
    for a, b, c in faces:
        for e in ((a, b), (b, c), (c, a)):
            counts[tuple(sorted((int(e[0]), int(e[1]))))] += 1
    return counts


def assert_closed(vertices, faces) -> None:
    """Every edge shared by exactly two faces once coincident vertices are merged, no zero-area face."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.merge_vertices()
    counts = edge_face_counts(mesh.faces)
    assert set(counts.values()) == {2}, Counter(counts.values())
    assert mesh.is_winding_consistent
    assert mesh.area_faces.min() > 0


def cube_with_sliver(*, weld: bool = False) -> trimesh.Trimesh:
    """A closed cube whose edge A–C carries a vertex B at its middle (a T-junction), closed by the
    zero-area face (A, C, B) — how exporters often leave box meshes. ``weld`` puts B on A instead, so
    merging vertices makes faces with a repeated index."""
    box = trimesh.creation.box(extents=(SIDE, SIDE, SIDE))
    v, f = box.vertices.copy(), box.faces.copy()
    a, c, d = (int(x) for x in f[0])  # face (a, c, d) holds the half-edge a → c
    b = len(v)
    v = np.vstack([v, v[a] if weld else (v[a] + v[c]) / 2])
    f = np.vstack([f[1:], [[a, b, d], [b, c, d], [a, c, b]]])
    mesh = trimesh.Trimesh(v, f, process=False)
    assert set(edge_face_counts(mesh.faces).values()) == {2}  # closed as written
    return mesh


def cube_missing(n_faces: int) -> trimesh.Trimesh:
    """The cube without its last ``n_faces`` triangles (2 = one whole side)."""
    mesh = trimesh.creation.box(extents=(SIDE, SIDE, SIDE))
    mesh.update_faces(np.arange(len(mesh.faces) - n_faces))
    mesh.remove_unreferenced_vertices()
    return mesh


def folder_with(tmp_path, name: str, mesh: trimesh.Trimesh):
    folder = tmp_path / "models"
    folder.mkdir()
    mesh.export(folder / name)
    return folder


def test_sliver_is_flipped_away_and_the_cube_stays_closed():
    mesh = cube_with_sliver()
    assert (mesh.area_faces == 0).sum() == 1
    v, f, stats = clean_closed_surface(mesh.vertices, mesh.faces)
    assert stats == {"collapsed": 0, "duplicates": 0, "flipped": 1, "kept_slivers": 0}
    assert_closed(v, f)
    assert len(f) == 14  # as written: the sliver and its neighbour became the two halves of the neighbour
    assert trimesh.Trimesh(v, f, process=False).volume == pytest.approx(SIDE**3, rel=1e-12)


def test_welded_corner_is_collapsed():
    mesh = cube_with_sliver(weld=True)
    v, f, stats = clean_closed_surface(mesh.vertices, mesh.faces)
    assert stats["collapsed"] == 2 and stats["kept_slivers"] == 0
    assert_closed(v, f)


def test_surface_defects_against_the_slow_count():
    fin = trimesh.creation.box(extents=(SIDE, SIDE, SIDE))
    a, b = (int(x) for x in fin.faces[0][:2])
    fin = trimesh.Trimesh(
        np.vstack([fin.vertices, [[0.0, 0.0, 0.1]]]), np.vstack([fin.faces, [[a, b, 8]]]), process=False
    )  # a fin on one edge: that edge has three faces, the fin's other two edges one each
    for mesh, holes in ((cube_missing(1), 1), (cube_missing(2), 1), (fin, 1), (cube_with_sliver(), 0)):
        counts = Counter(edge_face_counts(mesh.faces).values())
        defects = surface_defects(mesh.faces)
        assert defects.boundary_edges == counts[1]
        assert defects.nonmanifold_edges == sum(n for k, n in counts.items() if k > 2)
        assert defects.holes == holes
    two_holes = trimesh.creation.box(extents=(SIDE, SIDE, SIDE))
    plus_x, minus_x = (
        np.flatnonzero(two_holes.face_normals[:, 0] > 0.5)[0],
        np.flatnonzero(two_holes.face_normals[:, 0] < -0.5)[0],
    )
    two_holes.update_faces([i for i in range(12) if i not in (plus_x, minus_x)])  # on opposite sides
    assert surface_defects(two_holes.faces) == SurfaceDefects(boundary_edges=6, holes=2, nonmanifold_edges=0)


@pytest.mark.parametrize("ext", [".obj", ".ply", ".stl"])
def test_loader_accepts_a_closed_cube_with_a_sliver_face(tmp_path, ext):
    folder = folder_with(tmp_path, "box" + ext, cube_with_sliver())
    (obj,) = load_mesh_folder(folder)
    assert_closed(obj.vertices, obj.faces)
    assert trimesh.Trimesh(obj.vertices, obj.faces, process=False).volume == pytest.approx(SIDE**3, rel=1e-6)
    assert obj.repair is None


def test_loader_accepts_a_textured_cube_split_at_uv_seams(tmp_path):
    box = trimesh.creation.box(extents=(SIDE, SIDE, SIDE))
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in box.vertices]
    lines += [
        f"vt {u:.3f} {w:.3f}" for k in range(len(box.faces)) for u, w in ((k / 12, 0), ((k + 1) / 12, 0), (k / 12, 1))
    ]
    lines += [
        "f " + " ".join(f"{v + 1}/{3 * k + j + 1}" for j, v in enumerate(face)) for k, face in enumerate(box.faces)
    ]
    folder = tmp_path / "models"
    folder.mkdir()
    (folder / "textured.obj").write_text("\n".join(lines) + "\n")
    loaded = trimesh.load(folder / "textured.obj", force="mesh", process=True)
    assert not loaded.is_watertight  # trimesh keeps the corners of different UVs apart
    (obj,) = load_mesh_folder(folder)
    assert_closed(obj.vertices, obj.faces)
    assert trimesh.Trimesh(obj.vertices, obj.faces, process=False).volume == pytest.approx(SIDE**3, rel=1e-5)


def test_loader_accepts_a_double_sided_cube(tmp_path):
    box = trimesh.creation.box(extents=(SIDE, SIDE, SIDE))  # each face written twice, once per side
    two_sided = trimesh.Trimesh(box.vertices, np.vstack([box.faces, box.faces[:, ::-1]]), process=False)
    assert surface_defects(two_sided.faces).nonmanifold_edges == 18
    (obj,) = load_mesh_folder(folder_with(tmp_path, "cube.obj", two_sided))
    assert_closed(obj.vertices, obj.faces)
    assert trimesh.Trimesh(obj.vertices, obj.faces, process=False).volume == pytest.approx(SIDE**3, rel=1e-9)


@pytest.mark.parametrize("missing", [1, 2], ids=["one-triangle", "one-side"])
def test_open_cube_is_refused_without_repair_and_closed_with_it(tmp_path, missing):
    folder = folder_with(tmp_path, "b_open.obj", cube_missing(missing))
    with pytest.raises(SourceDataError, match=r"b_open\.obj: mesh is not watertight \(.*1 hole.*--repair"):
        load_mesh_folder(folder)
    (obj,) = load_mesh_folder(folder, repair=True, repair_resolution=RESOLUTION)
    assert_closed(obj.vertices, obj.faces)
    volume = trimesh.Trimesh(obj.vertices, obj.faces, process=False).volume
    assert volume == pytest.approx(SIDE**3, rel=0.03)
    np.testing.assert_allclose(obj.extents, SIDE, atol=2 * SIDE / RESOLUTION)
    report = obj.repair
    assert report is not None
    assert report.defects.holes == 1 and report.defects.boundary_edges in (3, 4)
    assert report.input_volume == pytest.approx(SIDE**3, rel=1e-9)  # the flat cap closes a planar hole exactly
    assert report.output_volume == pytest.approx(volume, rel=1e-6)
    assert report.volume_change == pytest.approx(volume / SIDE**3 - 1, abs=1e-6)
    # the kept surface moves by less than two grid pitches (the remesh rounds the cube's edges)
    assert report.pitch == pytest.approx(SIDE / RESOLUTION)
    assert 0 < report.input_to_output < 2 * report.pitch
    # the symmetric distance adds the new surface over the hole: about the hole's inradius
    inradius = SIDE / 2 if missing == 2 else SIDE * (2 - np.sqrt(2)) / 2
    assert report.hausdorff == pytest.approx(inradius, abs=2 * report.pitch)


def test_non_manifold_fin_is_refused_without_repair_and_removed_with_it(tmp_path):
    box = trimesh.creation.box(extents=(SIDE, SIDE, SIDE))
    a, b = (int(x) for x in box.faces[0][:2])
    fin = trimesh.Trimesh(
        np.vstack([box.vertices, (box.vertices[a] + box.vertices[b]) / 2 + [0.0, 0.0, 0.03]]),
        np.vstack([box.faces, [[a, b, 8]]]),
        process=False,
    )
    folder = folder_with(tmp_path, "fin.ply", fin)
    with pytest.raises(SourceDataError, match=r"fin\.ply: mesh is not watertight .*1 edges shared by more .*--repair"):
        load_mesh_folder(folder)
    (obj,) = load_mesh_folder(folder, repair=True, repair_resolution=RESOLUTION)
    assert_closed(obj.vertices, obj.faces)
    assert trimesh.Trimesh(obj.vertices, obj.faces, process=False).volume == pytest.approx(SIDE**3, rel=0.03)
    report = obj.repair
    assert report is not None and report.defects.nonmanifold_edges == 1 and report.input_volume is None
    assert 0 < report.dropped_area < 0.2  # the zero-thickness fin is gone
    np.testing.assert_allclose(obj.extents, SIDE, atol=2 * report.pitch)  # the fin stood 3 cm out of the cube
    assert "dropped (thinner than the pitch)" in report.describe()


def test_a_flat_sheet_cannot_be_repaired(tmp_path):
    sheet = trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]], [[0, 1, 2], [0, 2, 3]])
    folder = folder_with(tmp_path, "sheet.obj", sheet)
    with pytest.raises(SourceDataError, match=r"sheet\.obj: mesh is not watertight.*--repair"):
        load_mesh_folder(folder)
    with pytest.raises(
        SourceDataError,
        match=r"sheet\.obj: mesh is open and cannot be repaired: nothing encloses a volume at a grid pitch",
    ):
        load_mesh_folder(folder, repair=True, repair_resolution=RESOLUTION)


def test_synth_cli_refuses_an_open_mesh_and_repairs_it_with_a_report(tmp_path):
    folder = tmp_path / "models"
    folder.mkdir()
    cube_missing(2).export(folder / "b_open.obj")
    base = ["synth", str(tmp_path / "out"), "--models", str(folder), "--views", "1", "--objects-per-scene", "1",
            "--label-density", "tiny", "--camera", "kinect", "--no-noise"]  # fmt: skip
    refused = CliRunner().invoke(main, base)
    assert refused.exit_code == 2
    assert "b_open.obj: mesh is not watertight" in refused.output and "--repair" in refused.output
    done = CliRunner().invoke(main, [*base, "--repair", "--repair-resolution", str(RESOLUTION)])
    assert done.exit_code == 0, done.output
    (report,) = [line for line in done.output.splitlines() if line.startswith("b_open: ")]
    assert "1 hole closed; volume 125.00 → " in report and "Hausdorff" in report and "mm" in report
    assert "wrote " in done.output and "1 objects" in done.output
    written = trimesh.load(tmp_path / "out" / "models" / "000" / "textured.obj", force="mesh")
    assert written.is_watertight
    assert written.volume == pytest.approx(SIDE**3, rel=0.03)
