"""Tests of the SDF grid, its file format, and the vectorised dex-net contact finder.

The vectorised finder is checked against ``DexNetReference``, a slow scalar walk written here
step by step after graspnetAPI's dex-net code (``ParallelJawPtGrasp3D.close_fingers`` /
``find_contact``, ``Sdf3D`` interpolation and ``surface_normal``, ``Contact3D`` normal flip,
``PointGraspMetrics3D.force_closure`` and graspnetAPI's ``get_grasp_score`` walk), and against
hand-computed boxes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspnet_planar.errors import GeometryError, GraspArrayError, NonFiniteError, SourceDataError
from graspnet_planar.scoring import sdf as sdf_module
from graspnet_planar.scoring.contacts import (
    JawContacts,
    critical_friction,
    friction_cone_angles,
    friction_grid_score,
)
from graspnet_planar.scoring.sdf import SdfContactFinder, SignedDistanceField, StackedSdfContactFinder

trimesh = pytest.importorskip("trimesh")
pytest.importorskip("open3d")

MU_LIST = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)


# ---------------------------------------------------------------------- helpers
def sdfgen_rounding(sdf: SignedDistanceField) -> SignedDistanceField:
    """The SDF as SDFGen's text output stores it: 6 significant digits (C++ stream default)."""
    flat = [float(f"{v:.6g}") for v in sdf.values.ravel().tolist()]
    return SignedDistanceField(np.array(flat).reshape(sdf.values.shape), sdf.origin, sdf.resolution)


def with_quantisation_noise(sdf: SignedDistanceField, seed: int, scale: float = 1e-7) -> SignedDistanceField:
    """Seeded node noise of ~1e-7 m, like the float32 / 6-digit noise of real SDFGen grids.

    An analytic box's SDF is exactly linear inside a face's region; dex-net's quadratic fit then
    has ``|w0| < 1e-10`` and finds no contact there, so a box needs this noise to be grasped.
    """
    rng = np.random.default_rng(seed)
    return SignedDistanceField(sdf.values + rng.normal(scale=scale, size=sdf.values.shape), sdf.origin, sdf.resolution)


def f32(x):
    return np.asarray(x, dtype=np.float64).astype(np.float32).astype(np.float64)


