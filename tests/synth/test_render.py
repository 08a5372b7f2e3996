"""Ray-cast RGB-D rendering and the depth-sensor noise model (graspnet_planar.synth.render)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspnet_planar import CameraIntrinsics, ConfigError, GeometryError
from graspnet_planar.synth.noise import _stereo_occluded
from graspnet_planar.synth.render import (
    RenderedView,
    RenderObject,
    SensorNoise,
    _corner_normals,
    _face_normals,
    render_view,
    wood_texture,
)

TABLE_DISTANCE = 0.6  # camera above the table, metres
BOX_EXTENTS = (0.10, 0.08, 0.05)  # the box top is 0.05 m above the table
BOX_TOP = TABLE_DISTANCE - BOX_EXTENTS[2]  # 0.55 m from the camera
SMALL_TABLE = (0.6, 0.4)  # leaves the image corners empty


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def top_down_table(distance: float = TABLE_DISTANCE, tilt: float = 0.0) -> np.ndarray:
    """Table → camera for a camera ``distance`` above the table origin, looking straight down.

    Table z (up) maps to camera −z, table x to camera x, table y to camera −y; ``tilt`` then turns
    the table about the camera x axis through the table origin.
    """
    pose = np.eye(4)
    pose[:3, :3] = rot_x(tilt) @ np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = (0.0, 0.0, distance)
    return pose


def box_on_table(table_pose: np.ndarray, object_id: int = 3) -> RenderObject:
    box = trimesh.creation.box(extents=BOX_EXTENTS)  # centred at its origin
    lift = np.eye(4)
    lift[2, 3] = BOX_EXTENTS[2] / 2
    return RenderObject(box.vertices, box.faces, table_pose @ lift, object_id, (0.9, 0.7, 0.1))


def box_top_bounds(camera: CameraIntrinsics) -> tuple[float, float, float, float]:
    """(u_min, u_max, v_min, v_max) of the projected box top (the only face the camera sees)."""
    half_x, half_y = BOX_EXTENTS[0] / 2, BOX_EXTENTS[1] / 2
    u = camera.cx + np.array([-half_x, half_x]) * camera.fx / BOX_TOP
    v = camera.cy + np.array([-half_y, half_y]) * camera.fy / BOX_TOP
    return float(u[0]), float(u[1]), float(v[0]), float(v[1])


def pixel_grid(camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0 : camera.height, 0 : camera.width]
    return u.astype(float), v.astype(float)


def silhouette_distance(camera: CameraIntrinsics) -> np.ndarray:
    """Signed pixel distance (Chebyshev-like, outside > 0) from each pixel centre to the box-top outline."""
    u, v = pixel_grid(camera)
    u0, u1, v0, v1 = box_top_bounds(camera)
    outside = np.maximum.reduce([u0 - u, u - u1, v0 - v, v - v1])
    return outside


@pytest.fixture(scope="module")
def realsense() -> CameraIntrinsics:
    return CameraIntrinsics.realsense()


@pytest.fixture(scope="module")
def box_scene(realsense):
    table = top_down_table()
    return [box_on_table(table)], table


@pytest.fixture(scope="module")
def clean_view(box_scene, realsense) -> RenderedView:
    objects, table = box_scene
    return render_view(objects, table, realsense, table_size=SMALL_TABLE)


@pytest.fixture(scope="module")
def noisy_views(box_scene, realsense) -> dict[str, RenderedView]:
    objects, table = box_scene
    return {
        name: render_view(
            objects, table, realsense, noise=SensorNoise.preset(name), rng=np.random.default_rng(11),
            table_size=SMALL_TABLE,
        )
        for name in ("realsense", "kinect")
    }  # fmt: skip


# ------------------------------------------------------------------------------- clean geometry
def test_shapes_and_dtypes(clean_view, noisy_views, realsense):
    for view in (clean_view, *noisy_views.values()):
        assert view.rgb.shape == (realsense.height, realsense.width, 3) and view.rgb.dtype == np.uint8
        assert view.depth.shape == (realsense.height, realsense.width) and view.depth.dtype == np.uint16
        assert view.label.shape == (realsense.height, realsense.width) and view.label.dtype == np.uint8
        assert view.clean_depth.shape == (realsense.height, realsense.width)
        assert view.clean_depth.dtype == np.float32


def test_box_top_depth_at_the_image_centre(clean_view, realsense):
    row, col = round(realsense.cy), round(realsense.cx)  # the optical axis hits the box-top centre
    assert clean_view.clean_depth[row, col] == pytest.approx(BOX_TOP, abs=1e-6)
    assert clean_view.depth[row, col] == 550  # 0.55 m in millimetres
    assert clean_view.label[row, col] == 3 + 1


def test_box_label_footprint_matches_the_projected_box(clean_view, realsense):
    distance = silhouette_distance(realsense)
    mask = clean_view.label == 4
    assert np.all(mask[distance < -1.0])  # every pixel a pixel inside the outline is the box
    assert not np.any(mask[distance > 1.0])  # none a pixel outside it
    rows, cols = np.nonzero(mask)
    u0, u1, v0, v1 = box_top_bounds(realsense)
    assert abs(cols.min() - u0) <= 1 and abs(cols.max() - u1) <= 1
    assert abs(rows.min() - v0) <= 1 and abs(rows.max() - v1) <= 1
    # the box top is flat at 0.55 m
    np.testing.assert_allclose(clean_view.clean_depth[mask], BOX_TOP, atol=1e-6)
    assert set(np.unique(clean_view.label)) == {0, 4}


def test_table_and_background(clean_view, realsense):
    u, v = pixel_grid(realsense)
    x = (u - realsense.cx) * TABLE_DISTANCE / realsense.fx
    y = -(v - realsense.cy) * TABLE_DISTANCE / realsense.fy  # table y = −camera y
    on_table = (np.abs(x) < SMALL_TABLE[0] / 2 - 0.003) & (np.abs(y) < SMALL_TABLE[1] / 2 - 0.003)
    table = on_table & (silhouette_distance(realsense) > 1.0)
    assert table.sum() > 100_000
    assert np.all(clean_view.label[table] == 0)
    np.testing.assert_allclose(clean_view.clean_depth[table], TABLE_DISTANCE, atol=1e-6)
    assert np.all(clean_view.depth[table] == 600)
    off_table = (np.abs(x) > SMALL_TABLE[0] / 2 + 0.003) | (np.abs(y) > SMALL_TABLE[1] / 2 + 0.003)
    assert off_table[0, 0] and off_table.sum() > 50_000
    assert np.all(clean_view.depth[off_table] == 0)
    assert np.all(clean_view.label[off_table] == 0)
    assert np.all(np.isinf(clean_view.clean_depth[off_table]))
    # the background is dark, the lit table is not
    assert clean_view.rgb[off_table].mean() < 30 < clean_view.rgb[table].mean()


def test_clean_depth_is_the_rounded_z(clean_view):
    finite = np.isfinite(clean_view.clean_depth)
    expected = np.rint(clean_view.clean_depth[finite].astype(np.float64) * 1000)
    np.testing.assert_array_equal(clean_view.depth[finite], expected)
    assert np.all(clean_view.depth[~finite] == 0)


def test_depth_is_z_not_ray_length(realsense):
    """A face-on plane has the same z everywhere, however oblique the pixel's ray."""
    view = render_view([], top_down_table(1.0), realsense, table_size=(4.0, 4.0))
    np.testing.assert_allclose(view.clean_depth, 1.0, atol=1e-6)
    assert np.all(view.depth == 1000)


