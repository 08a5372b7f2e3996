"""Recipe configuration of the model zoo: one TOML file per recipe, ``--set key=value`` overrides.

A recipe names a model of :data:`model_zoo.registry.MODELS` and its options (the ``[model]``
table: ``name`` plus the builder's keyword-only arguments), the data (``[data]``), the training
schedule (``[train]``) and the prediction settings (``[predict]``). Files may start from another
recipe (``extends = "dgcan_r50"``) and change only what differs, so an ablation states exactly
the one thing it ablates. Unknown keys are rejected with a did-you-mean, the model's options are
checked against its builder's signature, and :func:`recipe_hash` identifies the resolved recipe in
every checkpoint (``docs/zoo.md``).

Reading files, override values (TOML syntax, bare words as strings), the did-you-mean and the
type coercion are :mod:`graspnet_planar.tomlconfig`'s, shared with the label pipeline and the
server config; the hash is the pipeline's (:func:`graspnet_planar.config.config_hash`).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from graspnet_planar.config import config_hash
from graspnet_planar.errors import ConfigError
from graspnet_planar.ranges import parse_id_ranges
from graspnet_planar.sources.graspnet import CAMERAS
from graspnet_planar.tomlconfig import coerce_value, key_hint, parse_override, read_toml

__all__ = [
    "CONFIG_DIR",
    "DataConfig",
    "ModelConfig",
    "PredictConfig",
    "TrainConfig",
    "ZooConfig",
    "config_from_dict",
    "load_zoo_config",
    "packaged_configs",
    "recipe_hash",
    "resolve_config_path",
]

#: The packaged recipes (``model_zoo/configs/*.toml``; the repository's ``configs`` links here).
CONFIG_DIR = Path(__file__).resolve().parent / "configs"


@dataclass(frozen=True)
class ModelConfig:
    """``[model]``: a registry name and the keyword-only options of its builder."""

    #: Key of :data:`model_zoo.registry.MODELS`.
    name: str = "dgcan"
    #: Builder keyword arguments; options not given take the builder's defaults.
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class DataConfig:
    """``[data]``: which views train a model and how they are prepared (``model_zoo.data``)."""

    #: Shard folder (``graspnet-planar build`` output); ``--shards`` on the command line wins.
    shards: str = "shards"
    #: Cameras whose shards are used (the paper trains and tests RealSense and Kinect separately).
    cameras: tuple[str, ...] = ("realsense",)
    #: Training scenes (GraspNet's train split).
    train_scenes: str = "0-99"
    #: Batch pixel = original pixel × scale (the paper trains at the full 1280×720).
    scale: float = 1.0
    #: Random horizontal flip probability (training only; ``model_zoo.transforms.Augmentation``).
    flip_prob: float = 0.5
    #: Probability of a random rotation, and its range ±degrees (the code: 0.5 and 180°).
    rotate_prob: float = 0.5
    rotate_deg: float = 180.0
    #: Drop the labels whose centre a rotation moves out of the image.
    drop_outside: bool = True
    #: Depth hole filling (``nearest`` | ``farthest``) and bilateral smoothing (``model_zoo.transforms.DepthFilter``):
    #: spatial sigma in original pixels (0 = off) and range sigma in metres.
    depth_fill: str = "nearest"
    depth_sigma_space: float = 2.0
    depth_sigma_range: float = 0.01
    #: Data-loader worker processes.
    num_workers: int = 2
    #: Ground-truth refinement at load time (``graspnet_planar.pipeline.refine``, the label
    #: pipeline's rule): of each view's force-closure labels keep those whose depth is sane against
    #: the observed depth, then the best ``refine_top_fraction`` by score, then a planar grasp NMS
    #: (``refine_nms_distance`` m between fingertip centres, ``refine_nms_angle_deg``). The paper's
    #: recipes: on (DGCAN's labels are "top 10 %, depth filter, NMS 0.02 m / 10°"); ``false`` keeps all.
    refine_labels: bool = False
    refine_top_fraction: float = 0.1
    refine_nms_distance: float = 0.02
    refine_nms_angle_deg: float = 10.0
    #: Keep every prepared view in memory after its first use (small sets, no augmentation, no workers).
    cache: bool = False
    #: Folder of the on-disk cache of prepared views (decoded, resized, depth-filtered once; keyed by
    #: the shards' SHA-256 and these settings, so stale entries are never read; ``model_zoo.data``):
    #: ``auto`` = :func:`model_zoo.data.default_view_cache`, ``off`` = prepare every view every epoch.
    view_cache: str = "auto"


@dataclass(frozen=True)
class TrainConfig:
    """``[train]``: the optimiser and schedule (DGCAN's: SGD, warm-up, one step decay)."""

    #: Views per iteration (the paper: 4 on four GPUs).
    batch_size: int = 4
    #: Iterations in total.
    max_iters: int = 64500
    #: ``sgd`` (DGCAN, Chu et al.) or ``adam`` (GG-CNN2's and GR-ConvNet's own recipes; momentum unused).
    optimizer: str = "sgd"
    #: Base learning rate, SGD momentum and weight decay.
    lr: float = 5e-4
    momentum: float = 0.9
    weight_decay: float = 1e-4
    #: Linear warm-up: the rate rises from ``lr × warmup_ratio`` to ``lr`` over this many iterations.
    warmup_iters: int = 500
    warmup_ratio: float = 1e-3
    #: Iterations at which the rate is multiplied by ``lr_gamma``.
    lr_steps: tuple[int, ...] = (43000,)
    lr_gamma: float = 0.1
    #: Clip the gradient to this global L2 norm (0 = off).
    grad_clip: float = 35.0
    #: Mixed precision (float16 autocast and loss scaling); used on CUDA only.
    amp: bool = True
    #: Seed of the data order, the augmentation and the model's sampling.
    seed: int = 0
    #: Write a checkpoint every N iterations (and always at the end); keep the newest K (0 = all).
    checkpoint_every: int = 5000
    keep_checkpoints: int = 3
    #: Append a metrics line every N iterations.
    log_every: int = 20
    #: ``auto`` (CUDA when available), ``cpu``, ``cuda``, ``cuda:1``...
    device: str = "auto"


@dataclass(frozen=True)
class PredictConfig:
    """``[predict]``: the prediction run (``graspnet-planar zoo predict``)."""

    #: Views per forward pass.
    batch_size: int = 1
    #: Keep at most this many grasps per view, best first (0 = the submission row cap).
    max_per_view: int = 0
    #: DGCAN-CD: drop grasps that collide with the observed depth point cloud.
    collision_filter: bool = False
    #: The collision filter's parameters: these defaults are graspnet-baseline's
    #: ModelFreeCollisionDetector (voxel 0.01 m, threshold 0.01, the raw depth); DGCAN's code, in
    #: ``dgcan_r50_cd``, uses voxel 0.008 m, threshold 0.001 and the filtered depth.
    collision_voxel_size: float = 0.01
    collision_approach_dist: float = 0.05
    collision_thresh: float = 0.01
    #: Depth the collision filter reads, at the original resolution: ``raw`` (the sensor's, holes
    #: dropped) or ``filtered`` (holes filled and smoothed by the recipe's ``[data] depth_*`` filter).
    collision_depth: str = "raw"


@dataclass(frozen=True)
class ZooConfig:
    """A resolved recipe."""

    #: Short name (defaults to the file's stem).
    name: str = "custom"
    description: str = ""
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    predict: PredictConfig = field(default_factory=PredictConfig)

    def to_dict(self) -> dict[str, Any]:
        """The resolved recipe as plain JSON-able values (``[model]`` flattened like the TOML)."""
        out = json.loads(json.dumps(dataclasses.asdict(self), default=_jsonable))
        options = out["model"].pop("options")
        out["model"].update(options)
        return out  # type: ignore[no-any-return]

    def to_toml(self) -> str:
        """The resolved recipe as a TOML file (no ``extends``): reloading it gives the same config."""
        d = self.to_dict()
        lines = [f"name = {_toml_value(d.pop('name'))}", f"description = {_toml_value(d.pop('description'))}"]
        for section, values in d.items():
            lines += ["", f"[{section}]"] + [f"{k} = {_toml_value(v)}" for k, v in values.items()]
        return "\n".join(lines) + "\n"

    @property
    def train_scene_ids(self) -> list[int]:
        return parse_id_ranges(self.data.train_scenes, what="data.train_scenes")


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return dict(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ConfigError(f"cannot write {value!r} as a TOML value")


#: Keys that say where and how fast a run goes, not what it computes: left out of :func:`recipe_hash`.
NOT_HASHED = (
    "data.shards",
    "data.num_workers",
    "data.view_cache",
    "train.device",
    "train.checkpoint_every",
    "train.keep_checkpoints",
    "train.log_every",
    "name",
    "description",
)

_SECTIONS: dict[str, type] = {"data": DataConfig, "train": TrainConfig, "predict": PredictConfig}
_TOP = ("name", "description")


class _Hashable:
    def __init__(self, d: dict[str, Any]) -> None:
        self._d = d

    def to_dict(self) -> dict[str, Any]:
        return self._d


def recipe_hash(config: ZooConfig) -> str:
    """16 hex digits identifying what a recipe computes (every key but :data:`NOT_HASHED`).

    The model's options the recipe leaves out enter with the builder's defaults, so a recipe that
    relies on a default (``regression_pixels``, ``attention_logits``...) hashes differently when
    that default changes.
    """
    d = config.to_dict()
    try:
        defaults = _builder_defaults(config.model.name)
    except ConfigError:  # an unregistered model: only what the recipe states
        defaults = None
    if defaults:
        resolved = json.loads(json.dumps(defaults, default=_jsonable))
        d["model"] = {**resolved, **d["model"]}
    for key in NOT_HASHED:
        section, _, name = key.rpartition(".")
        (d[section] if section else d).pop(name, None)
    return config_hash(_Hashable(d))  # type: ignore[arg-type]  # the hash needs only .to_dict()


# ----------------------------------------------------------------------------- files
def packaged_configs() -> dict[str, Path]:
    """``{name: path}`` of the packaged recipes, sorted by name."""
    return {p.stem: p for p in sorted(CONFIG_DIR.glob("*.toml"))}


def resolve_config_path(spec: str | os.PathLike[str], *, relative_to: Path | None = None) -> Path:
    """A config file from a path, or a packaged recipe from its name (``dgcan_r50``, ``dgcan_r50.toml``).

    A path that exists wins; ``configs/NAME.toml`` also finds the packaged recipe from any folder.

    Raises
    ------
    ConfigError
        Neither a file nor a packaged name (the message lists the close packaged names).
    """
    path = Path(spec)
    candidates = [path] if relative_to is None or path.is_absolute() else [relative_to / path, path]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    packaged = packaged_configs()
    stem = path.stem if path.suffix == ".toml" else path.name
    if stem in packaged and (path.parent in (Path("."), Path("configs")) or path.parent.name == "configs"):
        return packaged[stem]
    close = difflib.get_close_matches(stem, list(packaged), n=3, cutoff=0.5)
    hint = f"; did you mean {', '.join(close)}?" if close else f"; packaged recipes: {', '.join(packaged)}"
    raise ConfigError(f"{spec}: no such config file or packaged recipe{hint}")


def _merge(base: dict[str, Any], child: dict[str, Any]) -> dict[str, Any]:
    """``child`` over ``base``; a ``[model]`` naming another model does not inherit the base's options."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    for key, value in child.items():
        if (
            key == "model"
            and isinstance(value, dict)
            and "name" in value
            and value["name"] != out.get(key, {}).get("name")
        ):
            out[key] = dict(value)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def _load_file(path: Path, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    resolved = path.resolve()
    if resolved in chain:
        loop = " -> ".join(str(p) for p in (*chain, resolved))
        raise ConfigError(f"{path}: 'extends' loops back on itself ({loop})")
    data = read_toml(path)
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: extends must be a config name or path, got {parent!r}")
    try:
        parent_path = resolve_config_path(parent, relative_to=path.parent)
    except ConfigError as exc:
        raise ConfigError(f"{path}: extends: {exc}") from None
    return _merge(_load_file(parent_path, (*chain, resolved)), data)


# ----------------------------------------------------------------------------- values
def _known_keys(model_keys: Sequence[str]) -> list[str]:
    keys = [*_TOP, "model.name", *(f"model.{k}" for k in model_keys)]
    for section, cls in _SECTIONS.items():
        keys += [f"{section}.{f.name}" for f in dataclasses.fields(cls)]
    return keys


def _suggest(key: str, known: Sequence[str], source: str) -> ConfigError:
    hint = key_hint(key, known, cutoff=0.6, match_last_part=True, list_known=False)
    return ConfigError(f"{source}: unknown config key {key!r}{hint}")


def _check(cfg: ZooConfig) -> None:
    t, d, p = cfg.train, cfg.data, cfg.predict
    problems = []
    if t.optimizer not in ("sgd", "adam"):
        problems.append(f"train.optimizer must be sgd or adam, got {t.optimizer!r}")
    if t.batch_size < 1 or p.batch_size < 1:
        problems.append("train.batch_size and predict.batch_size must be >= 1")
    if t.max_iters < 1:
        problems.append("train.max_iters must be >= 1")
    if not t.lr > 0 or t.momentum < 0 or t.weight_decay < 0:
        problems.append("train.lr must be > 0, train.momentum and train.weight_decay >= 0")
    if t.warmup_iters < 0 or not 0 < t.warmup_ratio <= 1:
        problems.append("train.warmup_iters must be >= 0 and train.warmup_ratio in (0, 1]")
    if any(s < 1 for s in t.lr_steps) or list(t.lr_steps) != sorted(t.lr_steps) or not t.lr_gamma > 0:
        problems.append("train.lr_steps must be increasing iterations >= 1 and train.lr_gamma > 0")
    if t.grad_clip < 0:
        problems.append("train.grad_clip must be >= 0 (0 = off)")
    if t.checkpoint_every < 1 or t.log_every < 1 or t.keep_checkpoints < 0:
        problems.append("train.checkpoint_every and train.log_every must be >= 1, train.keep_checkpoints >= 0")
    if not t.device or not (t.device in ("auto", "cpu", "mps") or t.device.partition(":")[0] == "cuda"):
        problems.append(f"train.device must be auto, cpu, cuda or cuda:N, got {t.device!r}")
    if not 0 < d.scale <= 4:
        problems.append("data.scale must be in (0, 4]")
    if not 0 <= d.flip_prob <= 1 or not 0 <= d.rotate_prob <= 1 or not 0 <= d.rotate_deg <= 180:
        problems.append("data.flip_prob and data.rotate_prob must be in [0, 1], data.rotate_deg in [0, 180]")
    if not d.cameras or any(c not in CAMERAS for c in d.cameras):
        problems.append(f"data.cameras must list realsense and/or kinect, got {list(d.cameras)}")
    if d.cache and (d.flip_prob > 0 or d.rotate_prob > 0 or d.num_workers > 0):
        problems.append(
            "data.cache needs data.flip_prob = 0, data.rotate_prob = 0 (augmented views differ each "
            "epoch) and data.num_workers = 0 (workers would each fill their own cache)"
        )
    if not 0 < d.refine_top_fraction <= 1 or d.refine_nms_distance < 0 or not 0 <= d.refine_nms_angle_deg <= 90:
        problems.append(
            "data.refine_top_fraction must be in (0, 1], data.refine_nms_distance >= 0 m, "
            "data.refine_nms_angle_deg in [0, 90]"
        )
    if d.num_workers < 0:
        problems.append("data.num_workers must be >= 0")
    if d.depth_fill not in ("nearest", "farthest") or d.depth_sigma_space < 0 or not d.depth_sigma_range > 0:
        problems.append(
            "data.depth_fill must be nearest or farthest, data.depth_sigma_space >= 0, data.depth_sigma_range > 0"
        )
    if p.max_per_view < 0:
        problems.append("predict.max_per_view must be >= 0 (0 = the submission row cap)")
    if min(p.collision_voxel_size, p.collision_approach_dist, p.collision_thresh) <= 0:
        problems.append("predict.collision_* must be > 0")
    if p.collision_depth not in ("raw", "filtered"):
        problems.append(f"predict.collision_depth must be raw or filtered, got {p.collision_depth!r}")
    if problems:
        raise ConfigError(f"{cfg.name}: " + "; ".join(problems))
    parse_id_ranges(d.train_scenes, what="data.train_scenes")


def load_zoo_config(
    spec: str | os.PathLike[str] | None = None,
    overrides: Sequence[str] = (),
    *,
    check_model: bool = True,
) -> ZooConfig:
    """Defaults, then a recipe (a TOML path or a packaged name, with its ``extends`` chain), then overrides.

    Parameters
    ----------
    spec : path or str, optional
        A TOML file, or the name of a packaged recipe (:func:`packaged_configs`). ``None``: defaults.
    overrides : sequence of str
        ``section.key=value`` items (values in TOML syntax; a bare word is a string), applied in order.
    check_model : bool
        Check ``[model]`` against the builder's keyword-only arguments and their default types
        (imports the model's module, hence torch).

    Raises
    ------
    ConfigError
        Unknown keys (with a did-you-mean), an unknown model, wrong types, values out of range,
        bad TOML, a missing file or an ``extends`` loop.
    """
    data: dict[str, Any] = {}
    name = "custom"
    if spec is not None:
        path = resolve_config_path(spec)
        data = _load_file(path)
        name = path.stem
    source = str(spec) if spec is not None else "defaults"
    return _build(data, name, source, overrides, check_model)


def config_from_dict(
    data: Mapping[str, Any], *, check_model: bool = True, source: str = "config", overrides: Sequence[str] = ()
) -> ZooConfig:
    """The recipe of :meth:`ZooConfig.to_dict` (e.g. from a checkpoint), checked like a file.

    Raises
    ------
    ConfigError
        As :func:`load_zoo_config`.
    """
    data = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in data.items()}
    name = data.get("name", "custom")
    return _build(data, name if isinstance(name, str) else "custom", source, overrides, check_model)


def _build(data: dict[str, Any], name: str, source: str, overrides: Sequence[str], check_model: bool) -> ZooConfig:
    flat: list[tuple[str, Any, str]] = []
    for key, value in data.items():
        if isinstance(value, dict):
            flat += [(f"{key}.{k}", v, source) for k, v in value.items()]
        else:
            flat.append((key, value, source))
    flat += [(*parse_override(item, example="train.lr=0.001"), f"--set {item}") for item in overrides]

    model_name = ModelConfig().name
    for key, value, src in flat:
        if key == "model.name":
            if not isinstance(value, str):
                raise ConfigError(f"{src}: model.name must be a string, got {value!r}")
            model_name = value
    builder_defaults = _builder_defaults(model_name) if check_model else None
    known = _known_keys(list(builder_defaults or ()))

    top: dict[str, Any] = {"name": name, "description": ""}
    sections: dict[str, dict[str, Any]] = {s: {} for s in _SECTIONS}
    options: dict[str, Any] = {}
    for key, value, src in flat:
        if key == "model.name":
            continue
        section, _, attr = key.partition(".")
        if key in _TOP:
            if not isinstance(value, str):
                raise ConfigError(f"{src}: {key} must be a string, got {value!r}")
            top[key] = value
        elif section == "model" and attr:
            if builder_defaults is not None:
                if attr not in builder_defaults:
                    raise _suggest(key, known, src)
                value = coerce_value(value, builder_defaults[attr], key)
            options[attr] = value
        elif section in _SECTIONS and attr in {f.name for f in dataclasses.fields(_SECTIONS[section])}:
            default = getattr(_SECTIONS[section](), attr)
            sections[section][attr] = coerce_value(value, default, key)
        else:
            raise _suggest(key, known, src)
    top.pop("extends", None)
    cfg = ZooConfig(
        name=top["name"],
        description=top["description"],
        model=ModelConfig(name=model_name, options=dict(sorted(options.items()))),
        **{s: _SECTIONS[s](**values) for s, values in sections.items()},
    )
    _check(cfg)
    return cfg


def _builder_defaults(model_name: str) -> dict[str, Any] | None:
    """``{option: default}`` of a registered builder's keyword-only arguments (``None``: it takes any)."""
    from model_zoo.registry import builder_options

    return builder_options(model_name)