class DexNetReference:
    """Scalar, loop-by-loop re-statement of dex-net's contact search and force-closure score."""

    def __init__(self, sdf: SignedDistanceField):
        self.data = np.array(sdf.values)
        self.dims = np.array(sdf.values.shape)
        self.origin = np.array(sdf.origin)
        self.res = sdf.resolution
        self.inv = 1.0 / self.res
        self.thresh = self.res * math.sqrt(2) / 2
        self.surface = np.argwhere(np.abs(self.data) < self.thresh)

    # frames (autolab_core casts to float32 first)
    def to_grid(self, p):
        return self.inv * f32(p) + (-self.inv * self.origin)

    def to_obj(self, g):
        return self.res * f32(g) + self.origin

    def value(self, g):
        g = np.asarray(g, dtype=np.float64)
        if np.any(g < 0) or np.any(g >= self.dims):
            # nearest surface node by grid distance (dex-net uses a random subset of them)
            k = int(np.argmin(np.linalg.norm(self.surface - g, axis=1)))
            node = self.surface[k]
            gap = self.to_obj(node.astype(np.float64)) - self.to_obj(g)
            return float(np.linalg.norm(gap) + self.data[node[0], node[1], node[2]])
        c = np.array([max(0.0, min(g[i], self.dims[i] - 1)) for i in range(3)])
        low = np.floor(c)
        total = 0.0
        for corner in ((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1), (1, 1, 1)):
            node = (low + np.array(corner)).astype(int)
            weight = 1.0
            for i in range(3):
                weight = weight * (1.0 - abs(node[i] - c[i]))
            inside = all(0 <= node[i] < self.dims[i] for i in range(3))
            v = self.data[node[0], node[1], node[2]] if inside else 0.0
            total = total + weight * v
        return total

    def zero_crossing(self, x1, y1, x2, y2, x3, y3):
        v = (x2 - x1) / np.linalg.norm(x2 - x1)
        j = int(np.flatnonzero(v != 0)[0])
        t2 = (x2 - x1)[j] / v[j]
        t3 = (x3 - x1)[j] / v[j]
        w = np.linalg.solve(np.array([[0.0, 0.0, 1.0], [t2 * t2, t2, 1.0], [t3 * t3, t3, 1.0]]), np.array([y1, y2, y3]))
        chosen = None
        for r in np.roots(w):  # the last real root in [0, 10] wins
            if not np.iscomplex(r) and 0 <= np.real(r) <= 10:
                chosen = float(np.real(r))
        if abs(w[0]) < 1e-10:
            return None
        if chosen is None:
            chosen = -w[1] / (2 * w[0])
        if chosen < -1 or chosen > 1:
            return None
        return x1 + chosen * v

    def normal(self, g):
        points, values = [], []
        for dx in (-1.5, 0.0, 1.5):
            for dy in (-1.5, 0.0, 1.5):
                for dz in (-1.5, 0.0, 1.5):
                    d = np.array([dx, dy, dz])
                    if dx != 0 or dy != 0 or dz != 0:
                        d = 1.5 * d / np.linalg.norm(d)
                    p = g + d
                    s = self.value(p)
                    if abs(s) < self.thresh:
                        points.append(p)
                        values.append(s)
        order = sorted(range(len(values)), key=lambda i: values[i])
        x = np.array([points[i] for i in order])
        u, _, _ = np.linalg.svd((x - x.mean(axis=0)).T)
        n = u[:, 2]
        if self.value(g + n * 0.01) < self.value(g):
            n = -n
        return n

    def jaw(self, start, direction, width):
        """One jaw: (point, outward normal) or None."""
        count = max(int(2 * (self.inv * width) / 2), 3)
        line = [self.to_grid(start + t * direction) for t in np.linspace(0, width / 2, count)]
        values = [self.value(p) for p in line]
        crossing = None
        for i in range(count):
            if abs(values[i]) >= self.thresh:
                continue
            if i == 0:
                crossing = self.zero_crossing(line[0], values[0], line[1], values[1], line[2], values[2])
                if abs(values[1]) < abs(values[0]):
                    crossing = None
            elif i == count - 1:
                crossing = self.zero_crossing(
                    line[i - 2], values[i - 2], line[i - 1], values[i - 1], line[i], values[i]
                )
            else:
                crossing = self.zero_crossing(
                    line[i - 1], values[i - 1], line[i], values[i], line[i + 1], values[i + 1]
                )
                if abs(values[i + 1]) < abs(values[i]):
                    crossing = None
            if crossing is not None:
                break
        if crossing is None:
            return None
        point = self.to_obj(crossing)
        g = self.to_grid(point)
        if abs(self.value(g)) >= self.thresh:
            return None
        n = self.normal(g)
        inward = (line[-1] - line[0]) / np.linalg.norm(line[-1] - line[0])
        if np.dot(f32(inward), n) > 0:
            n = -n
        return point, f32(n)

    def close(self, center, axis, width):
        axis = axis / np.linalg.norm(axis)
        c0 = self.jaw(center - (width / 2.0) * axis, axis, width)
        c1 = self.jaw(center + (width / 2.0) * axis, -axis, width)
        return c0, c1

    @staticmethod
    def force_closure(c0, c1, mu):  # PointGraspMetrics3D.force_closure, use_abs_value=True
        (p0, n0), (p1, n1) = c0, c1
        if np.all(p0 == p1):
            return False
        for normal, here, there in ((-n0, p0, p1), (-n1, p1, p0)):
            diff = there - here
            proj = abs(normal.dot(diff)) / np.linalg.norm(normal)
            with np.errstate(invalid="ignore"):
                alpha = np.arccos(proj / np.linalg.norm(diff))
            if alpha > np.arctan(mu):
                return False
        return True

    @staticmethod
    def score(c0, c1):
        """graspnetAPI's walk from mu = 1.2 down (get_grasp_score)."""
        if c0 is None or c1 is None:
            return -1.0
        descending = sorted(MU_LIST, reverse=True)
        passed_before = False
        for i, mu in enumerate(descending):
            passes = DexNetReference.force_closure(c0, c1, mu)
            if passed_before and not passes:
                return descending[i - 1]
            if passes and i == len(descending) - 1:
                return mu
            if not passes and i == 0:
                return -1.0
            passed_before = passes
        return -1.0


def object_grasps(mesh, rng: np.random.Generator, n: int):
    """Grasps around an object: half straddle a surface point along its inward normal, half have a
    random centre near the middle and a random axis; widths 0.8..2× the object's size."""
    size = float(mesh.extents.max())
    half = n // 2
    points, faces = trimesh.sample.sample_surface(mesh, half, seed=int(rng.integers(1 << 30)))
    axis_a = -mesh.face_normals[faces] + rng.normal(scale=0.3, size=(half, 3))
    axis_a /= np.linalg.norm(axis_a, axis=1, keepdims=True)
    center_a = points + axis_a * rng.uniform(0.1, 0.5, (half, 1)) * size
    center_b = mesh.bounds.mean(axis=0) + rng.uniform(-0.25, 0.25, (n - half, 3)) * mesh.extents
    axis_b = rng.normal(size=(n - half, 3))
    axis_b /= np.linalg.norm(axis_b, axis=1, keepdims=True)
    width = rng.uniform(0.8, 2.0, n) * size
    return np.concatenate([center_a, center_b]), np.concatenate([axis_a, axis_b]), width


