"""Submissions: formats, safe reading of folders and zips, validation (every problem at once), the writer."""

from __future__ import annotations

import json
import shutil
import stat
import zipfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from benchmark.cli import bench
from benchmark.protocol import GRASPNET_PLANAR_V1
from benchmark.submission import (
    FORMATS,
    LIMITS,
    ROW_CAP,
    Problem,
    Submission,
    SubmissionWriter,
    to_grasps6d,
    validate,
    view_path,
)
from graspnet_planar import CameraIntrinsics, Grasps6D, PlanarGrasps, RotationError, SubmissionError
from graspnet_planar.conversions import (
    grasps6d_from_dgcan_rects,
    grasps6d_from_graspnetapi_rects,
    grasps6d_from_rows,
    grasps6d_to_rows,
    planar_to_grasps6d,
)
from graspnet_planar.geometry.views import camera_tilt_deg
from graspnet_planar.sources.graspnet import GraspNetDataset

CAMERA = "realsense"
SCENES = [0, 1]
VIEWS = [0, 1, 2, 3]


@pytest.fixture(scope="module")
def ds(tiny_tree) -> GraspNetDataset:
    return GraspNetDataset(tiny_tree)


def random_planar(rng: np.random.Generator, n: int, camera: CameraIntrinsics, d=(0.4, 0.8)) -> PlanarGrasps:
    return PlanarGrasps(
        u=rng.uniform(100, camera.width - 100, n),
        v=rng.uniform(100, camera.height - 100, n),
        d=rng.uniform(*d, n) if isinstance(d, tuple) else np.full(n, d),
        w=rng.uniform(20, 80, n),
        h=rng.uniform(10, 30, n),
        theta=rng.uniform(-np.pi / 2, np.pi / 2, n),
        score=rng.uniform(0, 1, n),
    )


def write_all(path: Path, fmt: str, ds: GraspNetDataset, seed: int = 0, n: int = 12, **kwargs) -> Path:
    """A complete valid submission for scenes 0-1, views 0-3 of the tiny tree."""
    rng = np.random.default_rng(seed)
    with SubmissionWriter(path, fmt, camera=CAMERA, meta={"method": "test", "extra_data": False}, **kwargs) as w:
        for scene in SCENES:
            k = ds.intrinsics(scene, CAMERA)
            for view in VIEWS:
                w.write_view(scene, CAMERA, view, random_planar(rng, n, k), intrinsics=k)
    return path


def assert_close(a: Grasps6D, b: Grasps6D, atol: float) -> None:
    assert len(a) == len(b)
    for name in ("rotation", "translation", "width", "height", "depth", "score"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=atol, err_msg=name)


def run_validate(path: Path, ds: GraspNetDataset | None, **kwargs):
    with Submission.open(path) as sub:
        return validate(sub, dataset=ds, scenes=SCENES, camera=CAMERA, **kwargs)


# ----------------------------------------------------------------------------- formats and round trips
def test_formats_table() -> None:
    assert list(FORMATS) == ["planar-v1", "dgcan-rect", "graspnetapi-rect", "graspnet-6dof"]
    assert [s.num_columns for s in FORMATS.values()] == [7, 8, 7, 17]
    assert FORMATS["planar-v1"].columns == ("u", "v", "d", "w", "h", "theta", "score")
    assert FORMATS["graspnetapi-rect"].needs_depth_image and not FORMATS["dgcan-rect"].needs_depth_image
    assert ROW_CAP == 10_000


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_round_trip_writer_open_validate_convert(fmt, ds, tmp_path) -> None:
    path = write_all(tmp_path / "pred", fmt, ds, seed=1)
    rng = np.random.default_rng(1)  # the same grasps as write_all wrote
    with Submission.open(path) as sub:
        assert sub.kind == "folder" and sub.format == fmt
        assert sub.meta == {"schema": 1, "format": fmt, "camera": CAMERA, "method": "test", "extra_data": False}
        assert sorted(sub.files()) == [(s, CAMERA, v) for s in SCENES for v in VIEWS]
        report = validate(sub, dataset=ds, scenes=SCENES, camera=CAMERA)
        assert list(report) == []
        assert (report.views, report.grasps) == (8, 96)
        for scene in SCENES:
            k = ds.intrinsics(scene, CAMERA)
            for view in VIEWS:
                original = random_planar(rng, 12, k)
                array = sub.load_view(scene, CAMERA, view)
                assert array.dtype == np.float32 and array.shape == (12, FORMATS[fmt].num_columns)
                before = array.copy()
                depth = ds.depth(scene, CAMERA, view)
                got = to_grasps6d(array, fmt, camera_intrinsics=k, depth_image=depth)
                np.testing.assert_array_equal(array, before)
                a = array.astype(np.float64)
                if fmt == "planar-v1":
                    direct = planar_to_grasps6d(
                        PlanarGrasps(
                            u=a[:, 0],
                            v=a[:, 1],
                            d=a[:, 2],
                            w=a[:, 3],
                            h=a[:, 4],
                            theta=a[:, 5],
                            score=a[:, 6],
                            source_index=np.arange(12),
                        ),
                        k,
                        grasp_depth=0.02,
                    )
                elif fmt == "dgcan-rect":
                    direct = grasps6d_from_dgcan_rects(a, k)
                elif fmt == "graspnetapi-rect":
                    direct = grasps6d_from_graspnetapi_rects(a, k, depth_image=depth)
                else:
                    direct = grasps6d_from_rows(a)
                assert got == direct
                if fmt != "graspnetapi-rect":  # no depth column: only recovered where the depth image agrees
                    assert_close(got, planar_to_grasps6d(original, k), atol=2e-5)


