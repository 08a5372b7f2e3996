"""Checkpoints of the zoo's training runs: weights, optimiser state and the recipe that made them.

A checkpoint is one ``torch.save`` file of plain values and tensors (loadable with
``torch.load(weights_only=True)``): the model's ``state_dict``, the optimiser, LR-scheduler and
loss-scaler states, the iteration, the random-number states, the resolved recipe
(:meth:`ZooConfig.to_dict`) with its :func:`~model_zoo.config.recipe_hash`, the hash of the shard
folder it trained on (:func:`dataset_hash`) and the package and torch versions. It is written to a
temporary file in the same folder, fsynced and renamed, so a crash never leaves a truncated
checkpoint under the final name. ``predict`` needs only the weights and the recipe.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from graspnet_planar.errors import OutputError, SourceDataError

if TYPE_CHECKING:
    import torch

    from model_zoo.config import ZooConfig

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "Checkpoint",
    "dataset_hash",
    "load_checkpoint",
    "load_state_dict_checked",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = "graspnet-planar-zoo-checkpoint"
#: Version of the checkpoint layout; readers refuse versions they do not know.
CHECKPOINT_VERSION = 1


@dataclass
class Checkpoint:
    """The contents of a checkpoint file.

    Attributes
    ----------
    model : dict of str to Tensor
        The model's ``state_dict`` (on the CPU).
    config : dict
        The resolved recipe, :meth:`ZooConfig.to_dict`.
    config_hash : str
        :func:`~model_zoo.config.recipe_hash` of that recipe.
    step : int
        Iterations done.
    dataset_hash : str or None
        :func:`dataset_hash` of the training shards (``None`` for weights from elsewhere).
    optimizer, scheduler, scaler : dict or None
        ``state_dict`` s of the optimiser, the LR scheduler and the AMP loss scaler.
    rng : dict or None
        Random-number states (``torch``, ``torch_cuda``) to resume bit-for-bit.
    extra : dict
        Free-form JSON-able values (the run's last metrics, ...).
    package_version, torch_version, created : str
        Filled in by :func:`save_checkpoint`.
    """

    model: dict[str, Any]
    config: dict[str, Any]
    config_hash: str
    step: int = 0
    dataset_hash: str | None = None
    optimizer: dict[str, Any] | None = None
    scheduler: dict[str, Any] | None = None
    scaler: dict[str, Any] | None = None
    rng: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    package_version: str = ""
    torch_version: str = ""
    created: str = ""

    def zoo_config(self, *, check_model: bool = True) -> ZooConfig:
        """The recipe as a :class:`~model_zoo.config.ZooConfig`."""
        from model_zoo.config import config_from_dict

        return config_from_dict(self.config, check_model=check_model, source="checkpoint")


def dataset_hash(shards: str | os.PathLike[str]) -> str:
    """16 hex digits identifying a shard folder's content: its build config hash and every shard's
    file name and SHA-256, from ``manifest.json`` (creation times and paths do not count).

    Raises
    ------
    SourceDataError
        No or a malformed manifest.
    """
    from graspnet_planar.shards import read_manifest

    manifest = read_manifest(shards)
    content = {
        "config_hash": manifest["config_hash"],
        "shards": sorted((e["file"], e["sha256"]) for e in manifest["shards"]),
    }
    blob = json.dumps(content, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def save_checkpoint(path: str | os.PathLike[str], checkpoint: Checkpoint) -> Path:
    """Write ``checkpoint`` to ``path`` atomically (temporary file, fsync, rename); returns the path.

    Raises
    ------
    OutputError
        The file cannot be written (a full disk, missing permissions); nothing is left behind.
    """
    import torch

    from graspnet_planar import __version__

    path = Path(path)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        **{k: v for k, v in checkpoint.__dict__.items()},
        "package_version": __version__,
        "torch_version": str(torch.__version__),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            torch.save(payload, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise OutputError(f"{path}: cannot write the checkpoint ({exc})") from exc
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
    try:
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:  # some file systems cannot open folders: the rename is still done
        return path
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)
    return path


_REQUIRED = {"model": dict, "config": dict, "config_hash": str, "step": int}


def load_checkpoint(path: str | os.PathLike[str], *, map_location: str | torch.device = "cpu") -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint` (``weights_only``: no code runs on load).

    Raises
    ------
    SourceDataError
        Missing, unreadable, not a zoo checkpoint, or of an unknown version; names the file.
    """
    import pickle
    import zipfile

    import torch

    path = Path(path)
    if not path.is_file():
        raise SourceDataError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as exc:
        raise SourceDataError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise SourceDataError(
            f"{path}: not a model-zoo checkpoint (format must be {CHECKPOINT_FORMAT!r}; a bare state_dict "
            "can be loaded into a model with model_zoo.checkpoint.load_state_dict_checked)"
        )
    if payload.get("version") != CHECKPOINT_VERSION:
        raise SourceDataError(
            f"{path}: checkpoint version {payload.get('version')!r}; this reader knows {CHECKPOINT_VERSION}"
        )
    for key, kind in _REQUIRED.items():
        if not isinstance(payload.get(key), kind):
            raise SourceDataError(f"{path}: checkpoint field {key!r} must be a {kind.__name__}")
    fields = set(Checkpoint.__dataclass_fields__)
    return Checkpoint(**{k: v for k, v in payload.items() if k in fields})


def load_state_dict_checked(model: torch.nn.Module, state: dict[str, Any], *, source: str) -> None:
    """``model.load_state_dict(state)`` with one clear error listing missing, unexpected and mis-shaped keys.

    Raises
    ------
    SourceDataError
        The weights do not fit the model; the message names ``source`` and up to five keys of each kind.
    """
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [
        f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}"
        for k in own
        if k in state and hasattr(state[k], "shape") and tuple(state[k].shape) != tuple(own[k].shape)
    ]
    if missing or unexpected or shapes:
        parts = []
        for what, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", shapes)):
            if keys:
                parts.append(f"{len(keys)} {what} ({', '.join(keys[:5])}{' ...' if len(keys) > 5 else ''})")
        raise SourceDataError(f"{source}: the weights do not fit the model {type(model).__name__}: {'; '.join(parts)}")
    model.load_state_dict(state)