# ---------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def box_mesh():
    return trimesh.creation.box(extents=(0.1, 0.1, 0.1))


@pytest.fixture(scope="module")
def box_sdf(box_mesh) -> SignedDistanceField:
    return with_quantisation_noise(
        SignedDistanceField.from_mesh(box_mesh.vertices, box_mesh.faces, resolution=0.002), 5
    )


@pytest.fixture(scope="module")
def sphere_mesh():
    return trimesh.creation.icosphere(subdivisions=4, radius=0.03)


@pytest.fixture(scope="module")
def sphere_sdf(sphere_mesh) -> SignedDistanceField:
    return sdfgen_rounding(SignedDistanceField.from_mesh(sphere_mesh.vertices, sphere_mesh.faces, resolution=0.0012))


@pytest.fixture(scope="module")
def cylinder_mesh():
    return trimesh.creation.cylinder(radius=0.02, height=0.05, sections=48)


@pytest.fixture(scope="module")
def cylinder_sdf(cylinder_mesh) -> SignedDistanceField:
    return SignedDistanceField.from_mesh(cylinder_mesh.vertices, cylinder_mesh.faces, resolution=0.001)


# ---------------------------------------------------------------------- against the reference loop
@pytest.mark.parametrize(
    ("mesh_name", "sdf_name", "n"),
    [("box_mesh", "box_sdf", 150), ("sphere_mesh", "sphere_sdf", 150), ("cylinder_mesh", "cylinder_sdf", 150)],
)
def test_finder_matches_scalar_dexnet_walk(request, rng, mesh_name, sdf_name, n):
    mesh = request.getfixturevalue(mesh_name)
    sdf = request.getfixturevalue(sdf_name)
    center, axis, width = object_grasps(mesh, rng, n)
    contacts = SdfContactFinder(sdf, chunk_size=64).find_contacts(center, axis, width)
    scores = friction_grid_score(contacts)
    ref = DexNetReference(sdf)
    ref_found = np.zeros(n, dtype=bool)
    ref_scores = np.zeros(n)
    for i in range(n):
        c0, c1 = ref.close(center[i], axis[i], width[i])
        ref_found[i] = c0 is not None and c1 is not None
        ref_scores[i] = ref.score(c0, c1)
        for jaw, c in enumerate((c0, c1)):
            if c is None:
                assert np.all(np.isnan(contacts.points[i, jaw])), (i, jaw)
                assert np.all(np.isnan(contacts.normals[i, jaw])), (i, jaw)
            else:
                np.testing.assert_allclose(contacts.points[i, jaw], c[0], rtol=0, atol=1e-9, err_msg=f"grasp {i}")
                np.testing.assert_allclose(contacts.normals[i, jaw], c[1], rtol=0, atol=1e-9, err_msg=f"grasp {i}")
    np.testing.assert_array_equal(contacts.found, ref_found)
    np.testing.assert_array_equal(scores, ref_scores)
    # the sample must exercise both outcomes
    assert 0.2 * n < ref_found.sum() < n
    assert (ref_scores > 0).sum() > 10


def test_chunking_does_not_change_results(rng, sphere_mesh, sphere_sdf):
    center, axis, width = object_grasps(sphere_mesh, rng, 200)
    a = SdfContactFinder(sphere_sdf, chunk_size=7, block_samples=3).find_contacts(center, axis, width)
    b = SdfContactFinder(sphere_sdf).find_contacts(center, axis, width)
    np.testing.assert_array_equal(a.found, b.found)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.normals, b.normals)


# ---------------------------------------------------------------------- hand-computed cases
def test_box_closed_at_angles_to_its_face(box_sdf):
    """Closing at θ to the face normal: both contact angles are θ, so mu* = tan θ."""
    degrees = np.array([0.0, 10.0, 20.0, 25.0, 30.0, 35.0])
    theta = np.deg2rad(degrees)
    axis = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    center = np.zeros((6, 3))
    contacts = SdfContactFinder(box_sdf).find_contacts(center, axis, np.full(6, 0.2))
    assert contacts.found.all()
    # contacts on the faces x = ±0.05, at y = ±0.05·tan θ
    expected = np.stack(
        [
            np.stack([-0.05 * np.ones(6), -0.05 * np.tan(theta), 0 * theta], 1),
            np.stack([0.05 * np.ones(6), 0.05 * np.tan(theta), 0 * theta], 1),
        ],
        axis=1,
    )
    np.testing.assert_allclose(contacts.points, expected, atol=2e-5)
    np.testing.assert_allclose(contacts.normals[:, 0], np.tile([-1.0, 0, 0], (6, 1)), atol=1e-4)
    np.testing.assert_allclose(contacts.normals[:, 1], np.tile([1.0, 0, 0], (6, 1)), atol=1e-4)
    np.testing.assert_allclose(friction_cone_angles(contacts), np.stack([theta, theta], 1), atol=2e-4)
    np.testing.assert_allclose(critical_friction(contacts), np.tan(theta), atol=5e-4)
    np.testing.assert_array_equal(friction_grid_score(contacts), [0.2, 0.2, 0.4, 0.6, 0.6, 0.8])