def test_two_objects_have_their_own_labels(realsense):
    table = top_down_table()
    left = box_on_table(table @ _shift(-0.1), object_id=0)
    right = box_on_table(table @ _shift(0.1), object_id=7)
    view = render_view([left, right], table, realsense)
    assert set(np.unique(view.label)) == {0, 1, 8}
    u_left = realsense.project(table[:3, :3] @ [-0.1, 0, 0.05] + table[:3, 3])[0]
    u_right = realsense.project(table[:3, :3] @ [0.1, 0, 0.05] + table[:3, 3])[0]
    assert view.label[round(u_left[1]), round(u_left[0])] == 1
    assert view.label[round(u_right[1]), round(u_right[0])] == 8


def _shift(x: float) -> np.ndarray:
    pose = np.eye(4)
    pose[0, 3] = x
    return pose


# ----------------------------------------------------------------------------------- noise model
@pytest.mark.parametrize(("name", "distance"), [("realsense", 1.0), ("realsense", 0.5), ("kinect", 1.0)])
def test_axial_noise_matches_the_model_on_a_flat_table(name, distance, realsense):
    noise = SensorNoise.preset(name)
    view = render_view([], top_down_table(distance), realsense, noise=noise, rng=np.random.default_rng(3),
                       table_size=(4.0, 4.0))  # fmt: skip
    region = (slice(40, -40), slice(40, -40))
    depth = view.depth[region].astype(np.float64) / realsense.depth_scale
    clean = view.clean_depth[region].astype(np.float64)
    valid = depth > 0
    error = depth[valid] - clean[valid]
    sigma = float(noise.axial_sigma(distance))
    assert np.std(error) == pytest.approx(sigma, rel=0.2)
    assert abs(np.mean(error)) < 0.1 * sigma
    # no edges, no grazing angles: the only holes are the random dropouts
    holes = 1.0 - valid.mean()
    p = noise.dropout_probability
    assert abs(holes - p) < 6 * np.sqrt(p * (1 - p) / valid.size) + 1e-4


