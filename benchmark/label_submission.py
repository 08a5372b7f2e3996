"""Ground truth scored as if it were a prediction: the upper-bound row of a leaderboard.

``write_label_submission`` turns a shard folder's GraspNet-Planar labels into a ``planar-v1``
submission (ranked by the label score ``label_score(μ)``); scoring it with ``graspnet-planar-v1`` shows
how far the protocol's own post-processing (width clipping, NMS, the top-10-per-object and top-50
cuts, the point-model collision check, SDF force closure) keeps perfect labels from 100 %. See
``docs/protocol.md`` ("Why ground truth does not score 100 %").
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from benchmark.submission import ROW_CAP, SubmissionWriter

__all__ = ["write_label_submission"]


def write_label_submission(
    shards: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    camera: str,
    scenes: Sequence[int] | None = None,
    method: str = "GraspNet-Planar labels (upper bound)",
    shuffle_scores_seed: int | None = None,
    overwrite: bool = False,
) -> Path:
    """Write the labels of ``shards`` (one camera) as a planar-v1 submission (the best
    :data:`~benchmark.submission.ROW_CAP` per view when a view has more).

    Parameters
    ----------
    shuffle_scores_seed : int, optional
        Replace every score by a random one (seeded): the same grasps ranked at random, a
        baseline that shows what the ranking is worth.
    """
    from graspnet_planar.shards import ShardReader, read_manifest

    manifest = read_manifest(shards)
    rng = np.random.default_rng(shuffle_scores_seed) if shuffle_scores_seed is not None else None
    with SubmissionWriter(out, "planar-v1", camera=camera, meta={"method": method}, overwrite=overwrite) as writer:
        for entry in manifest["shards"]:
            if entry["camera"] != camera or (scenes is not None and int(entry["scene"]) not in scenes):
                continue
            with ShardReader(Path(shards) / entry["file"]) as reader:
                for view in reader:
                    grasps = view.grasps
                    if len(grasps) > ROW_CAP:  # the submission row cap: keep the best-scored labels
                        grasps = grasps[np.sort(np.argsort(-grasps.score, kind="stable")[:ROW_CAP])]
                    if rng is not None:
                        grasps = grasps.replace(score=rng.uniform(0.0, 1.0, len(grasps)))
                    writer.write_view(view.scene, camera, view.view, grasps, intrinsics=view.intrinsics)
    return Path(out)
