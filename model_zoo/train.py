"""The training recipe: any zoo model, trained from shards through the :mod:`model_zoo.api` protocol.

SGD (momentum, weight decay) with a linear warm-up and step decay (:func:`lr_factor`), gradient
clipping by global norm, float16 autocast with loss scaling on CUDA only, checkpoints written
atomically every ``checkpoint_every`` iterations and at the end (:mod:`model_zoo.checkpoint`),
exact resume, a tqdm bar and a metrics log (``metrics.jsonl``, one JSON object per
``log_every`` iterations). The run folder holds::

    config.toml                 the resolved recipe
    metrics.jsonl               {"step", "epoch", "lr", "loss", <loss parts>, "images_per_s", ...}
    checkpoints/step_NNNNNNN.pt full state (resume)
    model.pt                    weights + recipe only (what ``predict`` needs), written at the end

Data order is a pure function of ``(train.seed, epoch)``: each epoch's permutation comes from a
generator seeded with both, and a resumed run skips the batches its checkpoint already consumed,
so "train N" and "train k, resume to N" end in the same state (tested). A dataset that draws
augmentation randomly is told the epoch through ``set_epoch(epoch)`` when it has that method.
"""

from __future__ import annotations

import bisect
import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

from graspnet_planar.errors import ConfigError, NonFiniteError, SourceDataError
from graspnet_planar.fileio import write_text_atomic
from model_zoo.checkpoint import (
    Checkpoint,
    dataset_hash,
    load_checkpoint,
    load_state_dict_checked,
    save_checkpoint,
)
from model_zoo.config import TrainConfig, ZooConfig, recipe_hash

if TYPE_CHECKING:
    import torch

    from graspnet_planar.config import RefineConfig

__all__ = [
    "PRETRAINED_MODELS",
    "EpochBatchSampler",
    "TrainResult",
    "check_backbone_weights",
    "latest_checkpoint",
    "lr_factor",
    "make_dataset",
    "make_optimizer",
    "resolve_device",
    "train",
]

log = logging.getLogger(__name__)

CHECKPOINT_DIR = "checkpoints"
METRICS_NAME = "metrics.jsonl"
FINAL_NAME = "model.pt"
CONFIG_NAME = "config.toml"


def lr_factor(step: int, train: TrainConfig) -> float:
    """Multiplier of the base rate at iteration ``step`` (0-based): linear warm-up, then step decay.

    During warm-up the rate rises linearly from ``warmup_ratio`` to 1 over ``warmup_iters``
    iterations (mmcv's linear warm-up); it is multiplied by ``lr_gamma`` at each of ``lr_steps``.
    """
    warm = 1.0
    if step < train.warmup_iters:
        warm = train.warmup_ratio + (1.0 - train.warmup_ratio) * step / train.warmup_iters
    return warm * train.lr_gamma ** bisect.bisect_right(list(train.lr_steps), step)


def resolve_device(name: str) -> torch.device:
    """``auto`` → CUDA when available, else the CPU; otherwise the named device (checked).

    Raises
    ------
    ConfigError
        CUDA asked for but not available.
    """
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"train.device={name!r}, but CUDA is not available here (use cpu or auto)")
    return device


class EpochBatchSampler:
    """Batches of dataset indices for one epoch, a pure function of ``(seed, epoch)``.

    Parameters
    ----------
    n : int
        Dataset length.
    batch_size : int
    seed, epoch : int
        The permutation is ``torch.randperm(n)`` from a generator seeded with both.
    start : int
        Skip this many batches (a resumed run).
    """

    def __init__(self, n: int, batch_size: int, *, seed: int, epoch: int, start: int = 0) -> None:
        self.n, self.batch_size, self.seed, self.epoch, self.start = n, batch_size, seed, epoch, start

    @staticmethod
    def batches_per_epoch(n: int, batch_size: int) -> int:
        return math.ceil(n / batch_size)

    def __iter__(self) -> Iterator[list[int]]:
        import torch

        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        order = torch.randperm(self.n, generator=generator).tolist()
        for b in range(self.start, len(self)):
            yield order[b * self.batch_size : (b + 1) * self.batch_size]

    def __len__(self) -> int:
        return self.batches_per_epoch(self.n, self.batch_size)