def test_free_space_grasp_finds_nothing(box_sdf):
    contacts = SdfContactFinder(box_sdf).find_contacts(
        [[0.5, 0.5, 0.5], [0.0, 0.2, 0.0]], [[1.0, 0, 0], [0, 0, 1.0]], [0.08, 0.05]
    )
    assert not contacts.found.any()
    assert np.isnan(contacts.points).all() and np.isnan(contacts.normals).all()
    np.testing.assert_array_equal(friction_grid_score(contacts), [-1.0, -1.0])
    np.testing.assert_array_equal(critical_friction(contacts), [np.inf, np.inf])


def test_one_jaw_inside_the_object_is_not_found(box_sdf):
    # width 0.06 centred 0.03 off the box centre: jaw 0 starts inside the box and never crosses
    contacts = SdfContactFinder(box_sdf).find_contacts([[0.03, 0.0, 0.0]], [[1.0, 0, 0]], [0.06])
    assert not contacts.found[0]
    assert np.isnan(contacts.points[0, 0]).all()
    np.testing.assert_allclose(contacts.points[0, 1], [0.05, 0, 0], atol=2e-5)
    assert contacts.jaw_found.tolist() == [[False, True]]
    assert friction_grid_score(contacts)[0] == -1.0


def test_jaw_leaving_the_object_gets_the_normal_facing_it(box_sdf):
    """dex-net flips the normal against the closing direction: a jaw that starts inside the box and
    leaves through the face x = 0.05 gets the normal −x there (pointing into the box)."""
    contacts = SdfContactFinder(box_sdf).find_contacts([[0.07, 0.001, 0.0]], [[1.0, 0, 0]], [0.06])
    np.testing.assert_allclose(contacts.points[0, 0], [0.05, 0.001, 0], atol=2e-5)
    np.testing.assert_allclose(contacts.normals[0, 0], [-1.0, 0, 0], atol=1e-4)
    assert np.isnan(contacts.points[0, 1]).all()  # jaw 1 stays outside


