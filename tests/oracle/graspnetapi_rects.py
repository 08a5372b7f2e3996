"""Run inside the oracle venv: graspnetAPI's RectGraspGroup.to_grasp_group on given rects.

    .oracle-venv/bin/python tests/oracle/graspnetapi_rects.py IN.npz OUT.npy CAMERA

IN.npz holds ``rects`` (n, 7) and ``depth`` (H, W) uint16; OUT.npy gets the (m, 17) rows.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "oracle"))
import graspnetapi_compat  # noqa: F401  (numpy.int etc. before graspnetAPI)
import numpy as np
from graspnetAPI import RectGraspGroup


def main() -> None:
    data = np.load(sys.argv[1])
    group = RectGraspGroup()
    group.rect_grasp_group_array = data["rects"].astype(np.float32)
    rows = group.to_grasp_group(sys.argv[3], data["depth"]).grasp_group_array
    np.save(sys.argv[2], rows)


if __name__ == "__main__":
    main()
