"""The map of docs/architecture.md, checked: import direction and one home per fact."""

from __future__ import annotations

import ast
import dataclasses
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("graspnet_planar", "benchmark", "model_zoo")


def _sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _imported_top_levels(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [("graspnet_planar", {"benchmark", "model_zoo"}), ("benchmark", {"model_zoo"})],
)
def test_dependency_direction(package, forbidden):
    offenders = {
        str(p.relative_to(ROOT)): sorted(_imported_top_levels(p) & forbidden)
        for p in _sources(package)
        if _imported_top_levels(p) & forbidden
    }
    assert offenders == {}


def test_geometry_imports_numpy_and_errors_only():
    for path in _sources("graspnet_planar/geometry"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("graspnet_planar"):
                assert node.module.startswith(("graspnet_planar.errors", "graspnet_planar.geometry")), (
                    f"{path.name} imports {node.module}"
                )


def _code_hits(pattern: str) -> list[str]:
    """Files of the three packages whose code (comments and docstrings aside) matches ``pattern``."""
    rx = re.compile(pattern)
    hits = []
    for package in PACKAGES:
        for path in _sources(package):
            text = path.read_text(encoding="utf-8")
            doc_lines: set[int] = set()
            for node in ast.walk(ast.parse(text)):
                body = getattr(node, "body", None)
                if isinstance(body, list) and body and isinstance(body[0], ast.Expr):
                    value = body[0].value
                    if isinstance(value, ast.Constant) and isinstance(value.value, str):
                        doc_lines.update(range(value.lineno, (value.end_lineno or value.lineno) + 1))
            code = "\n".join(
                line.split("#", 1)[0] for i, line in enumerate(text.splitlines(), 1) if i not in doc_lines
            )
            if rx.search(code):
                hits.append(str(path.relative_to(ROOT)))
    return hits


def test_the_friction_grid_and_the_label_score_rule_have_one_home_each():
    assert _code_hits(r"\(0\.2, 0\.4, 0\.6, 0\.8, 1\.0, 1\.2\)") == ["graspnet_planar/scoring/contacts.py"]
    assert _code_hits(r"\b1\.1\s*-") == []  # only LABEL_SCORE_OFFSET - μ in label_score
    assert _code_hits(r"LABEL_SCORE_OFFSET = 1\.1") == ["graspnet_planar/scoring/contacts.py"]


def test_the_grasp_depth_literal_has_one_home():
    assert _code_hits(r"GRASPNETAPI_GRASP_DEPTH = 0\.02") == ["graspnet_planar/gripper.py"]
    assert _code_hits(r"grasp_depth(: float)? = 0\.02") == []


def test_a_protocol_records_its_gripper():
    from benchmark.protocol import GRASPNET_1BILLION_V1, GRASPNET_PLANAR_V1
    from graspnet_planar.gripper import GripperSpec

    for protocol in (GRASPNET_1BILLION_V1, GRASPNET_PLANAR_V1):
        assert protocol.gripper == GripperSpec()
        assert protocol.to_dict()["gripper"] == dataclasses.asdict(GripperSpec())
    assert GRASPNET_PLANAR_V1.grasp_depth == 0.02
    wider = dataclasses.replace(GRASPNET_1BILLION_V1, gripper=GripperSpec(finger_thickness=0.02))
    assert wider.to_dict() != GRASPNET_1BILLION_V1.to_dict()  # a leaderboard would refuse to mix them