def test_realsense_is_noisier_than_kinect_at_range():
    realsense, kinect = SensorNoise.realsense(), SensorNoise.kinect()
    assert realsense.axial_sigma(1.0) > kinect.axial_sigma(1.0)
    assert realsense.axial_sigma(2.0) > 2 * kinect.axial_sigma(2.0)
    # stereo error grows with z²: four times the σ (less the constant) at twice the depth
    grow = (realsense.axial_sigma(1.0) - realsense.axial_sigma_constant) / (
        realsense.axial_sigma(0.5) - realsense.axial_sigma_constant
    )
    assert grow == pytest.approx(4.0)


def test_holes_at_silhouettes_not_on_flat_regions(noisy_views, realsense):
    distance = silhouette_distance(realsense)
    for name, view in noisy_views.items():
        noise = SensorNoise.preset(name)
        holes = view.depth == 0
        at_edge = np.abs(distance) <= 1.0
        assert holes[at_edge].mean() > 0.2, name
        box_inside = distance < -6
        table_inside = (
            (distance > 15)
            & (np.abs(pixel_grid(realsense)[0] - realsense.cx) < 250)
            & (np.abs(pixel_grid(realsense)[1] - realsense.cy) < 200)
        )
        for region in (box_inside, table_inside):
            assert region.sum() > 5000
            assert holes[region].mean() < noise.dropout_probability * 2 + 2e-3, name
    # the stereo camera loses more of its edges than the time-of-flight one
    edge = np.abs(distance) <= 1.0
    assert (noisy_views["realsense"].depth[edge] == 0).mean() > (noisy_views["kinect"].depth[edge] == 0).mean()


def test_realsense_stereo_shadow_on_the_left_of_objects(noisy_views, realsense):
    """The second imager at +x cannot see the table just left of the box: fx·b·(1/0.55 − 1/0.6) ≈ 7 px."""
    noise = SensorNoise.realsense()
    width = realsense.fx * noise.stereo_baseline * (1 / BOX_TOP - 1 / TABLE_DISTANCE)
    assert width == pytest.approx(7.02, abs=0.01)
    u, v = pixel_grid(realsense)
    u0, u1, v0, v1 = box_top_bounds(realsense)
    rows = (v > v0 + 5) & (v < v1 - 5)
    left = rows & (u > u0 - width + 1.5) & (u < u0 - 2.5)
    right = rows & (u > u1 + 3.5) & (u < u1 + width)
    assert left.sum() > 300 and right.sum() > 300
    rs_holes = noisy_views["realsense"].depth == 0
    kinect_holes = noisy_views["kinect"].depth == 0
    assert rs_holes[left].mean() > 0.95
    assert rs_holes[right].mean() < 0.05
    assert kinect_holes[left].mean() < 0.05  # time of flight: no stereo shadow