def make_optimizer(model: torch.nn.Module, train: TrainConfig) -> torch.optim.Optimizer:
    """SGD with momentum (or Adam) over the trainable parameters, weight decay on all of them (as
    the DGCAN code's mmdet optimiser does; frozen parameters get no gradient and stay as they are)."""
    import torch

    params = [p for p in model.parameters() if p.requires_grad]
    if not params:
        raise ConfigError(f"model {type(model).__name__} has no trainable parameters")
    if train.optimizer == "adam":
        return torch.optim.Adam(params, lr=train.lr, weight_decay=train.weight_decay)
    return torch.optim.SGD(params, lr=train.lr, momentum=train.momentum, weight_decay=train.weight_decay)


def latest_checkpoint(run: str | os.PathLike[str]) -> Path | None:
    """The newest ``checkpoints/step_*.pt`` of a run folder, or ``None``."""
    files = sorted((Path(run) / CHECKPOINT_DIR).glob("step_*.pt"))
    return files[-1] if files else None


@dataclass
class TrainResult:
    """What a training run did."""

    out: Path
    #: Iterations done in total (including those before a resume).
    step: int
    #: The final weights file (``model.pt``) and the last full checkpoint.
    weights: Path
    checkpoint: Path
    #: The metrics lines this call wrote.
    metrics: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0


class _CachedViews(Sequence[Any]):
    """A dataset whose items are computed once (``data.cache``; only for un-augmented views)."""

    def __init__(self, dataset: Any) -> None:
        self.dataset = dataset
        self.items: dict[int, Any] = {}

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> Any:  # type: ignore[override]  # int indices only, as a Dataset
        if index not in self.items:
            self.items[index] = self.dataset[index]
        return self.items[index]


def _resume_key(config: ZooConfig) -> str:
    """The recipe hash a resumed run must match: everything but the run length and ``[predict]``."""
    from model_zoo.config import PredictConfig

    return recipe_hash(replace(config, train=replace(config.train, max_iters=1), predict=PredictConfig()))


