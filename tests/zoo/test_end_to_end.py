"""End to end, per model family: overfit a tiny model on the two RealSense views of one synthetic scene,
predict them with the zoo's prediction recipe, score the submission with the benchmark's own scoring
(``bench score``'s :func:`benchmark.score.score_submission`, ``graspnet-planar-v1``) and compare with
the labels themselves scored the same way (:func:`benchmark.ground_truth.write_label_submission`).

A model that learned its training views must score a large share of the labels' AP there, and open
its jaws about as wide as the labels do. The bars come from measured runs (docs/zoo.md, "End-to-end
tests"): they fail on the width defect the dense models had (width maps trained toward 0 on the
background: jaws of a few pixels, AP 0).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from benchmark.ground_truth import write_label_submission
from benchmark.protocol import GRASPNET_PLANAR_V1
from benchmark.score import score_submission
from benchmark.submission import Submission, SubmissionWriter
from graspnet_planar.executors import make_executor
from graspnet_planar.shards import ShardReader, shard_name
from model_zoo.api import Batch
from model_zoo.checkpoint import Checkpoint, save_checkpoint
from model_zoo.config import load_zoo_config, recipe_hash
from model_zoo.demo import median_jaw_openings
from model_zoo.dgcan import dgcan
from model_zoo.dgcan.targets import sample_depth
from model_zoo.ops import grasp_hbb, rects_from_grasps
from model_zoo.predict import predict_shards
from model_zoo.registry import MODELS, build_model
from model_zoo.train import train

CAMERA = "realsense"
SCENE = 0

#: What every end-to-end run shares: CPU, the scene's views decoded once and kept (no augmentation).
COMMON = [
    f"data.cameras=['{CAMERA}']",
    f"data.train_scenes='{SCENE}'",
    "data.flip_prob=0.0",
    "data.rotate_prob=0.0",
    "data.num_workers=0",
    "data.cache=true",
    "train.device=cpu",
    "train.batch_size=2",
    "train.warmup_iters=0",
    "train.lr_steps=[]",
    "train.log_every=10",
    "train.checkpoint_every=100000",
]

#: recipe, overrides, least share of the labels' AP, per model family. The cpu_* recipes: this project's
#: variant of the dense decoding (learned depth offset, score-valued Q, no Q threshold), measured here.
FAMILIES: dict[str, tuple[str, list[str], float]] = {
    "ggcnn2": ("cpu_ggcnn2", ["data.scale=0.125", "train.lr=3e-3", "train.max_iters=150"], 0.2),
    "grconvnet": (
        "cpu_grconvnet",
        ["data.scale=0.125", "model.channel_size=8", "model.dropout=0.0", "train.lr=3e-3", "train.max_iters=200"],
        0.08,
    ),
}


def score(root: Path, pred: Path) -> dict[str, Any]:
    with make_executor("local", jobs=1) as pool:
        report = score_submission(root, pred, camera=CAMERA, scenes=[SCENE], split="custom",
                                  protocol=GRASPNET_PLANAR_V1, executor=pool)  # fmt: skip
    return report["results"]


@pytest.fixture(scope="module")
def labels_ap(tiny_shards: Path, tiny_tree: Path, tmp_path_factory: pytest.TempPathFactory) -> float:
    """AP of the scene's labels as predictions: what a perfect model reaches through the protocol."""
    pred = write_label_submission(tiny_shards, tmp_path_factory.mktemp("labels") / "sub", camera=CAMERA,
                                  scenes=[SCENE])  # fmt: skip
    ap = score(tiny_tree, pred)["AP"]
    assert ap > 0.2, f"the labels themselves score only {ap:.3f}: the test data is too poor to compare with"
    return float(ap)


def train_predict_score(
    recipe: str, overrides: list[str], shards: Path, root: Path, out: Path
) -> tuple[float, float, float]:
    """(AP, median predicted width, median label width) of a recipe trained and scored on the scene."""
    config = load_zoo_config(recipe, [*COMMON, *overrides])
    result = train(config, out=out / "run", shards=shards, progress=False)
    pred = out / "pred"
    predict_shards(result.weights, shards, pred, camera=CAMERA, scenes=[SCENE], root=root, progress=False)
    ap = score(root, pred)["AP"]
    width, label_width, _ = median_jaw_openings(pred, shards, SCENE, CAMERA)
    return ap, width, label_width


@pytest.mark.slow
@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_an_overfit_model_scores_like_its_labels(
    family: str, tiny_shards: Path, tiny_tree: Path, labels_ap: float, tmp_path: Path
) -> None:
    recipe, overrides, share = FAMILIES[family]
    ap, width, label_width = train_predict_score(recipe, overrides, tiny_shards, tiny_tree, tmp_path)
    assert label_width / 2 <= width <= 2 * label_width, (
        f"{family}: median jaw opening {width:.1f} px against the labels' {label_width:.1f} px"
    )
    assert ap >= share * labels_ap, f"{family}: AP {ap:.3f} on its training views, the labels {labels_ap:.3f}"


