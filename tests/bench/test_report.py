"""Reports, Table II text and leaderboards from hand-made precision arrays."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmark.protocol import GRASPNET_1BILLION_V1, GRASPNET_PLANAR_V1, get_protocol
from benchmark.report import (
    ap_summary,
    build_report,
    check_fail_under,
    leaderboard,
    load_report,
    table_ii,
    write_report,
)
from graspnet_planar import ConfigError, SubmissionError


def precision(value_by_mu):
    """(50, 6) P@k array constant over k."""
    return np.tile(np.asarray(value_by_mu, dtype=float), (50, 1))


def report(method, camera="realsense", scale=1.0, protocol=GRASPNET_PLANAR_V1):
    p = {
        100: {0: precision([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]) * scale, 3: precision([0.3] * 6) * scale},
        130: {0: precision([0.0] * 6)},
    }
    return build_report(protocol=protocol, precision=p, camera=camera, split="test",
                        submission={"sha256": "ab" * 32, "format": "planar-v1", "method": method})  # fmt: skip


def test_ap_summary_hand_computed():
    s = ap_summary(np.stack([precision([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]), precision([0.3] * 6)]), GRASPNET_1BILLION_V1)
    assert s["AP"] == pytest.approx((0.35 + 0.3) / 2)
    assert s["AP0.4"] == pytest.approx((0.2 + 0.3) / 2) and s["AP0.8"] == pytest.approx((0.4 + 0.3) / 2)
    assert s["AP_mu"]["1.2"] == pytest.approx(0.45)
    assert ap_summary(np.zeros((0, 50, 6)), GRASPNET_1BILLION_V1)["AP"] == 0.0


def test_report_splits_and_round_trip(tmp_path):
    r = report("dgcan")
    assert r["results"]["by_split"]["test_seen"]["AP"] == pytest.approx(0.325)
    assert r["results"]["by_split"]["test_similar"]["AP"] == 0.0
    assert "test_novel" not in r["results"]["by_split"]
    assert r["results"]["AP"] == pytest.approx((0.35 + 0.3 + 0.0) / 3)
    assert r["protocol"]["name"] == "graspnet-planar-v1" and r["protocol"]["max_view_tilt_deg"] == 15.0
    assert len(r["per_view"]) == 3 and r["per_view"][0]["P@1"][0] == pytest.approx(0.1)
    path = tmp_path / "r.json"
    write_report(path, r)
    assert load_report(path) == json.loads(json.dumps(r))
    path.write_text('{"schema": "something else"}')
    with pytest.raises(SubmissionError, match="not a graspnet-planar report"):
        load_report(path)


def test_table_ii_and_leaderboards():
    reports = [report("dgcan"), report("dgcan", camera="kinect", scale=0.5), report("gg-cnn2", scale=0.5)]
    text = table_ii(reports)
    assert "RealSense/Kinect" in text and "Seen" in text and "Similar" in text
    assert "32.50/16.25" in text  # dgcan seen AP, realsense/kinect
    md = leaderboard(reports, "md")
    lines = md.splitlines()
    assert lines[4].startswith("| 1 | dgcan |") and lines[5].startswith("| 2 | gg-cnn2 |")
    csv_text = leaderboard(reports, "csv")
    assert csv_text.splitlines()[0].startswith("rank,method,Seen AP (kinect)")
    html_text = leaderboard(reports, "html")
    assert "<table" in html_text and "gg-cnn2" in html_text
    with pytest.raises(ConfigError, match="never mixes protocols"):
        leaderboard([report("a"), report("b", protocol=GRASPNET_1BILLION_V1)])
    with pytest.raises(ConfigError, match="unknown leaderboard format"):
        leaderboard(reports, "xml")


def test_fail_under():
    reports = [report("dgcan")]
    assert check_fail_under(reports, ["AP=20"]) == []
    assert check_fail_under(reports, ["test_seen:AP=30"]) == []
    failures = check_fail_under(reports, ["AP=30", "test_seen:AP0.8=50"])
    assert failures == ["dgcan (realsense): AP = 21.67 < 30", "dgcan (realsense): test_seen:AP0.8 = 35.00 < 50"]
    with pytest.raises(ConfigError, match="metric must be one of"):
        check_fail_under(reports, ["mAP=3"])
    with pytest.raises(ConfigError, match="unknown protocol"):
        get_protocol("graspnet-2")