def test_empty_batch(box_sdf):
    contacts = SdfContactFinder(box_sdf).find_contacts(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    assert contacts.found.shape == (0,)
    assert contacts.points.shape == (0, 2, 3) and contacts.normals.shape == (0, 2, 3)
    assert friction_grid_score(contacts).shape == (0,)
    assert critical_friction(contacts).shape == (0,)
    assert friction_cone_angles(contacts).shape == (0, 2)


def test_zero_width_finds_nothing(box_sdf):
    contacts = SdfContactFinder(box_sdf).find_contacts([[0.05, 0.0, 0.0]], [[1.0, 0, 0]], [0.0])
    assert not contacts.found[0]


def test_exactly_linear_sdf_gives_no_contact_but_curved_does():
    """dex-net's quadratic fit rejects |w0| < 1e-10: a perfectly planar SDF never makes contact."""
    res = 2.0**-9
    x = (np.arange(40, dtype=np.float64) - 20.0) * res  # exact binary fractions; the plane x = 20 cells
    plane = np.broadcast_to(x[:, None, None], (40, 40, 40)).copy()
    curved = np.broadcast_to((x + 0.02 * x * x / res)[:, None, None], (40, 40, 40)).copy()
    center = [[0.0, 20 * res, 20 * res]]
    width = [44 * res]  # jaw 1 marches from x = 22 cells through the surface at x = 20 cells
    flat = SdfContactFinder(SignedDistanceField(plane, np.zeros(3), res)).find_contacts(center, [[1.0, 0, 0]], width)
    assert np.isnan(flat.points[0, 1]).all()
    hit = SdfContactFinder(SignedDistanceField(curved, np.zeros(3), res)).find_contacts(center, [[1.0, 0, 0]], width)
    # the quadratic through piecewise-linear (trilinear) samples lands within a small fraction of a cell
    np.testing.assert_allclose(hit.points[0, 1], [20 * res, 20 * res, 20 * res], atol=0.01 * res)
    np.testing.assert_allclose(hit.normals[0, 1], [1.0, 0, 0], atol=1e-7)


# ---------------------------------------------------------------------- the SDF itself
def test_grid_nodes_and_frames():
    values = np.arange(24, dtype=np.float64).reshape(2, 3, 4) / 100.0 - 0.001
    sdf = SignedDistanceField(values, [0.1, -0.2, 0.3], 0.01)
    node = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(sdf.object_from_grid(node), [[0.11, -0.18, 0.33]], atol=1e-8)
    np.testing.assert_allclose(sdf.grid_from_object([[0.11, -0.18, 0.33]]), node, atol=1e-5)
    # at a node the value is the node's; between nodes it is trilinear
    np.testing.assert_allclose(sdf._values_at_grid(node, exact_outside=True), [values[1, 2, 3]], atol=1e-12)
    mid = np.array([[0.5, 1.25, 2.75]])
    expected = 0.0
    for dx in (0, 1):
        for dy in (1, 2):
            for dz in (2, 3):
                w = (0.5) * (1 - abs(dy - 1.25)) * (1 - abs(dz - 2.75))
                expected += w * values[dx, dy, dz]
    np.testing.assert_allclose(sdf._values_at_grid(mid, exact_outside=True), [expected], atol=1e-12)
    assert sdf.dims == (2, 3, 4)
    assert sdf.surface_threshold == pytest.approx(0.01 * math.sqrt(2) / 2)
    assert not sdf.values.flags.writeable


def test_sphere_signed_distance_and_normals(sphere_sdf):
    r = 0.03
    d = sphere_sdf.signed_distance([[0.0, 0, 0], [0.0, 0, r], [0.0, r + 0.004, 0], [0.2, 0, 0]])
    assert d[0] == pytest.approx(-r, abs=1e-3)
    assert abs(d[1]) < 3e-4
    assert d[2] == pytest.approx(0.004, abs=3e-4)
    assert d[3] == pytest.approx(0.2 - r, abs=3e-3)  # outside the grid: distance to the nearest surface node
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(50, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    normals = sphere_sdf.surface_normals(dirs * r)
    # dex-net's normal is a plane fit to the few stencil points that fall in the band: on a sphere of
    # 25 cells radius it is off the radius by ~5° typically and up to ~13° (same in graspnetAPI)
    error = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", normals, dirs), -1, 1)))
    assert np.median(error) < 8 and error.max() < 16
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    assert np.isnan(sphere_sdf.surface_normals([[0.0, 0.0, 0.0]])).all()


def test_sdf_pickles_without_its_derived_tables(sphere_sdf):
    import pickle

    sphere_sdf.signed_distance([[0.0, 0.0, 0.0]])  # builds the lazy tables
    blob = pickle.dumps(sphere_sdf)
    assert len(blob) < 1.2 * sphere_sdf.values.nbytes
    back = pickle.loads(blob)
    np.testing.assert_array_equal(back.values, sphere_sdf.values)
    probe = [[0.01, 0.02, 0.005], [0.2, 0.0, 0.0]]
    np.testing.assert_array_equal(back.signed_distance(probe), sphere_sdf.signed_distance(probe))


def test_from_mesh_grid_layout(cylinder_mesh, cylinder_sdf):
    lo, hi = cylinder_mesh.bounds
    res = cylinder_sdf.resolution
    np.testing.assert_allclose(cylinder_sdf.origin, lo - 5 * res)
    top = cylinder_sdf.origin + res * (np.array(cylinder_sdf.dims) - 1)
    assert np.all(top >= hi + 5 * res - 1e-12)
    assert cylinder_sdf.signed_distance([[0.0, 0.0, 0.0]])[0] == pytest.approx(-0.02, abs=1e-3)
    default = SignedDistanceField.from_mesh(cylinder_mesh.vertices, cylinder_mesh.faces)
    assert default.resolution == pytest.approx(float((hi - lo).max()) / 100)


def test_from_mesh_refuses_open_meshes(box_mesh):
    with pytest.raises(GeometryError, match="not watertight"):
        SignedDistanceField.from_mesh(box_mesh.vertices, box_mesh.faces[:-1])
    with pytest.raises(GeometryError, match="padding"):
        SignedDistanceField.from_mesh(box_mesh.vertices, box_mesh.faces, padding=1)


def test_sdf_validation():
    with pytest.raises(GeometryError, match="shape"):
        SignedDistanceField(np.zeros((4, 4)), np.zeros(3), 0.01)
    with pytest.raises(NonFiniteError):
        SignedDistanceField(np.full((3, 3, 3), np.nan), np.zeros(3), 0.01)
    with pytest.raises(GeometryError, match="surface band"):
        SignedDistanceField(np.ones((3, 3, 3)), np.zeros(3), 0.01)
    with pytest.raises(GeometryError, match="resolution"):
        SignedDistanceField(np.zeros((3, 3, 3)), np.zeros(3), -1.0)


def test_finder_input_validation(box_sdf):
    finder = SdfContactFinder(box_sdf)
    with pytest.raises(GraspArrayError, match="unit"):
        finder.find_contacts([[0.0, 0, 0]], [[1.0, 0.1, 0]], [0.05])
    with pytest.raises(GraspArrayError, match="shape"):
        finder.find_contacts([[0.0, 0, 0]], [[1.0, 0, 0]], [0.05, 0.06])
    with pytest.raises(NonFiniteError):
        finder.find_contacts([[np.nan, 0, 0]], [[1.0, 0, 0]], [0.05])


# ---------------------------------------------------------------------- the .sdf text format
def test_read_golden_file_is_x_fastest(tmp_path):
    path = tmp_path / "golden.sdf"
    values = [f"{0.001 * (i - 12):.6g}" for i in range(2 * 3 * 4)]  # value number i + 2·(j + 3·k)
    path.write_text("2 3 4\n-0.01 0.02 0.5\n0.005\n" + "\n".join(values) + "\n")
    sdf = SignedDistanceField.read(path)
    assert sdf.dims == (2, 3, 4)
    np.testing.assert_array_equal(sdf.origin, [-0.01, 0.02, 0.5])
    assert sdf.resolution == 0.005
    for i, j, k in [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 2, 3), (0, 0, 2)]:
        assert sdf.values[i, j, k] == float(values[i + 2 * (j + 3 * k)])


def test_write_read_round_trip_is_exact(tmp_path, rng):
    values = rng.normal(scale=0.01, size=(5, 6, 7))
    values[0, 0, 0] = 1e-300
    values[1, 2, 3] = -123456.789e-7
    values[2, 2, 2] = 0.0
    sdf = SignedDistanceField(values, [0.1 / 3, -2.0 / 7, 1e-9], 0.0011)
    path = tmp_path / "round.sdf"
    sdf.write(path)
    back = SignedDistanceField.read(path)
    np.testing.assert_array_equal(back.values, sdf.values)
    np.testing.assert_array_equal(back.origin, sdf.origin)
    assert back.resolution == sdf.resolution
    lines = path.read_text().splitlines()
    assert lines[0] == "5 6 7" and len(lines) == 3 + 5 * 6 * 7
    assert float(lines[3]) == values[0, 0, 0] and float(lines[4]) == values[1, 0, 0]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("2 2\n0 0 0\n0.01\n" + "0\n" * 8, "bad SDF header"),
        ("2 2 x\n0 0 0\n0.01\n" + "0\n" * 8, "bad SDF header"),
        ("2 2 2\n0 0\n0.01\n" + "0\n" * 8, "bad SDF header"),
        ("2 2 2\n0 0 0\n-0.01\n" + "0\n" * 8, "bad SDF header"),
        ("2 2 2\n0 0 0\n0.01\n" + "0\n" * 7, "wrong value count"),
        ("2 2 2\n0 0 0\n0.01\n" + "0\n" * 9, "wrong value count"),
        ("2 2 2\n0 0 0\n0.01\n" + "0\n" * 7 + "nan\n", "non-finite"),
        ("2 2 2\n0 0 0\n0.01\n" + "0\n" * 7 + "abc\n", "not a number"),
        ("2 2 2\n0 0 0\n0.01\n" + "1\n" * 8, "surface band"),
        ("", "bad SDF header"),
    ],
)
def test_bad_files_name_the_file_and_the_problem(tmp_path, text, message):
    path = tmp_path / "bad.sdf"
    path.write_text(text)
    with pytest.raises(SourceDataError, match=message) as info:
        SignedDistanceField.read(path)
    assert str(path) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(SourceDataError, match="not found"):
        SignedDistanceField.read(tmp_path / "nope.sdf")