def _rng_state() -> dict[str, Any]:
    import torch

    state: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["torch_cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any] | None) -> None:
    import torch

    if not state:
        return
    torch.set_rng_state(state["torch"])
    if "torch_cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["torch_cuda"])


#: Models whose recipes start from ImageNet-initialised ResNets (DGCAN, Chu et al.): training them needs
#: ``model.pretrained`` — a local torchvision ``state_dict`` file, or ``"none"`` to train from random
#: weights on purpose.
PRETRAINED_MODELS = ("dgcan", "chu")


def check_backbone_weights(config: ZooConfig) -> None:
    """Refuse to train a :data:`PRETRAINED_MODELS` recipe whose ``model.pretrained`` is unset.

    The paper starts both DGCAN streams from ImageNet weights; two ResNet-50s from random weights
    with frozen batch norm train to nothing, and nothing would say so.

    Raises
    ------
    ConfigError
        Naming the recipe, the option and both ways out.
    """
    from model_zoo.dgcan.backbone import NO_WEIGHTS

    if config.model.name not in PRETRAINED_MODELS or config.model.options.get("pretrained") is not None:
        return
    backbone = config.model.options.get("backbone", "resnet50")
    raise ConfigError(
        f"recipe {config.name}: model.pretrained is not set, so both {backbone} streams of {config.model.name} "
        f"would start from random weights (the paper starts from ImageNet). Give a local torchvision "
        f"state_dict with --set model.pretrained='{backbone}.pth' (nothing is downloaded), or train from "
        f"random weights on purpose with --set model.pretrained='{NO_WEIGHTS}'"
    )


def make_dataset(
    config: ZooConfig,
    shards: str | os.PathLike[str],
    *,
    train: bool,
    cameras: Sequence[str] | None = None,
    scenes: Sequence[int] | None = None,
) -> Any:
    """The :class:`model_zoo.data.ShardDataset` a recipe reads: its training views (augmented, seeded
    with ``train.seed``) or, with ``train=False``, the given views prepared the same way, unaugmented."""
    from model_zoo.data import ShardDataset
    from model_zoo.transforms import Augmentation, DepthFilter

    d = config.data
    augment = None
    if train:
        augment = Augmentation(hflip_prob=d.flip_prob, rotate_prob=d.rotate_prob, max_rotation_deg=d.rotate_deg,
                               drop_outside=d.drop_outside)  # fmt: skip
    return ShardDataset(
        shards,
        scenes=config.train_scene_ids if scenes is None else list(scenes),
        cameras=list(d.cameras if cameras is None else cameras),
        scale=d.scale,
        augment=augment,
        depth_filter=DepthFilter(
            fill=cast(Literal["nearest", "farthest"], d.depth_fill),  # checked by the config loader
            sigma_space=d.depth_sigma_space,
            sigma_range=d.depth_sigma_range,
        ),
        seed=config.train.seed if train else None,
        refine=label_refinement(config) if train else None,
        cache_dir=view_cache_dir(config),
    )


def label_refinement(config: ZooConfig) -> RefineConfig | None:
    """The ground-truth refinement of ``data.refine_*`` (``None`` when ``data.refine_labels`` is off);
    the depth-sanity bounds are the label pipeline's defaults."""
    from graspnet_planar.config import RefineConfig

    d = config.data
    if not d.refine_labels:
        return None
    return RefineConfig(
        enabled=True,
        top_fraction=d.refine_top_fraction,
        nms_distance=d.refine_nms_distance,
        nms_angle_deg=d.refine_nms_angle_deg,
    )


def resolve_depth_bins(config: ZooConfig, dataset: Any) -> ZooConfig:
    """The recipe with ``model.depth_bin_range = []`` (the paper's "from the maximum to the minimum
    depth value of scenes") replaced by the training labels' ``(min, max)`` depth, rounded outward
    to the millimetre (:meth:`model_zoo.data.ShardDataset.label_depth_range`); other recipes as given.

    Raises
    ------
    ConfigError
        The range is asked for but the dataset cannot tell it (not a ``ShardDataset``).
    """
    options = config.model.options
    if "depth_bin_range" not in options or len(options["depth_bin_range"]) != 0:
        return config
    if not hasattr(dataset, "label_depth_range"):
        raise ConfigError(
            f"recipe {config.name}: model.depth_bin_range = [] takes the range from the training shards; "
            f"this dataset ({type(dataset).__name__}) cannot tell it, give (min, max) in metres"
        )
    lo, hi = dataset.label_depth_range()
    bin_range = (math.floor(lo * 1000) / 1000, math.ceil(hi * 1000) / 1000)
    bins = int(options.get("depth_bins", 40))
    log.info("depth bins from the training labels: %d over %.3f-%.3f m (%.1f mm each)", bins, *bin_range,
             (bin_range[1] - bin_range[0]) / bins * 1000)  # fmt: skip
    model = replace(config.model, options={**options, "depth_bin_range": bin_range})
    return replace(config, model=model)


def initial_model(config: ZooConfig, dataset: Any) -> tuple[ZooConfig, Any]:
    """The model :func:`train` starts from, and the recipe it is built with: the depth-bin range
    resolved from the training ``dataset`` (:func:`resolve_depth_bins`), torch seeded with
    ``train.seed``, then :func:`model_zoo.registry.build_model` (on the CPU)."""
    import torch

    from model_zoo.registry import build_model

    config = resolve_depth_bins(config, dataset)
    torch.manual_seed(config.train.seed)
    return config, build_model(config)


def view_cache_dir(config: ZooConfig) -> Path | None:
    """The folder of ``data.view_cache`` (``None`` for ``off``)."""
    from model_zoo.data import default_view_cache

    value = config.data.view_cache.strip()
    if value in ("off", ""):
        return None
    return default_view_cache() if value == "auto" else Path(value).expanduser()


def train(
    config: ZooConfig,
    *,
    out: str | os.PathLike[str],
    shards: str | os.PathLike[str] | None = None,
    resume: bool = False,
    dataset: Sequence[Any] | None = None,
    collate_fn: Callable[[list[Any]], Any] | None = None,
    progress: bool = True,
    stop_after: int | None = None,
) -> TrainResult:
    """Train the recipe's model; returns where the weights are.

    Parameters
    ----------
    config : ZooConfig
        The recipe.
    out : path
        The run folder (created). Without ``resume`` it must not hold checkpoints yet.
    shards : path, optional
        Shard folder; default ``config.data.shards``.
    resume : bool
        Continue from the newest checkpoint in ``out`` (its recipe must match, but for
        ``train.max_iters``; so must the shards' :func:`~model_zoo.checkpoint.dataset_hash`).
    dataset, collate_fn : optional
        A ready dataset of items and the function batching them into a :class:`~model_zoo.api.Batch`
        (default: :func:`make_dataset` over ``shards`` and :func:`model_zoo.data.collate_views`).
    progress : bool
        Show a tqdm bar.
    stop_after : int, optional
        Stop (with a checkpoint) after this many iterations in total, as if interrupted.

    Raises
    ------
    ConfigError
        A run already in ``out`` (without ``resume``), a resume that does not match, no CUDA, a
        DGCAN or Chu recipe without ``model.pretrained`` (:func:`check_backbone_weights`).
    NonFiniteError
        The loss became NaN or infinite (without loss scaling); names the iteration and the parts.
    SourceDataError
        No training views, unreadable shards or checkpoints.
    """
    import torch
    from tqdm import tqdm

    check_backbone_weights(config)
    out = Path(out)
    shards = Path(shards if shards is not None else config.data.shards)
    t_cfg = config.train
    device = resolve_device(t_cfg.device)
    use_amp = bool(t_cfg.amp and device.type == "cuda")

    previous = latest_checkpoint(out)
    if previous is not None and not resume:
        raise ConfigError(f"{out} already holds a run ({previous.name}); pass --resume to continue it or a new --out")
    if dataset is None:
        from model_zoo.data import collate_views

        dataset, collate_fn = make_dataset(config, shards, train=True), collate_views
        if config.data.cache:
            dataset = _CachedViews(dataset)
        data_hash: str | None = dataset_hash(shards)
    else:
        data_hash = dataset_hash(shards) if (shards / "manifest.json").is_file() else None
    if collate_fn is None:
        raise ConfigError("train(dataset=...) needs collate_fn")
    if len(dataset) == 0:
        raise SourceDataError(
            f"{shards}: no training views (scenes {config.data.train_scenes}, cameras {', '.join(config.data.cameras)})"
        )
    config, model = initial_model(config, getattr(dataset, "dataset", dataset))  # _CachedViews wraps one
    model = model.to(device)
    optimizer = make_optimizer(model, t_cfg)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, t_cfg))
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    step, key = 0, _resume_key(config)

    if resume and previous is not None:
        ckpt = load_checkpoint(previous)
        if ckpt.extra.get("resume_key") != key:
            raise ConfigError(
                f"{previous}: made with another recipe (hash {ckpt.config_hash}, this one {recipe_hash(config)}); "
                "resume with the same config (only train.max_iters may change) or use a new --out"
            )
        if data_hash is not None and ckpt.dataset_hash not in (None, data_hash):
            raise ConfigError(
                f"{previous}: trained on other shards (dataset {ckpt.dataset_hash}, {shards}: {data_hash})"
            )
        load_state_dict_checked(model, ckpt.model, source=str(previous))
        if ckpt.optimizer:
            optimizer.load_state_dict(ckpt.optimizer)
        if ckpt.scheduler:
            scheduler.load_state_dict(ckpt.scheduler)
        if ckpt.scaler and use_amp:
            scaler.load_state_dict(ckpt.scaler)
        _set_rng_state(ckpt.rng)
        step = ckpt.step
        log.info("resumed %s at iteration %d", previous, step)

    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / CONFIG_NAME, config.to_toml())
    metrics_path = out / METRICS_NAME
    kept: list[str] = []
    if metrics_path.exists():  # a resumed run: drop what came after its checkpoint
        for text in metrics_path.read_text(encoding="utf-8").splitlines():
            try:
                if json.loads(text).get("step", 0) <= step:
                    kept.append(text)
            except json.JSONDecodeError:
                continue
    write_text_atomic(metrics_path, "".join(f"{text}\n" for text in kept))

    end = min(t_cfg.max_iters, stop_after) if stop_after is not None else t_cfg.max_iters
    per_epoch = EpochBatchSampler.batches_per_epoch(len(dataset), t_cfg.batch_size)
    written: list[dict[str, Any]] = []
    sums: dict[str, float] = {}
    window_steps = window_images = 0
    t_start = t_window = time.perf_counter()
    last_ckpt = previous

    def checkpoint(at: int) -> Path:
        path = out / CHECKPOINT_DIR / f"step_{at:07d}.pt"
        save_checkpoint(
            path,
            Checkpoint(
                model={k: v.detach().cpu() for k, v in model.state_dict().items()},
                config=config.to_dict(),
                config_hash=recipe_hash(config),
                step=at,
                dataset_hash=data_hash,
                optimizer=optimizer.state_dict(),
                scheduler=scheduler.state_dict(),
                scaler=scaler.state_dict() if use_amp else None,
                rng=_rng_state(),
                extra={"resume_key": key, "last_metrics": written[-1] if written else None},
            ),
        )
        if t_cfg.keep_checkpoints:
            for old in sorted((out / CHECKPOINT_DIR).glob("step_*.pt"))[: -t_cfg.keep_checkpoints]:
                old.unlink(missing_ok=True)
        log.info("checkpoint %s", path)
        return path

    model.train()
    bar = tqdm(total=end, initial=step, desc=f"train {config.name}", unit="it", disable=not progress)
    try:
        with open(metrics_path, "a", encoding="utf-8") as metrics_file:
            while step < end:
                epoch, offset = divmod(step, per_epoch)
                if hasattr(dataset, "set_epoch"):
                    dataset.set_epoch(epoch)
                loader = torch.utils.data.DataLoader(
                    dataset,  # type: ignore[arg-type]
                    batch_sampler=EpochBatchSampler(
                        len(dataset), t_cfg.batch_size, seed=t_cfg.seed, epoch=epoch, start=offset
                    ),
                    collate_fn=collate_fn,
                    num_workers=config.data.num_workers,
                    pin_memory=device.type == "cuda",
                )
                for batch in loader:
                    batch = batch.to(device, non_blocking=True)
                    with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=use_amp):
                        losses = model(batch)
                    if "loss" not in losses:
                        raise ConfigError(f"model {config.model.name} returned no 'loss' (keys: {sorted(losses)})")
                    loss = losses["loss"]
                    if not torch.isfinite(loss.detach()).all() and not use_amp:
                        parts = ", ".join(f"{k} {float(v.detach()):.4g}" for k, v in losses.items())
                        raise NonFiniteError(f"{config.name}: non-finite loss at iteration {step + 1} ({parts})")
                    optimizer.zero_grad(set_to_none=True)
                    scaler.scale(loss).backward()
                    if t_cfg.grad_clip > 0:
                        scaler.unscale_(optimizer)
                        torch.nn.utils.clip_grad_norm_(model.parameters(), t_cfg.grad_clip)
                    lr = optimizer.param_groups[0]["lr"]
                    scaler.step(optimizer)
                    scaler.update()
                    scheduler.step()
                    step += 1
                    window_steps += 1
                    window_images += len(batch)
                    for k, v in losses.items():
                        sums[k] = sums.get(k, 0.0) + float(v.detach())
                    bar.update()
                    bar.set_postfix(loss=f"{float(loss.detach()):.4f}", refresh=False)
                    if step % t_cfg.log_every == 0 or step == end:
                        now = time.perf_counter()
                        line = {
                            "step": step,
                            "epoch": epoch,
                            "lr": lr,
                            **{k: v / window_steps for k, v in sums.items()},
                            "images_per_s": window_images / max(now - t_window, 1e-9),
                            "seconds": now - t_start,
                        }
                        metrics_file.write(json.dumps(line) + "\n")
                        metrics_file.flush()
                        written.append(line)
                        sums, window_steps, window_images, t_window = {}, 0, 0, now
                    if step % t_cfg.checkpoint_every == 0 or step == end:
                        last_ckpt = checkpoint(step)
                    if step >= end:
                        break
    finally:
        bar.close()
    if last_ckpt is None or not last_ckpt.name.endswith(f"{step:07d}.pt"):
        last_ckpt = checkpoint(step)
    weights = out / FINAL_NAME
    if step >= t_cfg.max_iters:
        save_checkpoint(
            weights,
            Checkpoint(
                model={k: v.detach().cpu() for k, v in model.state_dict().items()},
                config=config.to_dict(),
                config_hash=recipe_hash(config),
                step=step,
                dataset_hash=data_hash,
                extra={"last_metrics": written[-1] if written else None},
            ),
        )
    else:
        weights = last_ckpt
    return TrainResult(
        out=out, step=step, weights=weights, checkpoint=last_ckpt, metrics=written,
        seconds=time.perf_counter() - t_start,
    )  # fmt: skip