class PerfectGRoIHead(torch.nn.Module):
    """DGCAN's second stage with a perfect regressor: every label's axis-aligned hull is a RoI (the
    ground-truth RoIs GRoI-Net trains on), the head outputs are exactly the label's encoded targets
    (:class:`~model_zoo.dgcan.targets.GraspCoder`, the model's own coder and target stds), and they
    are decoded the way :meth:`~model_zoo.dgcan.roi_head.GRoINet.predict` decodes them (reference depth
    at the RoI centre, scores = the label scores). What comes out differs from the labels only by
    what the encoding, the decoding and the way back to original pixels lose."""

    name = "perfect_groi"

    def __init__(self, *, depth_mode: str = "regression") -> None:
        super().__init__()
        self.coder = dgcan(backbone="resnet18", depth_mode=depth_mode).roi_head.coder
        self.unused = torch.nn.Parameter(torch.zeros(()))

    def forward(self, batch: Batch) -> dict[str, torch.Tensor]:
        return {"loss": self.unused * 0.0}

    def predict(self, batch: Batch) -> list[torch.Tensor]:
        out = []
        for labels, depth in zip(batch.grasps, batch.depth[:, 0], strict=True):
            rois = grasp_hbb(rects_from_grasps(labels))
            ref = sample_depth(depth, 0.5 * (rois[:, 0] + rois[:, 2]), 0.5 * (rois[:, 1] + rois[:, 3]))
            deltas, depth_class = self.coder.encode(labels, rois, ref)
            logits = None if depth_class is None else F.one_hot(depth_class, self.coder.bins).float()
            grasps = self.coder.decode(deltas, rois, ref, depth_logits=logits, depth_map=depth)
            rows = torch.cat([grasps, labels[:, 6:7]], dim=1)
            out.append(rows[torch.argsort(rows[:, 6], descending=True, stable=True)])
        return out


def perfect_groi(*, depth_mode: str = "regression") -> PerfectGRoIHead:
    return PerfectGRoIHead(depth_mode=depth_mode)


@pytest.mark.slow
@pytest.mark.parametrize("scale", [0.25])
def test_dgcan_targets_decoded_back_score_like_the_labels(
    scale: float, tiny_shards: Path, tiny_tree: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """DGCAN's GRoI targets of the labels, decoded, mapped back to original pixels by the prediction
    recipe and scored by the benchmark: the labels' AP and jaw openings (a width, unit or scale defect
    in the GRoI encoding or the way back to original pixels would lose them)."""
    monkeypatch.setitem(MODELS, "perfect_groi", perfect_groi)
    config = load_zoo_config(None, ["model.name=perfect_groi", f"data.scale={scale}", *COMMON])
    model = build_model(config)
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    weights = save_checkpoint(tmp_path / "model.pt", Checkpoint(model=state, config=config.to_dict(),
                                                                 config_hash=recipe_hash(config)))  # fmt: skip
    pred = tmp_path / "pred"
    predict_shards(weights, tiny_shards, pred, camera=CAMERA, scenes=[SCENE], root=tiny_tree, progress=False)
    # the labels in the same row order (best first, ties in label order: the protocol's NMS and
    # per-object cut depend on the order of tied scores)
    reference = tmp_path / "labels"
    with (
        SubmissionWriter(reference, "planar-v1", camera=CAMERA, meta={"method": "labels"}) as writer,
        ShardReader(tiny_shards / shard_name(SCENE, CAMERA)) as reader,
    ):
        views = reader.view_ids()
        for view in reader:
            grasps = view.grasps[np.argsort(-view.grasps.score, kind="stable")]
            writer.write_view(SCENE, CAMERA, view.view, grasps, intrinsics=view.intrinsics)
    with Submission.open(pred) as got, Submission.open(reference) as want:
        for view in views:
            a, b = got.load_view(SCENE, CAMERA, view), want.load_view(SCENE, CAMERA, view)
            assert a.shape == b.shape
            np.testing.assert_allclose(a[:, [0, 1, 3, 4]], b[:, [0, 1, 3, 4]], rtol=1e-5, atol=2e-3)  # pixels
            np.testing.assert_allclose(a[:, [2, 5, 6]], b[:, [2, 5, 6]], rtol=0, atol=1e-5)  # metres, radians
    ap, ap_labels = score(tiny_tree, pred)["AP"], score(tiny_tree, reference)["AP"]
    # sub-millipixel differences (float32 at the batch scale) still flip a few of the protocol's strict
    # comparisons (NMS distances, collision boxes) on these dense labels: 0.446 against 0.460 at 1/4
    assert ap == pytest.approx(ap_labels, abs=0.03) and ap_labels > 0.2
