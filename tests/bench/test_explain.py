"""benchmark.explain: per-grasp verdicts (hand cases on the evaluator's box world) and the Foxglove
explanation file of ``bench score --explain`` (decoded with mcap-protobuf-support only)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from test_evaluate import BOX, CAMERA_Z, P, box_finder, box_world, top_grasps  # noqa: F401  (box_finder: fixture)
from test_score import label_pred, shards  # noqa: F401  (fixtures)

from benchmark.evaluate import ViewEvaluation, evaluate_view
from benchmark.explain import VERDICT_COLORS, VERDICTS, grasp_verdicts
from graspnet_planar.cli import main


def test_verdicts_of_the_reference_example(box_finder):  # noqa: F811
    """test_evaluate's hand example (μ 0.2, μ 0.8, a collision, a grasp 25 cm away) plus a copy
    1 mm off the best grasp with a lower score (NMS removes it)."""
    gt = box_world(box_finder, [0.0, 0.0, CAMERA_Z])
    top = CAMERA_Z - BOX / 2
    grasps = top_grasps(
        angles_deg=[0.0, 35.0, 90.0, 0.0, 0.0],
        translations=[[0, 0, top], [0, 0, top], [0, 0, top], [0.25, 0, top], [0.001, 0, top]],
        widths=[0.06, 0.06, 0.03, 0.06, 0.06],
        scores=[0.9, 0.8, 0.7, 0.6, 0.85],
    )
    ev = evaluate_view(grasps, gt, 0, P)
    v = grasp_verdicts(ev, len(grasps))
    assert v.names() == ["force_closure", "force_closure", "colliding", "no_object_near", "removed_by_nms"]
    np.testing.assert_array_equal(v.friction_coefficient, [0.2, 0.8, np.nan, np.nan, np.nan])
    np.testing.assert_array_equal(v.rank, [0, 1, 2, 3, -1])
    np.testing.assert_array_equal(v.object_index, [0, 0, 0, 0, -1])
    assert v.counts() == {
        "force_closure": 2,
        "no_force_closure": 0,
        "colliding": 1,
        "empty": 0,
        "no_object_near": 1,
        "outside_top_k": 0,
        "removed_by_nms": 1,
    }
    # the far grasp is what graspnetAPI calls empty; the explanation says why
    assert ev.empty[3] and not ev.reachable[3] and ev.reachable[:3].all()


def test_the_top_k_cut_is_named(box_finder):  # noqa: F811
    """Six boxes, eleven grasps each (test_evaluate's global-cut case): the 11th of each box is
    outside the per-object top 10; with distinct scores the pooled 60 are cut to 50."""
    centers = [[x, 0.0, CAMERA_Z] for x in (-0.25, -0.15, -0.05, 0.05, 0.15, 0.25)]
    gt = box_world(box_finder, centers)
    top = CAMERA_Z - BOX / 2
    angles, translations, scores = [], [], []
    for i, center in enumerate(centers):
        for j in range(11):
            angles.append(31.0 * j)
            translations.append([center[0], 0.0, top])
            scores.append(0.1 if j == 10 else 1.0 - 0.01 * (i * 10 + j))
    grasps = top_grasps(angles, translations, [0.06] * 66, scores)
    v = grasp_verdicts(evaluate_view(grasps, gt, 0, P), 66)
    names = np.array(v.names())
    assert (names[10::11] == "outside_top_k").all()  # the 11th of each object
    assert (names == "outside_top_k").sum() == 16  # plus the 10 pooled grasps under the 50th score
    assert (v.rank >= 0).sum() == P.top_k and set(v.rank[v.rank >= 0]) == set(range(P.top_k))
    assert (names != "removed_by_nms").all()


def test_verdict_precedence_on_a_hand_made_evaluation() -> None:
    """collision > far from every point > empty > force closure > no force closure."""
    ev = ViewEvaluation(
        precision=np.zeros((P.top_k, 6)),
        grasp_index=np.array([4, 0, 2, 5, 1]),
        object_index=np.zeros(5, dtype=np.int64),
        object_id=np.zeros(5, dtype=np.int64),
        score=np.array([0.9, 0.8, 0.7, 0.6, 0.5]),
        collision=np.array([True, False, False, False, False]),
        empty=np.array([True, True, True, False, False]),
        friction_coefficient=np.array([-1.0, -1.0, -1.0, 0.4, -1.0]),
        nms_index=np.array([4, 0, 2, 5, 1, 6]),
        nms_object_index=np.array([0, 0, 1, 1, 0, 1]),
        reachable=np.array([False, False, True, True, True]),
    )
    v = grasp_verdicts(ev, 8)
    assert v.names() == [
        "no_object_near",  # 0: empty and unreachable
        "no_force_closure",  # 1
        "empty",  # 2
        "removed_by_nms",  # 3
        "colliding",  # 4: colliding wins over empty and unreachable
        "force_closure",  # 5
        "outside_top_k",  # 6
        "removed_by_nms",  # 7
    ]
    assert v.friction_coefficient[5] == 0.4 and v.rank.tolist() == [1, 4, 2, -1, 0, 3, -1, -1]
    assert grasp_verdicts(ViewEvaluation.empty_view(P), 0).names() == []


def test_a_view_without_object_models_says_so() -> None:
    empty = ViewEvaluation.empty_view(P)
    assert grasp_verdicts(empty, 3).names() == ["no_object_near"] * 3


def test_score_explain_writes_a_foxglove_file(tiny_tree, label_pred, shards, tmp_path):  # noqa: F811
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out, report = tmp_path / "why.mcap", tmp_path / "r.json"
    args = ["bench", "score", "--root", str(tiny_tree), "--camera", "realsense", "--split", "custom", "--scenes",
            "0-1", "--pred", str(label_pred), "--json", str(report), "--explain", str(out),
            "--explain-shards", str(shards)]  # fmt: skip
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "explanation:" in res.output and out.exists() and not (tmp_path / "why.mcap.tmp").exists()
    per_view = {(v["scene"], v["view"]): v for v in json.loads(report.read_text())["per_view"]}

    factory = DecoderFactory()
    views: dict[int, dict] = {}
    with open(out, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages():
            slot, rest = divmod(message.log_time, 10**9)
            assert rest == 0
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema" and schema.name == "graspnet_planar.ViewExplanation"
                value = json.loads(message.data)
            else:
                value = factory.decoder_for(channel.message_encoding, schema)(message.data)
                assert type(value).DESCRIPTOR.full_name == schema.name
            views.setdefault(slot, {})[channel.topic] = (schema.name, value)
    assert meta["graspnet_planar.viewer"]["what"] == "score explanation"
    assert len(views) == len(per_view) > 0
    colors = {rgb: name for name, rgb in VERDICT_COLORS.items()}
    for msgs in views.values():
        assert {t: s for t, (s, _) in msgs.items()} == {
            "/rgb": "foxglove.CompressedImage",
            "/camera_calibration": "foxglove.CameraCalibration",
            "/tf": "foxglove.FrameTransforms",
            "/submission/annotations": "foxglove.ImageAnnotations",
            "/submission/grippers": "foxglove.SceneUpdate",
            "/labels/annotations": "foxglove.ImageAnnotations",
            "/labels/grippers": "foxglove.SceneUpdate",
            "/summary": "foxglove.Log",
            "/summary/json": "graspnet_planar.ViewExplanation",
        }
        summary = msgs["/summary/json"][1]
        want = per_view[(summary["scene"], summary["view"])]
        assert summary["AP_view"] == pytest.approx(want["AP"], abs=1e-15)  # the same evaluation as the report
        assert list(summary["AP_mu_view"].values()) == pytest.approx(want["AP_mu"], abs=1e-15)
        assert sum(summary["counts"].values()) == summary["grasps"] and set(summary["counts"]) == set(VERDICTS)
        entities = msgs["/submission/grippers"][1].entities
        assert len(entities) == summary["grasps"]
        by_verdict: dict[str, int] = {}
        for e in entities:
            kv = {p.key: p.value for p in e.metadata}
            by_verdict[kv["verdict"]] = by_verdict.get(kv["verdict"], 0) + 1
            c = e.cubes[0].color
            assert colors[(round(c.r * 255), round(c.g * 255), round(c.b * 255))] == kv["verdict"]
        assert by_verdict == {k: v for k, v in summary["counts"].items() if v}
        ann = msgs["/submission/annotations"][1]
        assert len(ann.points) == 2 * summary["grasps"]  # labels are top-down: every fingertip is in front
        ranked = sum(v for k, v in summary["counts"].items() if k not in ("outside_top_k", "removed_by_nms"))
        assert len(ann.texts) == ranked
        log = msgs["/summary"][1]
        assert f"view {summary['view']}" in log.message and "AP of this view" in log.message
        assert msgs["/tf"][1].transforms[0].child_frame_id == "camera"