def test_graspnetapi_rects_recover_the_grasps_on_a_matching_depth_image(tmp_path) -> None:
    k = CameraIntrinsics.realsense()
    planar = random_planar(np.random.default_rng(3), 20, k, d=0.52)
    with SubmissionWriter(tmp_path / "p", "graspnetapi-rect", camera=CAMERA) as w:
        w.write_view(0, CAMERA, 0, planar)
    with Submission.open(tmp_path / "p") as sub:
        rects = sub.load_view(0, CAMERA, 0)
    flat = np.full((720, 1280), 500, np.uint16)  # the surface under every centre is at d − 0.02
    got = to_grasps6d(rects, "graspnetapi-rect", camera_intrinsics=k, depth_image=flat)
    assert_close(got, planar_to_grasps6d(planar, k), atol=2e-5)
    with pytest.raises(SubmissionError, match="depth image"):
        to_grasps6d(rects, "graspnetapi-rect", camera_intrinsics=k)


def test_writer_takes_grasps6d_and_arrays(tmp_path) -> None:
    k = CameraIntrinsics.realsense()
    planar = random_planar(np.random.default_rng(4), 5, k)
    six = planar_to_grasps6d(planar, k)
    rows = grasps6d_to_rows(six)
    rows_before = rows.copy()
    with SubmissionWriter(tmp_path / "a.zip", "graspnet-6dof", camera=CAMERA) as w:
        w.write_view(0, CAMERA, 0, six)
        w.write_view(0, CAMERA, 1, rows)
        with pytest.raises(SubmissionError, match="already written"):
            w.write_view(0, CAMERA, 1, rows)
        with pytest.raises(SubmissionError, match="not 'kinect'"):
            w.write_view(0, "kinect", 2, rows)
        with pytest.raises(SubmissionError, match=r"\(n, 17\)"):
            w.write_view(0, CAMERA, 3, rows[:, :7])
    np.testing.assert_array_equal(rows, rows_before)
    with SubmissionWriter(tmp_path / "b", "planar-v1", camera=CAMERA) as w:
        w.write_view(0, CAMERA, 0, six)  # top-down 6-DoF grasps become rectangles
    with Submission.open(tmp_path / "a.zip") as a, Submission.open(tmp_path / "b") as b:
        assert a.kind == "zip"
        np.testing.assert_array_equal(a.load_view(0, CAMERA, 0), a.load_view(0, CAMERA, 1))
        back = to_grasps6d(b.load_view(0, CAMERA, 0), "planar-v1", camera_intrinsics=k)
        assert_close(back, six, atol=2e-5)


def test_writer_is_atomic_and_refuses_bad_meta(tmp_path) -> None:
    with pytest.raises(SubmissionError, match="format"):
        SubmissionWriter(tmp_path / "x", "rects", camera=CAMERA)
    with pytest.raises(SubmissionError, match="may not set format"):
        SubmissionWriter(tmp_path / "x", camera=CAMERA, meta={"format": "graspnet-6dof"})
    with pytest.raises(SubmissionError, match="extra_data"):
        SubmissionWriter(tmp_path / "x", camera=CAMERA, meta={"extra_data": "no"})
    with pytest.raises(RuntimeError), SubmissionWriter(tmp_path / "x", camera=CAMERA) as w:
        w.write_view(0, CAMERA, 0, np.zeros((0, 7)))
        assert not (tmp_path / "x").exists()
        raise RuntimeError("model crashed")
    assert list(tmp_path.iterdir()) == []  # nothing half-written is left behind
    SubmissionWriter(tmp_path / "x", camera=CAMERA).close()
    with pytest.raises(SubmissionError, match="exists"):
        SubmissionWriter(tmp_path / "x", camera=CAMERA)
    SubmissionWriter(tmp_path / "x", camera=CAMERA, overwrite=True).close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_empty_views_are_valid(fmt, ds, tmp_path) -> None:
    k = CameraIntrinsics.realsense()
    with SubmissionWriter(tmp_path / "p", fmt, camera=CAMERA) as w:
        for scene in SCENES:
            for view in VIEWS:
                grasps = PlanarGrasps.empty() if view % 2 else np.zeros((0, FORMATS[fmt].num_columns))
                w.write_view(scene, CAMERA, view, grasps)
    with Submission.open(tmp_path / "p") as sub:
        report = validate(sub, dataset=ds, scenes=SCENES, camera=CAMERA)
        assert list(report) == [] and (report.views, report.grasps) == (8, 0)
        array = sub.load_view(0, CAMERA, 0)
        assert array.shape == (0, FORMATS[fmt].num_columns)
        got = to_grasps6d(array, fmt, camera_intrinsics=k, depth_image=np.zeros((720, 1280), np.uint16))
        assert len(got) == 0 and got.rotation.shape == (0, 3, 3)


