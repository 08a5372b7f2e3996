"""The training recipe: schedule, data order, overfitting a tiny batch, checkpoints, exact resume."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from graspnet_planar.errors import ConfigError, NonFiniteError, SourceDataError
from model_zoo.checkpoint import dataset_hash, load_checkpoint, load_state_dict_checked, save_checkpoint
from model_zoo.config import load_zoo_config, recipe_hash
from model_zoo.registry import MODELS
from model_zoo.train import EpochBatchSampler, latest_checkpoint, lr_factor, make_dataset, train

from .tiny_model import TinyGraspNet, tiny

#: Small, fast, CPU: 160×90 views of the tiny shards, one camera.
BASE = [
    "model.name=tiny",
    "data.scale=0.125",
    "data.cameras=['realsense']",
    "data.train_scenes='0-1'",
    "data.num_workers=0",
    "train.device=cpu",
    "train.batch_size=2",
    "train.warmup_iters=0",
    "train.lr=0.05",
    "train.lr_steps=[]",
    "train.log_every=1",
]


@pytest.fixture
def tiny_registered(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(MODELS, "tiny", tiny)


def test_lr_schedule_warmup_and_steps() -> None:
    t = load_zoo_config(None, ["train.warmup_iters=10", "train.warmup_ratio=0.1", "train.lr_steps=[20, 30]"],
                        check_model=False).train  # fmt: skip
    assert lr_factor(0, t) == pytest.approx(0.1)
    assert lr_factor(5, t) == pytest.approx(0.1 + 0.9 * 0.5)
    assert lr_factor(10, t) == 1.0 and lr_factor(19, t) == 1.0
    assert lr_factor(20, t) == pytest.approx(0.1) and lr_factor(29, t) == pytest.approx(0.1)
    assert lr_factor(30, t) == pytest.approx(0.01)
    paper = load_zoo_config(None, check_model=False).train  # 5e-4, warm-up 500 from 1e-3, ×0.1 at 43k
    assert paper.lr * lr_factor(0, paper) == pytest.approx(5e-7)
    assert paper.lr * lr_factor(42_999, paper) == pytest.approx(5e-4)
    assert paper.lr * lr_factor(43_000, paper) == pytest.approx(5e-5)


def test_epoch_order_is_a_pure_function_of_seed_and_epoch() -> None:
    a = list(EpochBatchSampler(10, 3, seed=1, epoch=2))
    assert a == list(EpochBatchSampler(10, 3, seed=1, epoch=2))
    assert a != list(EpochBatchSampler(10, 3, seed=1, epoch=3))
    assert sorted(i for b in a for i in b) == list(range(10)) and [len(b) for b in a] == [3, 3, 3, 1]
    assert list(EpochBatchSampler(10, 3, seed=1, epoch=2, start=2)) == a[2:]


def test_a_tiny_batch_overfits(tiny_shards: Path, tmp_path: Path, tiny_registered: None) -> None:
    """Two views, no augmentation, 80 iterations: the loss falls to under a third of its start.

    (Not to zero: several labels share a cell of the tiny model's grid with different angles.)"""
    options = ["train.max_iters=80", "train.lr=0.1", "data.flip_prob=0.0", "data.rotate_prob=0.0",
               "data.train_scenes='0'", "train.checkpoint_every=1000"]  # fmt: skip
    cfg = load_zoo_config(None, [*BASE, *options])
    views = make_dataset(cfg, tiny_shards, train=True)
    dataset = [views[0], views[1]]  # one batch, decoded once
    from model_zoo.data import collate_views

    result = train(cfg, out=tmp_path / "run", shards=tiny_shards, dataset=dataset, collate_fn=collate_views,
                   progress=False)  # fmt: skip
    losses = [m["loss"] for m in result.metrics]
    assert len(losses) == 80 and all(math.isfinite(x) for x in losses)
    first, last = sum(losses[:3]) / 3, sum(losses[-3:]) / 3
    assert last < first / 3, (first, last)


@pytest.mark.slow
def test_dgcan_overfits_a_tiny_batch_through_the_recipe(tiny_shards: Path, tmp_path: Path) -> None:
    """The reference model through the same recipe: ResNet-18 DGCAN on two 160×90 views, 30 iterations,
    the total loss falls below half of its start (measured: 4.09 → 1.79, mean of the first and last three)."""
    from model_zoo.data import collate_views

    small = ["model.name=dgcan", "model.pretrained='none'", "model.backbone='resnet18'", "model.norm='batch'",
             "model.anchor_sizes=[4, 8, 16, 32]",
             "model.gpn_samples=128", "model.train_pre_nms=500", "model.train_proposals=100", "model.roi_samples=16",
             "model.roi_pool='avg'", "model.reg_normalizer='samples'"]  # fmt: skip
    options = ["train.max_iters=30", "train.lr=0.01", "data.flip_prob=0.0", "data.rotate_prob=0.0",
               "data.train_scenes='0'", "train.checkpoint_every=1000"]  # fmt: skip
    cfg = load_zoo_config(None, [*BASE[1:], *small, *options])
    views = make_dataset(cfg, tiny_shards, train=True)
    result = train(cfg, out=tmp_path / "run", shards=tiny_shards, dataset=[views[0], views[1]],
                   collate_fn=collate_views, progress=False)  # fmt: skip
    losses = [m["loss"] for m in result.metrics]
    first, last = sum(losses[:3]) / 3, sum(losses[-3:]) / 3
    assert all(math.isfinite(x) for x in losses) and last < first / 2, (first, last)


def test_resume_reproduces_an_uninterrupted_run(tiny_shards: Path, tmp_path: Path, tiny_registered: None) -> None:
    """With augmentation and data order seeded, "train 5" equals "train 2, stop, resume to 5" bit for bit."""
    cfg = load_zoo_config(None, [*BASE, "train.max_iters=5", "train.checkpoint_every=2", "train.keep_checkpoints=0"])
    straight = train(cfg, out=tmp_path / "straight", shards=tiny_shards, progress=False)
    part = train(cfg, out=tmp_path / "resumed", shards=tiny_shards, progress=False, stop_after=3)
    assert part.step == 3 and not (tmp_path / "resumed" / "model.pt").exists()
    with pytest.raises(ConfigError, match="pass --resume"):
        train(cfg, out=tmp_path / "resumed", shards=tiny_shards, progress=False)
    resumed = train(cfg, out=tmp_path / "resumed", shards=tiny_shards, progress=False, resume=True)
    assert resumed.step == straight.step == 5
    a, b = load_checkpoint(straight.weights), load_checkpoint(resumed.weights)
    assert a.model.keys() == b.model.keys()
    assert all(torch.equal(a.model[k], b.model[k]) for k in a.model)
    lines = [json.loads(x) for x in (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()]
    assert [m["step"] for m in lines] == [1, 2, 3, 4, 5]
    straight_lines = [json.loads(x) for x in (tmp_path / "straight" / "metrics.jsonl").read_text().splitlines()]
    assert [m["loss"] for m in lines] == [m["loss"] for m in straight_lines]
    # checkpoints at 2, 3 (the stop), 4 and 5; the full state is in each
    steps = sorted(int(p.stem.split("_")[1]) for p in (tmp_path / "resumed" / "checkpoints").glob("step_*.pt"))
    assert steps == [2, 3, 4, 5]
    ckpt = load_checkpoint(latest_checkpoint(tmp_path / "resumed"))
    assert ckpt.step == 5 and ckpt.optimizer and ckpt.scheduler and ckpt.rng
    assert ckpt.config_hash == recipe_hash(cfg) and ckpt.dataset_hash == dataset_hash(tiny_shards)
    assert ckpt.zoo_config() == cfg and ckpt.package_version and ckpt.torch_version
    assert not list((tmp_path / "resumed").rglob("*.tmp"))
    # resuming may extend the run, but not change the recipe
    longer = load_zoo_config(None, [*BASE, "train.max_iters=6"])
    assert train(longer, out=tmp_path / "resumed", shards=tiny_shards, progress=False, resume=True).step == 6
    other = load_zoo_config(None, [*BASE, "train.max_iters=7", "train.lr=0.01"])
    with pytest.raises(ConfigError, match="another recipe"):
        train(other, out=tmp_path / "resumed", shards=tiny_shards, progress=False, resume=True)


def test_worker_processes_do_not_change_the_run(tiny_shards: Path, tmp_path: Path, tiny_registered: None) -> None:
    cfg = load_zoo_config(None, [*BASE, "train.max_iters=2"])
    here = train(cfg, out=tmp_path / "here", shards=tiny_shards, progress=False)
    workers = load_zoo_config(None, [*BASE, "train.max_iters=2", "data.num_workers=1"])
    there = train(workers, out=tmp_path / "there", shards=tiny_shards, progress=False)
    a, b = load_checkpoint(here.weights).model, load_checkpoint(there.weights).model
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_nan_loss_is_a_typed_error(tiny_shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    class Diverging(TinyGraspNet):
        def forward(self, batch):  # type: ignore[no-untyped-def]
            losses = super().forward(batch)
            return {**losses, "loss": losses["loss"] * float("nan")}

    monkeypatch.setitem(MODELS, "tiny", lambda **kw: Diverging(**kw))
    cfg = load_zoo_config(None, [*BASE, "train.max_iters=2"], check_model=False)
    with pytest.raises(NonFiniteError, match="non-finite loss at iteration 1"):
        train(cfg, out=tmp_path / "run", shards=tiny_shards, progress=False)


def test_no_training_views_and_missing_shards(tiny_shards: Path, tmp_path: Path, tiny_registered: None) -> None:
    cfg = load_zoo_config(None, [*BASE, "data.train_scenes='50-60'"])
    with pytest.raises(ConfigError, match="no view passes the filters"):
        train(cfg, out=tmp_path / "run", shards=tiny_shards, progress=False)
    with pytest.raises(SourceDataError, match="no manifest"):
        train(load_zoo_config(None, BASE), out=tmp_path / "run2", shards=tmp_path, progress=False)


def test_checkpoint_files_are_checked(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(SourceDataError, match="garbage.pt: not a readable checkpoint"):
        load_checkpoint(garbage)
    bare = tmp_path / "bare.pt"
    torch.save(tiny().state_dict(), bare)
    with pytest.raises(SourceDataError, match="not a model-zoo checkpoint"):
        load_checkpoint(bare)
    with pytest.raises(SourceDataError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "absent.pt")
    with pytest.raises(
        SourceDataError,
        match=r"do not fit the model TinyGraspNet: 5 wrong shape \(body.0.weight \(4, 4, 3, 3\) vs \(8, 4, 3, 3\)",
    ):
        load_state_dict_checked(tiny(), tiny(channels=4).state_dict(), source="other.pt")
    state = tiny().state_dict()
    state.pop("head.bias")
    state["extra.weight"] = torch.zeros(1)
    with pytest.raises(SourceDataError, match=r"1 missing \(head.bias\); 1 unexpected \(extra.weight\)"):
        load_state_dict_checked(tiny(), state, source="other.pt")


def test_checkpoint_write_failure_leaves_nothing(tmp_path: Path) -> None:
    from graspnet_planar.errors import OutputError
    from model_zoo.checkpoint import Checkpoint

    blocked = tmp_path / "file"
    blocked.write_text("x")  # a file where the folder should be
    with pytest.raises(OutputError, match="cannot write the checkpoint"):
        save_checkpoint(blocked / "c.pt", Checkpoint(model={}, config={}, config_hash="0"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


@pytest.mark.parametrize("model", ["dgcan", "chu"])
def test_imagenet_models_refuse_to_train_without_weights(tiny_shards: Path, tmp_path: Path, model: str) -> None:
    """DGCAN and Chu et al. start from ImageNet ResNets: an unset model.pretrained is a ConfigError that
    names the option and both ways out; 'none' trains from random weights on purpose."""
    short = ["train.device=cpu", "train.max_iters=1", "data.scale=0.0625", "data.num_workers=0",
             "data.train_scenes='0'"]
    cfg = load_zoo_config("dgcan_r50" if model == "dgcan" else "chu", short)  # short: fails fast where it trains
    refused = r"model\.pretrained is not set.*pretrained='resnet50\.pth'.*pretrained='none'"
    with pytest.raises(ConfigError, match=refused):
        train(cfg, out=tmp_path / "run", shards=tiny_shards, progress=False)
    assert not (tmp_path / "run").exists()  # refused before anything was written
    from model_zoo.registry import build_model

    build_model(load_zoo_config("cpu_dgcan" if model == "dgcan" else "cpu_chu"))  # "none": random weights, no file read
