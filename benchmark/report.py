"""Report JSON, the DGCAN paper's Table II layout, and leaderboards for CI.

A report holds one submission scored on one camera: the protocol (name and every parameter), the
evaluator version, the submission's hash and metadata, per-view precision summaries, and AP /
AP_μ for the whole set and per split. Values are fractions in the JSON and percentages in the
tables (as papers print them). Leaderboards refuse to mix reports made under different protocols.
"""

from __future__ import annotations

import csv
import datetime
import html
import io
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmark import __version__
from benchmark.protocol import Protocol
from graspnet_planar.errors import ConfigError, SubmissionError
from graspnet_planar.sources.graspnet import SPLITS

__all__ = [
    "REPORT_SCHEMA_VERSION",
    "ap_summary",
    "build_report",
    "check_fail_under",
    "leaderboard",
    "load_report",
    "table_ii",
    "write_report",
]

REPORT_SCHEMA = "graspnet-planar-report"
REPORT_SCHEMA_VERSION = 1
_SPLIT_ORDER = ("test_seen", "test_similar", "test_novel")
_SPLIT_TITLES = {"test_seen": "Seen", "test_similar": "Similar", "test_novel": "Novel"}
_METRICS = ("AP", "AP0.8", "AP0.4")


def ap_summary(precision: npt.ArrayLike, protocol: Protocol) -> dict[str, Any]:
    """AP numbers of a stack of per-view precision arrays.

    Parameters
    ----------
    precision : (n_views, top_k, n_mu) float
        P@k per view (graspnetAPI's ``acc`` arrays).

    Returns
    -------
    dict
        ``AP`` (mean over everything), ``AP_mu`` ({μ: mean over views and k}), ``AP0.4`` and
        ``AP0.8`` (graspnetAPI's columns), ``views``.
    """
    p = np.asarray(precision, dtype=np.float64)
    if p.size == 0:
        return {"AP": 0.0, "AP_mu": {}, "AP0.4": 0.0, "AP0.8": 0.0, "views": 0}
    ap_mu = p.reshape(-1, p.shape[-1]).mean(axis=0)
    out: dict[str, Any] = {
        "AP": float(p.mean()),
        "AP_mu": {f"{m:g}": float(v) for m, v in zip(protocol.friction_coefficients, ap_mu, strict=True)},
        "views": int(p.shape[0]),
    }
    for label, index in protocol.ap_indices.items():
        out[label] = float(ap_mu[index])
    return out


def build_report(
    *,
    protocol: Protocol,
    precision: Mapping[int, Mapping[int, npt.NDArray[np.float64]]],
    camera: str,
    split: str,
    submission: Mapping[str, Any],
    warnings: Sequence[str] = (),
) -> dict[str, Any]:
    """The report JSON of one scored submission.

    Parameters
    ----------
    precision : {scene: {view: (top_k, n_mu) array}}
    submission : mapping
        ``sha256``, ``format`` and the submission's metadata (method, URLs, ...).
    warnings : sequence of str
        Validation warnings (implausible rows scored as graspnetAPI scores them): the report keeps
        their count and the first 20.
    """
    scenes = sorted(precision)
    per_view = []
    for scene in scenes:
        for view in sorted(precision[scene]):
            p = np.asarray(precision[scene][view], dtype=np.float64)
            per_view.append({
                "scene": scene, "view": view, "AP": float(p.mean()),
                "AP_mu": [float(v) for v in p.mean(axis=0)],
                "P@1": [float(v) for v in p[0]], f"P@{p.shape[0]}": [float(v) for v in p[-1]],
            })  # fmt: skip
    stack = [np.asarray(precision[s][v]) for s in scenes for v in sorted(precision[s])]
    everything = np.stack(stack) if stack else np.zeros((0, protocol.top_k, len(protocol.friction_coefficients)))
    by_split = {}
    for name in _SPLIT_ORDER:
        members = [np.asarray(precision[s][v]) for s in scenes if s in SPLITS[name] for v in sorted(precision[s])]
        if members:
            by_split[name] = ap_summary(np.stack(members), protocol)
    return {
        "schema": REPORT_SCHEMA,
        "schema_version": REPORT_SCHEMA_VERSION,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "evaluator": {"name": "graspnet-planar benchmark", "version": __version__},
        "protocol": protocol.to_dict(),
        "submission": dict(submission),
        "camera": camera,
        "split": split,
        "scenes": scenes,
        "results": {**ap_summary(everything, protocol), "by_split": by_split},
        "per_view": per_view,
        "warnings": {"count": len(warnings), "first": list(warnings[:20])},
    }