# ---------------------------------------------------------------------- force closure of given contacts
def contacts_at_angles(alpha0, alpha1):
    """Contacts at x = ±1 whose inward normals make the given angles with the x axis."""
    n = len(alpha0)
    points = np.zeros((n, 2, 3))
    points[:, 0, 0], points[:, 1, 0] = -1.0, 1.0
    normals = np.zeros((n, 2, 3))
    normals[:, 0] = np.stack([-np.cos(alpha0), np.sin(alpha0), np.zeros(n)], 1)
    normals[:, 1] = np.stack([np.cos(alpha1), np.zeros(n), np.sin(alpha1)], 1)
    return JawContacts(np.ones(n, dtype=bool), points, normals)


def test_friction_scores_of_hand_made_contacts():
    contacts = contacts_at_angles(np.deg2rad([0.0, 5, 30, 10, 60]), np.deg2rad([0.0, 21, 5, 40, 1]))
    np.testing.assert_allclose(friction_cone_angles(contacts)[:, 0], np.deg2rad([0.0, 5, 30, 10, 60]), atol=1e-7)
    np.testing.assert_allclose(critical_friction(contacts), np.tan(np.deg2rad([0.0, 21, 30, 40, 60])), atol=1e-9)
    np.testing.assert_array_equal(friction_grid_score(contacts), [0.2, 0.4, 0.6, 1.0, -1.0])
    np.testing.assert_array_equal(friction_grid_score(contacts, [0.5, 2.0]), [0.5, 0.5, 2.0, 2.0, 2.0])


