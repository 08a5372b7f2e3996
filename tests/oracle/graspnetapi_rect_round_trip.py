"""Run inside the oracle venv: graspnetAPI's own 6-DoF → rect → 6-DoF path.

    .oracle-venv/bin/python tests/oracle/graspnetapi_rect_round_trip.py IN.npz OUT.npz CAMERA

IN.npz holds ``rows`` (n, 17) 6-DoF grasps and ``depth`` (H, W) uint16. OUT.npz gets ``rects``
(``GraspGroup.to_rect_grasp_group``) and ``rows`` (``RectGraspGroup.to_grasp_group`` of them).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "oracle"))
import graspnetapi_compat  # noqa: F401  (numpy.int etc. before graspnetAPI)
import numpy as np
from graspnetAPI import GraspGroup


def main() -> None:
    data = np.load(sys.argv[1])
    group = GraspGroup(data["rows"].astype(np.float64))
    rects = group.to_rect_grasp_group(sys.argv[3])
    rows = rects.to_grasp_group(sys.argv[3], data["depth"]).grasp_group_array
    np.savez(sys.argv[2], rects=rects.rect_grasp_group_array, rows=rows)


if __name__ == "__main__":
    main()