# ----------------------------------------------------------------------------- folder vs zip
def zip_folder(folder: Path, out: Path, prefix: str = "") -> Path:
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for p in sorted(folder.rglob("*")):
            zf.write(p, prefix + p.relative_to(folder).as_posix())  # folders become directory entries
    return out


def test_folder_and_zip_have_the_same_sha256_and_problems(ds, tmp_path) -> None:
    folder = write_all(tmp_path / "pred", "planar-v1", ds, seed=2)
    zipped = write_all(tmp_path / "pred.zip", "planar-v1", ds, seed=2)
    with Submission.open(folder) as a, Submission.open(zipped) as b:
        assert len(a.sha256) == 64 and a.sha256 == b.sha256
    # break the folder, then zip it flat and under a top-level folder (zip -r pred.zip pred/)
    (folder / view_path(1, CAMERA, 2)).unlink()
    (folder / "README.md").write_text("hello")
    bad = np.load(folder / view_path(0, CAMERA, 1))
    bad[4, 2] = np.nan
    np.save(folder / view_path(0, CAMERA, 1), bad)
    zips = [zip_folder(folder, tmp_path / "flat.zip"), zip_folder(folder, tmp_path / "nested.zip", "pred/")]
    with Submission.open(folder) as sub:
        digest, problems = sub.sha256, validate(sub, dataset=ds, scenes=SCENES, camera=CAMERA)
    assert [(p.file, p.row) for p in problems] == [
        ("README.md", None),
        ("scene_0000/realsense/0001.npy", 4),
        ("scene_0001/realsense/0002.npy", None),
    ]
    for z in zips:
        with Submission.open(z) as sub:
            assert sub.sha256 == digest
            assert list(validate(sub, dataset=ds, scenes=SCENES, camera=CAMERA)) == list(problems)


def test_sha256_is_sha256sum_over_the_sorted_files(ds, tmp_path) -> None:
    import hashlib

    folder = write_all(tmp_path / "pred", "dgcan-rect", ds, n=3)
    files = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
    text = "".join(f"{hashlib.sha256((folder / f).read_bytes()).hexdigest()}  {f}\n" for f in files)
    with Submission.open(folder) as sub:
        assert sub.sha256 == hashlib.sha256(text.encode()).hexdigest()