def test_kinect_flying_pixels_at_edges(noisy_views, realsense):
    distance = silhouette_distance(realsense)
    kinect = noisy_views["kinect"].depth.astype(int)
    between = (kinect > 560) & (kinect < 590)  # 8σ from both the box top (550) and the table (600)
    assert between[np.abs(distance) <= 2].sum() > 50
    assert not np.any(between[np.abs(distance) > 3])  # only next to the silhouette
    realsense_depth = noisy_views["realsense"].depth.astype(int)
    assert ((realsense_depth > 560) & (realsense_depth < 590)).sum() < 0.2 * between.sum()


@pytest.mark.parametrize(("tilt_deg", "has_reading"), [(75.0, True), (83.0, False)])
def test_grazing_angles_lose_their_reading(tilt_deg, has_reading, realsense):
    noise = SensorNoise(0.0, 0.0, 0.0, edge_band_px=0, grazing_cosine_threshold=0.2)  # cos 78.5°
    view = render_view([], top_down_table(1.0, np.deg2rad(tilt_deg)), realsense, noise=noise,
                       rng=np.random.default_rng(0), table_size=(20.0, 20.0))  # fmt: skip
    row, col = round(realsense.cy), round(realsense.cx)
    patch = view.depth[row - 5 : row + 6, col - 5 : col + 6]
    assert np.isfinite(view.clean_depth[row, col])
    assert np.all(patch > 0) if has_reading else np.all(patch == 0)
    assert SensorNoise.realsense().grazing_cosine_threshold > SensorNoise.kinect().grazing_cosine_threshold


def test_range_limits(realsense):
    noise = SensorNoise(0.0, 0.0, 0.0, edge_band_px=0, min_range=0.7, max_range=2.0)
    near = render_view([], top_down_table(0.6), realsense, noise=noise, rng=np.random.default_rng(0))
    inside = render_view([], top_down_table(1.0), realsense, noise=noise, rng=np.random.default_rng(0),
                         table_size=(4.0, 4.0))  # fmt: skip
    assert np.all(near.depth == 0)
    assert np.all(inside.depth == 1000)


def test_noise_is_deterministic_in_the_generator(box_scene, realsense):
    objects, table = box_scene

    def render(seed: int) -> RenderedView:
        return render_view(objects, table, realsense, noise=SensorNoise.realsense(), rng=np.random.default_rng(seed))

    first, again, other = render(5), render(5), render(6)
    for field in ("rgb", "depth", "label", "clean_depth"):
        assert getattr(first, field).tobytes() == getattr(again, field).tobytes(), field
    assert first.depth.tobytes() != other.depth.tobytes()
    assert first.rgb.tobytes() != other.rgb.tobytes()
    assert first.label.tobytes() == other.label.tobytes()  # labels and clean depth are noise-free
    assert first.clean_depth.tobytes() == other.clean_depth.tobytes()


def test_table_texture_seed(box_scene, realsense):
    objects, table = box_scene
    a = render_view(objects, table, realsense, table_texture_seed=1)
    b = render_view(objects, table, realsense, table_texture_seed=2)
    box = a.label > 0
    assert not np.array_equal(a.rgb[~box], b.rgb[~box])
    np.testing.assert_array_equal(a.rgb[box], b.rgb[box])
    points = np.random.default_rng(0).uniform(-0.5, 0.5, size=(1000, 2))
    albedo = wood_texture(points, 4)
    assert albedo.shape == (1000, 3) and np.all((albedo >= 0) & (albedo <= 1))
    np.testing.assert_array_equal(albedo, wood_texture(points, 4))
    assert albedo.std(axis=0).min() > 0.01  # it is a texture, not a flat colour