def test_friction_grid_score_matches_graspnetapi_walk(rng):
    n = 400
    alphas = rng.uniform(0, np.deg2rad(60), (n, 2))
    # put some exactly at the limit angles
    alphas[:50, 0] = np.arctan(rng.choice(MU_LIST, 50))
    contacts = contacts_at_angles(alphas[:, 0], alphas[:, 1])
    ours = friction_grid_score(contacts)
    for i in range(n):
        c0 = (contacts.points[i, 0], contacts.normals[i, 0])
        c1 = (contacts.points[i, 1], contacts.normals[i, 1])
        assert ours[i] == DexNetReference.score(c0, c1), i


def test_degenerate_contacts():
    same = JawContacts(np.array([True]), np.zeros((1, 2, 3)), np.tile([1.0, 0, 0], (1, 2, 1)))
    assert friction_grid_score(same)[0] == -1.0 and critical_friction(same)[0] == np.inf
    contacts = contacts_at_angles(np.array([0.0, 0.1]), np.array([0.0, 0.2]))
    assert len(contacts[1:]) == 1 and len(contacts[-1]) == 1
    np.testing.assert_array_equal(contacts[np.array([True, False])].points, contacts.points[:1])
    assert len(JawContacts.concatenate([contacts, contacts])) == 4
    with pytest.raises(GraspArrayError):
        JawContacts(np.ones(2, dtype=bool), np.zeros((3, 2, 3)), np.zeros((2, 2, 3)))


# ---------------------------------------------------------------------- several objects in one search
def edge_sdf(dims: tuple[int, int, int], res: float, origin: list[float], slope: float = 1.0) -> SignedDistanceField:
    """A curved wall whose surface band runs into the grid's upper x face and all four side faces:
    contacts on the grid boundary (dex-net's clamp and zero node beyond the last), and rays that
    start outside the grid right next to the band (exact outside values, KD-tree). A small
    ``slope`` widens the band over the whole normal stencil (dex-net's exact SVD plane fit)."""
    x = np.arange(dims[0], dtype=np.float64) * res
    wall = (dims[0] - 1.4) * res  # between the last two nodes
    y = np.arange(dims[1], dtype=np.float64)[None, :, None] * res
    values = (x - wall)[:, None, None] + 0.03 * (x - wall)[:, None, None] ** 2 / res + 0.01 * y * y / res
    values = slope * values
    return SignedDistanceField(np.broadcast_to(values, dims).copy(), origin, res)


