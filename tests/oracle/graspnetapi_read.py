"""Run inside the oracle venv: read a GraspNet tree with graspnetAPI and dump what it returns.

    .oracle-venv/bin/python tests/oracle/graspnetapi_read.py ROOT OUT.npz SCENE CAMERA VIEW [VIEW ...]

For each view: loadRGB, loadDepth, loadMask, the XML pose list (xmlReader + parse_posevector) and
loadGrasp(format='6d', fric_coef_thresh=0.4) rows.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "oracle"))
import graspnetapi_compat  # noqa: F401  (numpy.int etc. before graspnetAPI)
import numpy as np
from graspnetAPI import GraspNet
from graspnetAPI.utils.utils import parse_posevector
from graspnetAPI.utils.xmlhandler import xmlReader


def main() -> None:
    root, out, scene, camera = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    views = [int(v) for v in sys.argv[5:]]
    g = GraspNet(root, camera=camera, split="custom", sceneIds=[scene])
    grasp_labels = g.loadGraspLabels(objIds=g.getObjIds(scene))
    collision_labels = g.loadCollisionLabels(scene)
    dump = {}
    for v in views:
        dump[f"rgb_{v}"] = g.loadRGB(scene, camera, v)
        dump[f"depth_{v}"] = g.loadDepth(scene, camera, v)
        dump[f"mask_{v}"] = g.loadMask(scene, camera, v)
        reader = xmlReader(f"{root}/scenes/scene_{scene:04d}/{camera}/annotations/{v:04d}.xml")
        vectors = reader.getposevectorlist()
        dump[f"ids_{v}"] = np.array([int(p[0]) for p in vectors])
        dump[f"poses_{v}"] = np.array([parse_posevector(p)[1] for p in vectors])
        grasps = g.loadGrasp(scene, v, format="6d", camera=camera, grasp_labels=grasp_labels,
                             collision_labels=collision_labels, fric_coef_thresh=0.4)  # fmt: skip
        dump[f"grasps_{v}"] = grasps.grasp_group_array
    np.savez(out, **dump)


if __name__ == "__main__":
    main()