# --------------------------------------------------------------------------- helpers vs references
def test_stereo_occlusion_matches_a_reference_loop():
    rng = np.random.default_rng(2)
    depth = rng.choice([0.4, 0.5, 0.6, np.inf], size=(6, 40)) + rng.uniform(0, 0.01, size=(6, 40))
    focal_baseline = 30.0
    fast = _stereo_occluded(depth, focal_baseline)
    slow = np.zeros_like(fast)
    for r in range(depth.shape[0]):
        for c in range(depth.shape[1]):
            if not np.isfinite(depth[r, c]):
                u2 = c
            else:
                u2 = c - focal_baseline / depth[r, c]
            for c2 in range(c + 1, depth.shape[1]):
                other = c2 - (focal_baseline / depth[r, c2] if np.isfinite(depth[r, c2]) else 0.0)
                if other < u2 - 0.25:
                    slow[r, c] = True
    np.testing.assert_array_equal(fast, slow)
    assert fast.any() and not fast.all()


@pytest.mark.parametrize("mesh", [trimesh.creation.box(extents=(0.1, 0.2, 0.3)),
                                  trimesh.creation.icosphere(subdivisions=1),
                                  trimesh.creation.cylinder(radius=0.05, height=0.1, sections=12)])  # fmt: skip
def test_corner_normals_match_a_reference_loop(mesh):
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    normals = _face_normals(vertices, faces)
    fast = _corner_normals(vertices, faces, normals)
    slow = np.zeros_like(fast)
    threshold = np.cos(np.deg2rad(30.0))
    for i, face in enumerate(faces):
        for k, vertex in enumerate(face):
            total = np.zeros(3)
            for j, other in enumerate(faces):
                if vertex not in other or normals[i] @ normals[j] < threshold:
                    continue
                corner = list(other).index(vertex)
                a = vertices[other[(corner + 1) % 3]] - vertices[vertex]
                b = vertices[other[(corner + 2) % 3]] - vertices[vertex]
                angle = np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))
                total += angle * normals[j]
            slow[i, k] = total / np.linalg.norm(total)
    np.testing.assert_allclose(fast, slow, atol=1e-12)
    if len(faces) == 12:  # the box: every corner keeps its face's normal
        np.testing.assert_allclose(fast, np.repeat(normals[:, None], 3, axis=1), atol=1e-12)


# ------------------------------------------------------------------------------------ validation
def test_bad_inputs_are_rejected(box_scene, realsense):
    objects, table = box_scene
    box = trimesh.creation.box()
    with pytest.raises(ConfigError, match="rng"):
        render_view(objects, table, realsense, noise=SensorNoise.kinect())
    with pytest.raises(GeometryError, match="table_pose"):
        render_view(objects, np.eye(3), realsense)
    with pytest.raises(GeometryError, match="rigid"):
        render_view(objects, np.diag([2.0, 1.0, 1.0, 1.0]), realsense)
    with pytest.raises(GeometryError, match="object_id"):
        RenderObject(box.vertices, box.faces, table, 255)
    with pytest.raises(GeometryError, match="face indices"):
        RenderObject(box.vertices, box.faces + 100, table, 1)
    with pytest.raises(GeometryError, match="color"):
        RenderObject(box.vertices, box.faces, table, 1, (1.0, 2.0, 0.0))
    with pytest.raises(GeometryError, match="table_size"):
        render_view(objects, table, realsense, table_size=(0.0, 1.0))
    with pytest.raises(ConfigError, match="edge_hole_probability"):
        SensorNoise(0.0, 0.0, 0.0, edge_hole_probability=1.5)
    with pytest.raises(ConfigError, match="unknown camera"):
        SensorNoise.preset("zed")