def edge_grasps(sdf: SignedDistanceField, rng: np.random.Generator, n: int):
    """Grasps across the wall of :func:`edge_sdf`, some from outside the grid, some along its faces."""
    res, origin, dims = sdf.resolution, sdf.origin, np.array(sdf.dims)
    cells = np.stack([rng.uniform(dims[0] - 6, dims[0] + 1, n),
                      rng.choice([0.0, 0.3, dims[1] - 1.0, dims[1] - 1.2, 7.0], n),
                      rng.choice([0.0, dims[2] - 1.0, 4.5, 10.0], n)], axis=1)  # fmt: skip
    axis = np.array([1.0, 0.0, 0.0]) + rng.normal(scale=0.05, size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return origin + cells * res, axis, rng.uniform(2.0, 12.0, n) * res


def test_stacked_search_is_bit_identical_to_one_search_per_object(
    rng, monkeypatch, box_mesh, box_sdf, sphere_mesh, sphere_sdf, cylinder_mesh, cylinder_sdf
):
    """Grasps of seven grids (different dims, origins, cell sizes; one listed twice) in one shuffled
    search give exactly what each grid's own finder gives: misses, rays from outside the grid, zero
    widths, contacts on the grid boundary, unequal groups and an empty one."""
    moved = trimesh.creation.capsule(height=0.04, radius=0.012)
    moved.apply_translation([0.2, -0.1, 0.35])
    moved_sdf = SignedDistanceField.from_mesh(moved.vertices, moved.faces, resolution=0.0015, padding=3)
    edge = edge_sdf((30, 24, 20), 2.0**-8, [0.5, 0.25, -0.125])
    edge2 = edge_sdf((26, 31, 17), 0.0031, [-0.3, 0.1, 0.2])
    flat = edge_sdf((22, 19, 27), 0.0022, [0.1, 0.0, 0.05], slope=0.1)
    sdfs = [box_sdf, sphere_sdf, edge, cylinder_sdf, moved_sdf, sphere_sdf, edge2, flat]
    groups = []
    for mesh, size in ((box_mesh, 60), (sphere_mesh, 45), (edge, 80), (cylinder_mesh, 0), (moved, 33),
                       (sphere_mesh, 7), (edge2, 41), (flat, 40)):  # fmt: skip
        if isinstance(mesh, SignedDistanceField):
            center, axis, width = edge_grasps(mesh, rng, size)
        else:
            center, axis, width = object_grasps(mesh, rng, size)
        if size:
            width[0] = 0.0  # zero width
            center[-1] += 1.0  # far away: misses the grid
        groups.append((center, axis, width))
    assert len({sdf.dims for sdf in sdfs}) == 6 and len({sdf.resolution for sdf in sdfs}) == 7

    # each object on its own finder
    alone = [SdfContactFinder(sdf).find_contacts(*g) for sdf, g in zip(sdfs, groups, strict=True)]

    # all together, shuffled, spied on: the rare paths must be taken
    calls = {"outside": set(), "exact normal": 0}
    outside_values = SignedDistanceField._outside_values

    def spy_outside(self, g):
        calls["outside"].add(id(self))
        return outside_values(self, g)

    exact_normal = sdf_module._exact_plane_normal

    def spy_exact(points, values):
        calls["exact normal"] += 1
        return exact_normal(points, values)

    monkeypatch.setattr(SignedDistanceField, "_outside_values", spy_outside)
    monkeypatch.setattr(sdf_module, "_exact_plane_normal", spy_exact)
    index = np.concatenate([np.full(len(g[2]), i) for i, g in enumerate(groups)])
    center, axis, width = (np.concatenate([g[j] for g in groups]) for j in range(3))
    order = rng.permutation(index.size)
    stacks = (
        StackedSdfContactFinder(sdfs),
        StackedSdfContactFinder(sdfs, chunk_size=50, block_samples=3),
        StackedSdfContactFinder(sdfs, alone_above=40, chunk_size=30),  # the big groups alone, the rest together
        StackedSdfContactFinder(sdfs, alone_above=0),  # every object alone
    )
    for stack in stacks:
        together = stack.find_contacts(index[order], center[order], axis[order], width[order])
        back = np.empty_like(order)
        back[order] = np.arange(order.size)
        together = together[back]
        start = 0
        for i, expected in enumerate(alone):
            got = together[start : start + len(expected)]
            start += len(expected)
            np.testing.assert_array_equal(got.found, expected.found, err_msg=f"object {i}")
            np.testing.assert_array_equal(got.points, expected.points, err_msg=f"object {i}")
            np.testing.assert_array_equal(got.normals, expected.normals, err_msg=f"object {i}")
    # the stack made each grid's own node table a view of its one table: same numbers alone too
    for sdf, g, expected in zip(sdfs, groups, alone, strict=True):
        again = SdfContactFinder(sdf).find_contacts(*g)
        np.testing.assert_array_equal(again.points, expected.points)
        np.testing.assert_array_equal(again.normals, expected.normals)
    assert calls["outside"] == {id(edge), id(edge2), id(flat)}  # (the padded grids never need them)
    assert calls["exact normal"] > 0
    # the sample exercises jaw contacts and misses on every object, and on the edge grids' boundary
    for sdf, expected in zip(sdfs, alone, strict=True):
        assert len(expected) == 0 or 0 < expected.jaw_found.sum() < expected.jaw_found.size, sdf.dims
    assert sum(int(expected.found.sum()) for expected in alone) > 50
    for grid, contacts in ((edge, alone[2]), (edge2, alone[6]), (flat, alone[7])):
        on_grid = grid.grid_from_object(contacts.points[contacts.jaw_found])
        assert (on_grid[:, 0] > grid.dims[0] - 1.5).any()
        assert (on_grid[:, 1] <= 0.5).any() and (on_grid[:, 2] >= grid.dims[2] - 1.5).any()


def test_stacked_search_input_errors(box_sdf, sphere_sdf):
    stack = StackedSdfContactFinder([box_sdf, sphere_sdf])
    one = ([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], [0.05])
    with pytest.raises(GraspArrayError, match=r"sdf_index must lie in \[0, 2\).*row 0 = 2"):
        stack.find_contacts([2], *one)
    with pytest.raises(GraspArrayError, match="sdf_index must be integers of shape"):
        stack.find_contacts([0.0], *one)
    with pytest.raises(GraspArrayError, match="sdf_index must be integers of shape"):
        stack.find_contacts([0, 1], *one)
    assert len(stack.find_contacts(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))) == 0
    assert len(StackedSdfContactFinder([]).find_contacts([], np.zeros((0, 3)), np.zeros((0, 3)), [])) == 0