# ----------------------------------------------------------------------------- every problem at once
class _Trap:
    """Unpickling this creates a file: proof that a pickle was (not) loaded."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def broken_submission(root: Path, fmt: str, k: CameraIntrinsics, marker: Path) -> Path:
    root.mkdir()
    (root / "submission.json").write_text(
        json.dumps({"schema": 1, "format": fmt, "camera": CAMERA, "extra_data": "no"})
    )
    planar = random_planar(np.random.default_rng(5), 12, k)
    good = FORMATS[fmt].from_grasps(planar, k, 0.02).astype(np.float32)

    def save(scene, view, array, camera=CAMERA, allow_pickle=False):
        path = root / view_path(scene, camera, view)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, array, allow_pickle=allow_pickle)

    rows = good.copy()
    rows[3, 2] = np.nan
    if fmt == "graspnet-6dof":
        rows[5, 1] = -0.01  # width, metres
        rows[7, 4:13] *= 1.1  # a scaled rotation
    else:
        rows[5, 3] = -10.0  # w, pixels
        rows[7, 0] = 2000.0  # u outside the 1280-pixel image
    save(0, 0, rows)
    # view 0001 of scene 0 is missing
    save(0, 2, good[:, :-1])
    save(0, 3, np.zeros((ROW_CAP + 1, good.shape[1]), np.float32))
    save(1, 0, np.array([_Trap(marker)], dtype=object), allow_pickle=True)
    for view in (1, 2, 3):
        save(1, view, good)
    save(2, 0, good)  # scene 2 is not evaluated
    save(0, 0, good, camera="kinect")
    (root / "notes.txt").write_text("my notes")
    return root


@pytest.mark.parametrize("fmt", ["graspnet-6dof", "planar-v1"])
def test_every_problem_is_reported_at_once(fmt, ds, tmp_path) -> None:
    marker = tmp_path / "unpickled"
    root = broken_submission(tmp_path / "pred", fmt, ds.intrinsics(0, CAMERA), marker)
    report = run_validate(root, ds)
    geometry = (
        [(5, "width -0.01 m is negative"), (7, "rotation is not proper orthonormal: max |RᵀR − I| = 0.21")]
        if fmt == "graspnet-6dof"
        else [(5, "width -10 px is negative"), (7, "centre (2000.0, ")]
    )
    expected = [
        ("notes.txt", None, "unexpected file"),
        ("scene_0000/kinect/0000.npy", None, "extra file: camera 'kinect', but the evaluation is for 'realsense'"),
        ("scene_0000/realsense/0000.npy", 3, "non-finite "),
        *(("scene_0000/realsense/0000.npy", row, text) for row, text in geometry),
        ("scene_0000/realsense/0001.npy", None, "missing: every expected view needs a file"),
        ("scene_0000/realsense/0002.npy", None, "shape (12, "),
        ("scene_0000/realsense/0003.npy", None, "10,001 rows, over the cap of 10,000 per view"),
        ("scene_0001/realsense/0000.npy", None, "holds Python objects (a pickled object array)"),
        ("scene_0002/realsense/0000.npy", None, "extra file: scene 2 is not evaluated"),
        ("submission.json", None, "\"extra_data\" must be true or false, got 'no'"),
    ]
    assert [(p.file, p.row) for p in report] == [(f, r) for f, r, _ in expected], "\n".join(map(str, report))
    for problem, (_, _, text) in zip(report, expected, strict=True):
        assert text in problem.message, str(problem)
    assert not marker.exists()  # the pickle was never loaded
    assert str(report[2]).startswith("scene_0000/realsense/0000.npy row 3: non-finite ")
    assert (report.views, report.grasps) == (4, 48)


def test_problem_str() -> None:
    assert str(Problem("scene_0100/realsense/0003.npy", 17, "width -0.01 m is negative")) == (
        "scene_0100/realsense/0003.npy row 17: width -0.01 m is negative"
    )
    assert str(Problem("submission.json", None, 'missing "format"')) == 'submission.json: missing "format"'


def single_view(tmp_path: Path, fmt: str, array: np.ndarray, name="p") -> Path:
    with SubmissionWriter(tmp_path / name, fmt, camera=CAMERA) as w:
        w.write_view(0, CAMERA, 0, array)
    return tmp_path / name


def validate_one(path: Path, ds=None):
    with Submission.open(path) as sub:
        return validate(sub, dataset=ds, scenes=[0], camera=CAMERA, views={0: [0]})


def test_many_bad_rows_are_listed_then_counted(tmp_path) -> None:
    rows = np.tile(
        FORMATS["planar-v1"].from_grasps(
            random_planar(np.random.default_rng(0), 1, CameraIntrinsics.realsense()), CameraIntrinsics.realsense(), 0.02
        ),
        (30, 1),
    )
    rows[:15, 2] = np.inf
    report = validate_one(single_view(tmp_path, "planar-v1", rows))
    assert [p.row for p in report] == [None, *range(LIMITS.rows_listed)]
    assert report[0].message == "5 more rows with NaN or infinity (the first 10 are listed)"
    assert report[1].message == "non-finite d = inf"


def test_row_bounds_of_each_format(ds, tmp_path) -> None:
    k = ds.intrinsics(0, CAMERA)
    planar = random_planar(np.random.default_rng(6), 6, k)
    p = FORMATS["planar-v1"].from_grasps(planar, k, 0.02)
    p[0, 2], p[1, 2], p[2, 3], p[3, 4], p[4, 4] = 0.05, 3.5, 1000.0, -1.0, 1000.0
    report = validate_one(single_view(tmp_path, "planar-v1", p, "a"), ds)
    assert [(q.row, q.message.split(" is ")[0]) for q in report] == [
        (0, "fingertip depth d 0.05 m"),
        (1, "fingertip depth d 3.5 m"),
        (2, f"width {1000 * p[2, 2] / k.fx:.4g} m (1000 px)"),
        (3, "height -1 px"),
        (4, f"height {1000 * p[4, 2] / k.fx:.4g} m (1000 px)"),
    ]
    r = FORMATS["dgcan-rect"].from_grasps(planar, k, 0.02)
    r[0, 7], r[1, 6], r[2, 4], r[3, 2] = 50.0, 1.5, -3.0, r[3, 0] + 2000.0
    report = validate_one(single_view(tmp_path, "dgcan-rect", r, "b"), ds)
    r32 = r.astype(np.float32).astype(np.float64)  # as stored
    z = r32[3, 7] / 1000 - 0.02  # the grasp point's depth
    width = 2 * z * np.hypot((r32[3, 2] - r32[3, 0]) / k.fx, (r32[3, 3] - r32[3, 1]) / k.fy)
    assert [(q.row, q.message) for q in report] == [
        (0, "depth_mm 50 (fingertip depth 0.05 m) is outside (0.1, 3) m"),
        (1, "object_id 1.5 is not an integer"),
        (2, "height -3 px is negative"),
        (3, f"width {width:.4g} m (at depth_mm/1000 − 0.02) is over 0.3 m (a unit or decoding mistake?)"),
    ]
    g = FORMATS["graspnet-6dof"].from_grasps(planar, k, 0.02)
    g[0, 1], g[1, 2], g[2, 3], g[3, 15] = 0.5, 0.5, -0.01, -0.4
    g[4, 4:13] = np.diag([1.0, 1.0, -1.0]).ravel()  # a reflection: orthonormal but det −1
    report = validate_one(single_view(tmp_path, "graspnet-6dof", g, "c"), ds)
    assert [(q.row, q.message.split(" is ")[0]) for q in report] == [
        (0, "width 0.5 m"),
        (1, "height 0.5 m"),
        (2, "depth -0.01 m"),
        (3, "fingertip depth (t + depth·approach)_z -0.38 m"),
        (4, "rotation"),
    ]
    assert "det = -1" in report[4].message
    a = FORMATS["graspnetapi-rect"].from_grasps(planar, k, 0.02)
    a[0, 2] += 3000.0
    assert [q.row for q in validate_one(single_view(tmp_path, "graspnetapi-rect", a, "d"), ds)] == [0]
    assert list(validate_one(tmp_path / "d")) == []  # no depth image: no metric sizes to check


def test_accepted_rotation_tolerance_matches_grasps6d(tmp_path) -> None:
    k = CameraIntrinsics.realsense()
    g = FORMATS["graspnet-6dof"].from_grasps(random_planar(np.random.default_rng(7), 2, k), k, 0.02)
    g[0, 4:13] *= 1 + 4e-6  # |RᵀR − I| ≈ 8e-6 < 1e-5: accepted and convertible
    g[1, 4:13] *= 1 + 6e-6  # ≈ 1.2e-5: refused, as Grasps6D (and graspnetAPI) would
    path = single_view(tmp_path, "graspnet-6dof", g)
    assert [p.row for p in validate_one(path)] == [1]
    with Submission.open(path) as sub:
        stored = sub.load_view(0, CAMERA, 0)
    assert len(to_grasps6d(stored[:1], "graspnet-6dof", camera_intrinsics=k)) == 1
    with pytest.raises(RotationError):
        to_grasps6d(stored, "graspnet-6dof", camera_intrinsics=k)


def test_dtypes(tmp_path) -> None:
    root = single_view(tmp_path, "planar-v1", np.zeros((0, 7)))
    np.save(root / view_path(0, CAMERA, 0), np.zeros((2, 7), np.int64))
    expected = "dtype int64 is not accepted (planar-v1 takes float32 or float64)"
    assert [p.message for p in validate_one(root)] == [expected]
    np.save(root / view_path(0, CAMERA, 0), np.array([[300, 300, 0.5, 10, 10, 0, 1]] * 2, dtype=">f8"))
    assert list(validate_one(root)) == []
    (root / view_path(0, CAMERA, 0)).write_bytes(b"not numpy at all")
    assert "not a .npy file" in validate_one(root)[0].message


# ----------------------------------------------------------------------------- submission.json
@pytest.mark.parametrize(
    ("meta", "message"),
    [
        (None, "missing (it declares the format"),
        ("{not json", "not valid UTF-8 JSON"),
        ("[1, 2]", "must be a JSON object, got list"),
        ({"schema": 1, "camera": CAMERA}, 'missing "format"'),
        ({"schema": 1, "format": "rect", "camera": CAMERA}, "unknown \"format\" 'rect'"),
        ({"schema": 2, "format": "planar-v1", "camera": CAMERA}, '"schema" is 2; this toolkit reads schema 1'),
        ({"format": "planar-v1", "camera": CAMERA}, 'missing "schema"'),
        ({"schema": 1, "format": "planar-v1", "camera": "kinect"}, "\"camera\" is 'kinect', but the evaluation is for"),
        ({"schema": 1, "format": "planar-v1", "camera": CAMERA, "paper_url": "ftp://x"}, "must be an http(s) URL"),
    ],
)
def test_bad_submission_json(meta, message, tmp_path) -> None:
    root = single_view(tmp_path, "planar-v1", np.zeros((0, 7)))
    if meta is None:
        (root / "submission.json").unlink()
    else:
        (root / "submission.json").write_text(meta if isinstance(meta, str) else json.dumps(meta))
    report = validate_one(root)
    assert [(p.file, p.row) for p in report] == [("submission.json", None)]
    assert message in report[0].message


# ----------------------------------------------------------------------------- unsafe inputs
def make_zip(path: Path, entries: list[tuple[zipfile.ZipInfo | str, bytes]]) -> Path:
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for info, data in entries:
            zf.writestr(info, data)
    return path


def valid_entries(tmp_path: Path) -> list[tuple[str, bytes]]:
    root = single_view(tmp_path, "planar-v1", np.zeros((0, 7)), name="src")
    return [(p.relative_to(root).as_posix(), p.read_bytes()) for p in sorted(root.rglob("*")) if p.is_file()]


def test_zip_slip_absolute_and_backslash_entries_are_refused(tmp_path) -> None:
    entries = valid_entries(tmp_path)
    path = make_zip(
        tmp_path / "s.zip",
        [
            *entries,
            ("../evil.npy", b"x"),
            ("/etc/evil.npy", b"x"),
            ("scene_0000\\..\\..\\evil.npy", b"x"),
            ("C:/evil.npy", b"x"),
        ],
    )
    with Submission.open(path) as sub:
        assert sorted(sub.files()) == [(0, CAMERA, 0)]
        report = validate(sub, scenes=[0], camera=CAMERA, views={0: [0]})
    assert [p.file for p in report] == ["../evil.npy", "/etc/evil.npy", "C:/evil.npy", "scene_0000\\..\\..\\evil.npy"]
    assert all("escapes the submission root" in p.message for p in report)
    assert not (tmp_path.parent / "evil.npy").exists()


def test_symlinks_are_refused_in_folders_and_zips(tmp_path) -> None:
    outside = tmp_path / "secret.npy"
    np.save(outside, np.zeros((0, 7)))
    root = single_view(tmp_path, "planar-v1", np.zeros((0, 7)))
    (root / view_path(0, CAMERA, 0)).unlink()
    (root / view_path(0, CAMERA, 0)).symlink_to(outside)
    (root / "scene_0001").symlink_to(root / "scene_0000", target_is_directory=True)
    report = validate_one(root)
    assert [(p.file, p.row) for p in report] == [("scene_0000/realsense/0000.npy", None), ("scene_0001", None)]
    assert all("symbolic link" in p.message for p in report)  # refused, and not also reported missing
    link = zipfile.ZipInfo(view_path(0, CAMERA, 0))
    link.external_attr = (stat.S_IFLNK | 0o777) << 16
    meta = [(n, b) for n, b in valid_entries(tmp_path) if n == "submission.json"]
    with Submission.open(make_zip(tmp_path / "l.zip", [*meta, (link, str(outside).encode())])) as sub:
        assert sub.files() == {}
        report = validate(sub, scenes=[0], camera=CAMERA, views={0: [0]})
    assert [(p.file, "symbolic-link entry" in p.message) for p in report] == [("scene_0000/realsense/0000.npy", True)]


def test_zip_bombs_are_refused_from_the_directory_without_extracting(tmp_path, monkeypatch) -> None:
    entries = dict(valid_entries(tmp_path))
    huge = view_path(0, CAMERA, 1)  # declares 64 MiB, compresses ~1000:1
    dense = view_path(0, CAMERA, 2)  # under the size limit, but 1000:1
    path = make_zip(tmp_path / "bomb.zip", [*entries.items(), (huge, bytes(64 * 2**20)), (dense, bytes(2**20))])
    assert path.stat().st_size < 200_000
    opened: list[str] = []
    real_open = zipfile.ZipFile.open

    def spy(self, name, *args, **kwargs):
        opened.append(name if isinstance(name, str) else name.filename)
        return real_open(self, name, *args, **kwargs)

    monkeypatch.setattr(zipfile.ZipFile, "open", spy)
    with Submission.open(path) as sub:
        report = validate(sub, scenes=[0], camera=CAMERA, views={0: [0, 1, 2]})
        sub.sha256  # noqa: B018  (hashing reads only the accepted entries)
    assert huge not in opened and dense not in opened
    with zipfile.ZipFile(path) as zf:
        ratio = {name: zf.getinfo(name).file_size / zf.getinfo(name).compress_size for name in (huge, dense)}
    assert min(ratio.values()) > 500
    assert [(p.file, p.message.split(";")[0]) for p in report] == [
        (huge, f"compression ratio {ratio[huge]:,.0f}:1 is over the limit of 100:1 (a zip bomb?)"),
        (huge, "declares 67,108,864 bytes uncompressed, over the per-entry limit of 16,777,216"),
        (dense, f"compression ratio {ratio[dense]:,.0f}:1 is over the limit of 100:1 (a zip bomb?)"),
    ]


def test_an_entry_is_never_read_past_its_declared_size(tmp_path) -> None:
    import struct

    path = make_zip(tmp_path / "lie.zip", valid_entries(tmp_path))
    name = view_path(0, CAMERA, 0)
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(name)
    raw = bytearray(path.read_bytes())
    struct.pack_into("<I", raw, info.header_offset + 22, 16)  # local header: "16 bytes uncompressed"
    central = raw.index(b"PK\x01\x02")
    while raw[central + 46 : central + 46 + len(name)] != name.encode():
        central = raw.index(b"PK\x01\x02", central + 4)
    struct.pack_into("<I", raw, central + 24, 16)  # central directory: the same lie
    path.write_bytes(bytes(raw))
    assert info.file_size > 16
    with Submission.open(path) as sub:
        report = validate(sub, scenes=[0], camera=CAMERA, views={0: [0]})
    assert [(p.file, p.message.split(" (")[0]) for p in report] == [(name, "cannot read")]


def test_zip_total_size_limit(tmp_path) -> None:
    from benchmark.submission import SubmissionLimits

    path = zip_folder(single_view(tmp_path, "planar-v1", np.zeros((0, 7))), tmp_path / "p.zip")
    with Submission.open(path, limits=SubmissionLimits(max_total_bytes=100)) as sub:
        assert sub.files() == {}
        assert [(p.file, "over the limit of 100" in p.message) for p in sub.problems] == [("p.zip", True)]


def test_duplicate_zip_entries_are_refused(tmp_path) -> None:
    entries = valid_entries(tmp_path)
    other = entries[0][1]
    with pytest.warns(UserWarning, match="Duplicate name"):
        path = make_zip(tmp_path / "d.zip", [*entries, (view_path(0, CAMERA, 0), other)])
    with Submission.open(path) as sub:
        assert sub.files() == {}
        report = validate(sub, scenes=[0], camera=CAMERA, views={0: [0]})
        with pytest.raises(SubmissionError, match="no file"):
            sub.load_view(0, CAMERA, 0)
    assert [(p.file, p.message.split(";")[0]) for p in report] == [
        ("scene_0000/realsense/0000.npy", "duplicate entry (2 copies")
    ]


def test_not_a_submission(tmp_path) -> None:
    with pytest.raises(SubmissionError, match="no such submission"):
        Submission.open(tmp_path / "nothing")
    (tmp_path / "a.zip").write_bytes(b"PK\x03\x04 this is not a zip")
    with pytest.raises(SubmissionError, match="not a readable zip"):
        Submission.open(tmp_path / "a.zip")
    (tmp_path / "b.txt").write_text("hello")
    with pytest.raises(SubmissionError, match="not a readable zip"):
        Submission.open(tmp_path / "b.txt")


def test_load_view_refuses_what_validate_reports(tmp_path) -> None:
    root = single_view(tmp_path, "planar-v1", np.zeros((0, 7)))
    np.save(root / view_path(0, CAMERA, 0), np.zeros((3, 8), np.float32))
    with Submission.open(root) as sub, pytest.raises(SubmissionError, match=r"shape \(3, 8\) is not \(n, 7\)"):
        sub.load_view(0, CAMERA, 0)


# ----------------------------------------------------------------------------- inputs never modified
def test_validation_and_conversion_never_modify_inputs(ds, tmp_path) -> None:
    root = broken_submission(tmp_path / "pred", "graspnet-6dof", ds.intrinsics(0, CAMERA), tmp_path / "m")
    files = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    first = run_validate(root, ds)
    assert list(run_validate(root, ds)) == list(first)
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == files
    k = CameraIntrinsics.realsense()
    for fmt in FORMATS:
        rows = FORMATS[fmt].from_grasps(random_planar(np.random.default_rng(8), 4, k), k, 0.02)
        rows.setflags(write=False)
        before = rows.copy()
        to_grasps6d(rows, fmt, camera_intrinsics=k, depth_image=np.full((720, 1280), 500, np.uint16))
        np.testing.assert_array_equal(rows, before)


# ----------------------------------------------------------------------------- protocol and CLI
def test_planar_protocol_requires_only_low_tilt_views(ds, tmp_path) -> None:
    selected = {s: [v for v in VIEWS if camera_tilt_deg(ds.camera_to_table(s, CAMERA))[v] < 15.0] for s in SCENES}
    with SubmissionWriter(tmp_path / "p", "planar-v1", camera=CAMERA) as w:
        for scene, views in selected.items():
            for view in views:
                w.write_view(scene, CAMERA, view, PlanarGrasps.empty())
    assert list(run_validate(tmp_path / "p", ds, protocol=GRASPNET_PLANAR_V1)) == []
    missing = sum(len(VIEWS) - len(v) for v in selected.values())
    assert len(run_validate(tmp_path / "p", ds)) == missing


def test_cli_validate(ds, tiny_tree, tmp_path) -> None:
    good = write_all(tmp_path / "good.zip", "planar-v1", ds)
    bad = broken_submission(tmp_path / "bad", "graspnet-6dof", ds.intrinsics(0, CAMERA), tmp_path / "m")
    args = ["--root", str(tiny_tree), "--camera", CAMERA, "--split", "custom", "--scenes", "0-1"]
    result = CliRunner().invoke(bench, ["validate", str(good), *args])
    assert result.exit_code == 0, result.output
    assert result.output.splitlines()[0] == "OK: 8 views, 96 grasps"
    result = CliRunner().invoke(bench, ["validate", str(bad), *args])
    assert result.exit_code == 1
    lines = result.output.splitlines()
    assert (
        lines[0] == "notes.txt: unexpected file (a submission holds only submission.json and "
        "scene_XXXX/<camera>/NNNN.npy files)"
    )
    assert "scene_0000/realsense/0000.npy row 5: width -0.01 m is negative" in lines
    assert lines[-1] == f"FAILED: 11 problems in 9 files of {bad}"
    result = CliRunner().invoke(bench, ["validate", str(tmp_path / "good.zip"), "--camera", CAMERA, "--split", "test"])
    assert result.exit_code == 1 and "scene_0100/realsense/0000.npy: missing" in result.output
    lines = result.output.splitlines()
    assert "scene_0100/realsense: 246 more views missing (the first 10 are listed): 10-255" in lines
    assert lines[-1] == f"FAILED: {90 * 11 + 8} problems in {90 * 11 + 8} files of {good}"  # + 8 extra files
    (tmp_path / "junk.zip").write_bytes(b"junk")
    result = CliRunner().invoke(bench, ["validate", str(tmp_path / "junk.zip"), "--camera", CAMERA])
    assert result.exit_code == 2 and "not a readable zip" in result.output
    result = CliRunner().invoke(bench, ["validate", str(good), "--camera", CAMERA, "--split", "custom"])
    assert result.exit_code == 2 and "--split custom needs --scenes" in result.output
    shutil.rmtree(bad)


# ----------------------------------------------------------------------------- hardening (issue 15, case 2)
def _good_row() -> np.ndarray:
    k = CameraIntrinsics.realsense()
    return FORMATS["planar-v1"].from_grasps(random_planar(np.random.default_rng(1), 1, k), k, 0.02)


@pytest.mark.parametrize("digit", ["\uff10", "\u0660", "\u09e6"])  # full-width, Arabic-Indic, Bengali zero
def test_case2_look_alike_digits_do_not_shadow_a_view(digit, tmp_path) -> None:
    """A view name with a non-ASCII digit is an unexpected file, never view 0; the real 0000.npy is checked."""
    bad = np.repeat(_good_row(), 3, axis=0)
    bad[:, 2] = np.nan
    root = single_view(tmp_path, "planar-v1", bad)
    np.save(root / "scene_0000" / CAMERA / f"{digit}000.npy", _good_row().astype(np.float32), allow_pickle=False)
    for path in (root, zip_folder(root, tmp_path / "p.zip")):
        with Submission.open(path) as sub:
            assert list(sub.files().values()) == [view_path(0, CAMERA, 0)]
        report = validate_one(path)
        files = {p.file for p in report}
        assert f"scene_0000/{CAMERA}/{digit}000.npy" in files  # refused as an unexpected file
        assert view_path(0, CAMERA, 0) in files  # and the NaN rows of the real file are reported
        assert any("non-finite" in p.message for p in report if p.file == view_path(0, CAMERA, 0))


def test_case2_look_alike_scene_folder_and_trailing_newline_names_are_refused(tmp_path) -> None:
    """``scene_０000`` is not scene 0, and ``0000.npy\\n`` (``$`` matches before a newline) is not view 0."""
    entries = valid_entries(tmp_path)
    good = dict(entries)[view_path(0, CAMERA, 0)]
    nan = io_npy(np.full((2, 7), np.nan, np.float32))
    path = make_zip(tmp_path / "s.zip", [
        ("submission.json", dict(entries)["submission.json"]),
        (view_path(0, CAMERA, 0), nan),
        (view_path(0, CAMERA, 0) + "\n", good),
        (f"scene_\uff10000/{CAMERA}/0000.npy", good),
    ])  # fmt: skip
    with Submission.open(path) as sub:
        assert sub.files() == {(0, CAMERA, 0): view_path(0, CAMERA, 0)}
        report = validate(sub, scenes=[0], camera=CAMERA, views={0: [0]})
    messages = {(p.file, p.message.split(" (")[0]) for p in report if p.row is None}
    assert (view_path(0, CAMERA, 0) + "\n", "unexpected file") in messages
    assert (f"scene_\uff10000/{CAMERA}/0000.npy", "unexpected file") in messages
    assert any(p.file == view_path(0, CAMERA, 0) and "non-finite" in p.message for p in report)


def io_npy(array: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def test_implausible_6dof_rows_are_warnings_under_graspnet_1billion_and_refusals_elsewhere(ds, tmp_path) -> None:
    """graspnetAPI scores fingertips under 10 cm from the camera or behind it and absurd widths; so
    does graspnet-1billion-v1 (as warnings), while the planar track keeps refusing them."""
    from benchmark.protocol import GRASPNET_1BILLION_V1, GRASPNET_PLANAR_V1
    from graspnet_planar.conversions import top_down_rotation

    rng = np.random.default_rng(4)
    with SubmissionWriter(tmp_path / "p", "graspnet-6dof", camera=CAMERA) as w:
        for scene in SCENES:
            for view in VIEWS:
                n = 6
                z = np.array([0.5, 0.6, 0.05, -0.2, 0.55, 0.5])  # rows 2, 3: near / behind the camera
                grasps = Grasps6D(
                    rotation=top_down_rotation(rng.uniform(-1, 1, n)),
                    translation=np.column_stack([rng.uniform(-0.05, 0.05, (n, 2)), z - 0.02]),
                    width=np.array([0.05, 0.04, 0.05, 0.05, 0.5, 0.03]),  # row 4: 0.5 m wide
                    depth=np.full(n, 0.02),
                    score=np.array([0.9, 0.0, 0.5, 0.4, 0.3, 0.0]),
                )
                w.write_view(scene, CAMERA, view, grasps)
    lenient = run_validate(tmp_path / "p", ds, protocol=GRASPNET_1BILLION_V1)
    assert list(lenient) == []
    assert {(p.row, p.warning) for p in lenient.warnings} == {(2, True), (3, True), (4, True)}
    assert len(lenient.warnings) == 3 * len(SCENES) * len(VIEWS)
    assert "warning: " in str(lenient.warnings[0])
    strict = run_validate(tmp_path / "p", ds, protocol=GRASPNET_PLANAR_V1)
    assert {p.row for p in strict} == {2, 3, 4} and not strict.warnings
