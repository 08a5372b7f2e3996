"""Build configuration: one dataclass tree, loaded from TOML and ``--set key=value`` overrides.

Every parameter of the label pipeline lives here, with its default and the reason for it
(``docs/pipeline.md``). Unknown keys are rejected with a did-you-mean; the resolved config and its
hash are recorded in every output, so a shard says exactly how it was made.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass, field
from typing import Any

from graspnet_planar.errors import ConfigError
from graspnet_planar.protocol import PROTOCOLS
from graspnet_planar.scoring.contacts import GRASPNET_FRICTION_COEFFICIENTS
from graspnet_planar.tomlconfig import coerce_value, key_hint, parse_override, read_toml

__all__ = [
    "RESCORE_MODELS",
    "GraspSelectionConfig",
    "PipelineConfig",
    "RefineConfig",
    "RescoreConfig",
    "ViewSelectionConfig",
    "config_hash",
    "load_config",
]


@dataclass(frozen=True)
class ViewSelectionConfig:
    #: Keep views whose viewing axis is within this angle of the downward table normal (DGCAN: 15°).
    max_tilt_deg: float = 15.0


@dataclass(frozen=True)
class GraspSelectionConfig:
    #: Source labels kept: 0 < μ ≤ max_friction (GraspNet's grid stops at 1.2) and not in scene collision.
    max_friction: float = 1.2
    #: Keep labels whose approach is within this angle of the camera axis before re-orienting them.
    #: 30° keeps enough candidates that most objects get labels; larger angles move the gripper more
    #: and mostly produce grasps that fail re-scoring.
    max_approach_deg: float = 30.0


#: The rescore models: the evaluator's own (point model + SDF force closure) or the exact one.
RESCORE_MODELS = ("benchmark", "exact")


@dataclass(frozen=True)
class RescoreConfig:
    #: Who judges each label, after its rectangle is turned back into the 6-DoF grasp the benchmark
    #: scores (docs/pipeline.md): "benchmark" — the evaluator's own functions and parameters
    #: (``rescore.protocol``'s point model, empty rule and SDF force closure), so every label is a
    #: grasp the benchmark scores as a success, with the μ it gets there; "exact" — fcl against the
    #: meshes and mesh-ray force closure (physically exact, no empty rule; the benchmark disagrees
    #: with about one label in seven).
    model: str = "benchmark"
    #: The protocol whose grasp depth, point model and μ list judge the labels (model "benchmark";
    #: with "exact", only its grasp depth is read).
    protocol: str = "graspnet-planar-v1"
    #: Also count the volume the palm sweeps on its way in as a collision (model "exact" only).
    approach_sweep: bool = False
    #: The μ grid of the new force-closure scores (GraspNet's; model "exact" only: "benchmark" uses
    #: the protocol's).
    friction_coefficients: tuple[float, ...] = GRASPNET_FRICTION_COEFFICIENTS


@dataclass(frozen=True)
class RefineConfig:
    #: Off by default: shards hold the complete re-scored label set; refinement (DGCAN trained on
    #: "top 10 %, depth filter, NMS 0.02 m / 10°" labels) is a training-time choice.
    enabled: bool = False
    #: Keep this fraction of each view's grasps, best scores first.
    top_fraction: float = 0.1
    #: Planar NMS: suppress a grasp within this fingertip distance (m) ...
    nms_distance: float = 0.02
    #: ... and this closing-axis angle (degrees, modulo 180) of a better one.
    nms_angle_deg: float = 10.0
    #: Depth sanity: the fingertips may lie at most this far (m) beyond the observed surface ...
    max_depth_below_surface: float = 0.05
    #: ... and at most this far in front of it.
    max_depth_above_surface: float = 0.005


@dataclass(frozen=True)
class PipelineConfig:
    views: ViewSelectionConfig = field(default_factory=ViewSelectionConfig)
    grasps: GraspSelectionConfig = field(default_factory=GraspSelectionConfig)
    rescore: RescoreConfig = field(default_factory=RescoreConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)

    def to_dict(self) -> dict[str, Any]:
        """The resolved config as plain JSON-able values."""
        return json.loads(json.dumps(dataclasses.asdict(self)))


_SECTIONS: dict[str, type] = {
    "views": ViewSelectionConfig,
    "grasps": GraspSelectionConfig,
    "rescore": RescoreConfig,
    "refine": RefineConfig,
}


def _keys() -> list[str]:
    return [f"{section}.{f.name}" for section, cls in _SECTIONS.items() for f in dataclasses.fields(cls)]


def _check(cfg: PipelineConfig) -> None:
    problems = []
    if not 0 < cfg.views.max_tilt_deg <= 90:
        problems.append("views.max_tilt_deg must be in (0, 90]")
    if not 0 < cfg.grasps.max_approach_deg < 90:
        problems.append("grasps.max_approach_deg must be in (0, 90)")
    if not cfg.grasps.max_friction > 0:
        problems.append("grasps.max_friction must be positive")
    if not cfg.rescore.friction_coefficients or min(cfg.rescore.friction_coefficients) <= 0:
        problems.append("rescore.friction_coefficients must be positive numbers")
    if cfg.rescore.model not in RESCORE_MODELS:
        known = ", ".join(map(repr, RESCORE_MODELS))
        problems.append(f"rescore.model must be one of {known}, got {cfg.rescore.model!r}")
    if cfg.rescore.protocol not in PROTOCOLS:
        problems.append(f"rescore.protocol: unknown protocol {cfg.rescore.protocol!r}; known: {', '.join(PROTOCOLS)}")
    elif cfg.rescore.model == "benchmark":
        if cfg.rescore.approach_sweep:
            problems.append("rescore.approach_sweep applies to rescore.model = 'exact' only (the evaluator has none)")
        if tuple(cfg.rescore.friction_coefficients) != PROTOCOLS[cfg.rescore.protocol].friction_coefficients:
            problems.append(
                "rescore.friction_coefficients applies to rescore.model = 'exact' only "
                f"(the benchmark model uses protocol {cfg.rescore.protocol}'s)"
            )
    if not 0 < cfg.refine.top_fraction <= 1:
        problems.append("refine.top_fraction must be in (0, 1]")
    if cfg.refine.nms_distance < 0 or cfg.refine.nms_angle_deg < 0:
        problems.append("refine.nms_distance and refine.nms_angle_deg must be >= 0")
    if problems:
        raise ConfigError("; ".join(problems))


def _apply(cfg: PipelineConfig, key: str, value: Any, source: str) -> PipelineConfig:
    known = _keys()
    if key not in known:
        raise ConfigError(f"{source}: unknown config key {key!r}{key_hint(key, known)}")
    section, name = key.split(".", 1)
    sub = getattr(cfg, section)
    new_value = coerce_value(value, getattr(sub, name), key)
    return dataclasses.replace(cfg, **{section: dataclasses.replace(sub, **{name: new_value})})


def load_config(
    path: str | os.PathLike[str] | None = None, overrides: list[str] | tuple[str, ...] = ()
) -> PipelineConfig:
    """Defaults, then a TOML file, then ``key=value`` overrides (values in TOML syntax).

    Raises
    ------
    ConfigError
        Unknown keys (with a did-you-mean), wrong types, values out of range, bad TOML.
    """
    cfg = PipelineConfig()
    if path is not None:
        data = read_toml(path)
        for section, values in data.items():
            if not isinstance(values, dict):
                cfg = _apply(cfg, section, values, str(path))
                continue
            for name, value in values.items():
                cfg = _apply(cfg, f"{section}.{name}", value, str(path))
    for item in overrides:
        key, value = parse_override(item, example="refine.enabled=true")
        cfg = _apply(cfg, key, value, f"--set {item}")
    _check(cfg)
    return cfg


def config_hash(cfg: PipelineConfig) -> str:
    """First 16 hex digits of the SHA-256 of the canonical JSON of the resolved config."""
    blob = json.dumps(cfg.to_dict(), sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