def write_report(path: str | os.PathLike[str], report: Mapping[str, Any]) -> None:
    """Write a report JSON atomically."""
    from graspnet_planar.fileio import write_text_atomic

    write_text_atomic(path, json.dumps(report, indent=1, sort_keys=False) + "\n")


def load_report(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check a report JSON (schema and version)."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SubmissionError(f"{path}: report not found") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise SubmissionError(f"{path}: not a report JSON ({exc})") from exc
    if not isinstance(data, dict) or data.get("schema") != REPORT_SCHEMA:
        raise SubmissionError(f"{path}: not a graspnet-planar report (schema {data.get('schema')!r})")
    if data.get("schema_version") != REPORT_SCHEMA_VERSION:
        raise SubmissionError(
            f"{path}: report schema version {data.get('schema_version')} (expected {REPORT_SCHEMA_VERSION})"
        )
    return data


def _method(report: Mapping[str, Any]) -> str:
    sub = report.get("submission", {})
    return str(sub.get("method") or sub.get("sha256", "?")[:12])


def _cell(report: Mapping[str, Any], split: str, metric: str) -> float | None:
    if split == "all":
        value = report["results"].get(metric)
    else:
        value = report["results"].get("by_split", {}).get(split, {}).get(metric)
    return None if value is None else 100.0 * float(value)


def _columns(reports: Sequence[Mapping[str, Any]]) -> list[tuple[str, str, str]]:
    """(split, camera, metric) columns present in the reports, in Table II order."""
    cameras = sorted({r["camera"] for r in reports})
    splits = [s for s in _SPLIT_ORDER if any(s in r["results"].get("by_split", {}) for r in reports)] or ["all"]
    return [(s, c, m) for s in splits for c in cameras for m in _METRICS]


def _check_same_protocol(reports: Sequence[Mapping[str, Any]]) -> None:
    protocols = {json.dumps(r["protocol"], sort_keys=True) for r in reports}
    if len(protocols) > 1:
        names = sorted({r["protocol"]["name"] for r in reports})
        raise ConfigError(f"reports were made under different protocols ({', '.join(names)}, or different parameters); "
                          "a leaderboard never mixes protocols")  # fmt: skip


def _rows(reports: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[list[str]]]:
    _check_same_protocol(reports)
    cols = _columns(reports)
    header = ["rank", "method"] + [f"{_SPLIT_TITLES.get(s, 'All')} {m} ({c})" for s, c, m in cols]
    methods: dict[str, dict[tuple[str, str, str], float | None]] = {}
    for r in reports:
        cells = methods.setdefault(_method(r), {})
        for s, c, m in cols:
            if r["camera"] == c:
                cells[(s, c, m)] = _cell(r, s, m)

    def key(name: str) -> float:
        vals = [v for (s, c, m), v in methods[name].items() if m == "AP" and v is not None]
        return -float(np.mean(vals)) if vals else 0.0

    rows = []
    for rank, name in enumerate(sorted(methods, key=key), start=1):
        cells = methods[name]
        rows.append([str(rank), name] + ["" if cells.get(col) is None else f"{cells[col]:.2f}" for col in cols])
    return header, rows


def table_ii(reports: Sequence[Mapping[str, Any]]) -> str:
    """Text table in the DGCAN paper's Table II layout: methods × (Seen, Similar, Novel) ×
    (AP, AP0.8, AP0.4), percent; "RealSense/Kinect" pairs when both cameras are present."""
    _check_same_protocol(reports)
    splits = [s for s in _SPLIT_ORDER if any(s in r["results"].get("by_split", {}) for r in reports)] or ["all"]
    cameras = sorted({r["camera"] for r in reports}, key=lambda c: (c != "realsense", c))
    by_method: dict[str, dict[str, Mapping[str, Any]]] = {}
    for r in reports:
        by_method.setdefault(_method(r), {})[r["camera"]] = r
    width = 13 if len(cameras) > 1 else 7
    title = "/".join(c.capitalize() if c != "realsense" else "RealSense" for c in cameras)
    lines = [f"protocol {reports[0]['protocol']['name']} — {title}" if reports else ""]
    nw = max([20, *(len(n) + 1 for n in by_method)])
    head1 = f"{'Method':<{nw}}" + "".join(f"| {_SPLIT_TITLES.get(s, 'All'):^{3 * (width + 1) - 1}}" for s in splits)
    head2 = f"{'':<{nw}}" + "".join("| " + " ".join(f"{m:>{width}}" for m in _METRICS) for _ in splits)
    lines += [head1, head2, "-" * len(head2)]
    for name, per_cam in by_method.items():
        cells = []
        for s in splits:
            vals = []
            for m in _METRICS:
                parts = [_cell(per_cam[c], s, m) if c in per_cam else None for c in cameras]
                vals.append("/".join("-" if v is None else f"{v:.2f}" for v in parts))
            cells.append("| " + " ".join(f"{v:>{width}}" for v in vals))
        lines.append(f"{name:<{nw}}" + "".join(cells))
    return "\n".join(lines)


def leaderboard(reports: Sequence[Mapping[str, Any]], fmt: str = "md") -> str:
    """A leaderboard of reports as Markdown, HTML or CSV, ranked by mean AP (percent)."""
    if not reports:
        raise ConfigError("a leaderboard needs at least one report")
    header, rows = _rows(reports)
    protocol = reports[0]["protocol"]["name"]
    if fmt == "csv":
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow(header)
        writer.writerows(rows)
        return buf.getvalue()
    if fmt == "md":
        out = [f"Protocol `{protocol}`; AP in percent.", "", "| " + " | ".join(header) + " |",
               "|" + "|".join("---" for _ in header) + "|"]  # fmt: skip
        out += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(out) + "\n"
    if fmt == "html":
        esc = html.escape
        head = "".join(f"<th>{esc(h)}</th>" for h in header)
        body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows)
        return (
            f"<!doctype html><html><head><meta charset='utf-8'><title>Leaderboard — {esc(protocol)}</title></head>"
            f"<body><h1>Leaderboard</h1><p>Protocol <code>{esc(protocol)}</code>; AP in percent.</p>"
            f"<table border='1'><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></body></html>\n"
        )
    raise ConfigError(f"unknown leaderboard format {fmt!r}; expected md, html or csv")


def check_fail_under(reports: Sequence[Mapping[str, Any]], specs: Sequence[str]) -> list[str]:
    """CI gates: ``METRIC=VALUE`` (percent, as printed; METRIC one of AP, AP0.4, AP0.8, or
    ``SPLIT:METRIC`` such as ``test_seen:AP``). Returns the failures (empty = pass)."""
    failures = []
    for spec in specs:
        key, sep, raw = spec.partition("=")
        try:
            threshold = float(raw)
        except ValueError:
            raise ConfigError(f"--fail-under {spec!r}: expected METRIC=PERCENT, e.g. AP=40") from None
        split, _, metric = key.rpartition(":") if ":" in key else ("all", "", key)
        if not sep or metric not in _METRICS:
            raise ConfigError(f"--fail-under {spec!r}: metric must be one of {', '.join(_METRICS)}")
        for r in reports:
            value = _cell(r, split, metric)
            if value is None:
                failures.append(f"{_method(r)} ({r['camera']}): no {key} in the report")
            elif value < threshold:
                failures.append(f"{_method(r)} ({r['camera']}): {key} = {value:.2f} < {threshold:g}")
    return failures
