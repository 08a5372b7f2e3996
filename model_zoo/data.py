"""A ``torch`` dataset over a GraspNet-Planar shard folder, and batching into :class:`model_zoo.api.Batch`.

:class:`ShardDataset` lists the views of a finished build (``manifest.json``) that pass the scene,
camera, split and (optional) camera-tilt filters, and turns each into a :class:`ViewSample`:

1. read the view with :class:`graspnet_planar.shards.ShardReader` (one chunk), decode each PNG once;
2. resize by the dataset's scale (``u_batch = scale · u_original``; the raw depth by a normalised
   convolution that ignores holes, :func:`model_zoo.transforms.resize_depth`), pad to ``image_size``;
3. depth: fill the holes and smooth (:class:`model_zoo.transforms.DepthFilter`) → ``depth``;
   the unfilled metres stay as ``depth_raw``;
4. training only: random flip and rotation of RGB, both depths and labels together
   (:class:`model_zoo.transforms.Augmentation`); the corners a rotation brings in are holes in
   ``depth_raw`` and filled again (same rule, no second smoothing) in ``depth``;
5. RGB: ImageNet normalisation.

Steps 1–3 do not depend on the epoch, so with a ``cache_dir`` they run once per view: the result
(resized RGB, both depths, the labels, the camera) is stored as one ``.npz`` file under
``cache_dir/<settings key>/<shard SHA-256>/<view>.npz``. The settings key hashes everything that
changes the result (scale, image size, depth filter, label rule, the entry layout's version, the
package version), and
the shard's SHA-256 comes from the manifest, so a rebuilt shard or a changed setting never reads a
stale entry. Entries are written atomically (:class:`graspnet_planar.fileio.AtomicFile`); one that
cannot be read back (truncated, wrong arrays) is logged and rebuilt. Augmentation (step 4) and
normalisation stay on the fly, so a cached sample equals an uncached one exactly.

Labels are the shard grasps that pass force closure (``friction_coefficient > 0``), refined when a
``refine`` rule is given (DGCAN's label folder: top 10 %, depth filter, NMS 0.02 m / 10°), as
``(u, v, d, w, h, θ, score)`` rows in the sample's pixels.

Readers are opened lazily, per process, so the dataset is safe with ``DataLoader(num_workers > 0)``
(forked or spawned workers each open their own files); :func:`make_loader` builds such a loader
with :func:`collate_views`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from graspnet_planar.config import RefineConfig
from graspnet_planar.errors import ConfigError, SourceDataError
from model_zoo.api import Batch, ViewMeta
from model_zoo.transforms import (
    Augmentation,
    DepthFilter,
    apply_augmentation,
    augment_filled_depth,
    normalize_rgb,
    resize_depth,
    resize_image,
    resized_shape,
)

__all__ = [
    "VIEW_CACHE_VERSION",
    "ShardDataset",
    "ViewKey",
    "ViewSample",
    "collate_views",
    "default_view_cache",
    "make_loader",
]

log = logging.getLogger(__name__)

#: Layout of a view-cache entry (the arrays it holds and what they mean); part of the settings key.
VIEW_CACHE_VERSION = 1


def default_view_cache() -> Path | None:
    """Where prepared views are cached by default: ``zoo-views`` in the project's one cache folder
    (:func:`graspnet_planar.cache.default_cache_dir`: ``$GRASPNET_PLANAR_CACHE_DIR``, else the user
    cache folder, e.g. ``~/.cache/graspnet-planar``); ``None`` when that variable turns caching off."""
    from graspnet_planar.cache import default_cache_dir

    base = default_cache_dir()
    return None if base is None else base / "zoo-views"


@dataclass(frozen=True)
class ViewKey:
    """Where one view of the dataset lives: its shard file, scene, camera and view id."""

    shard: Path
    scene: int
    camera: str
    view: int


@dataclass
class ViewSample:
    """One view, ready to batch (see :class:`model_zoo.api.Batch` for the fields)."""

    rgb: torch.Tensor  # (3, H, W) float32, ImageNet-normalised
    depth: torch.Tensor  # (1, H, W) float32 metres, filled and smoothed
    depth_raw: torch.Tensor  # (1, H, W) float32 metres, 0 = hole
    grasps: torch.Tensor  # (N, 7) float32 (u, v, d, w, h, theta, score) in this sample's pixels
    meta: ViewMeta


@dataclass
class _Prepared:
    """A view after the epoch-independent steps (read, resize, pad, depth filter, labels)."""

    rgb: torch.Tensor  # (3, H, W) float32 0-255, not normalised
    depth_raw: torch.Tensor  # (1, H, W)
    depth: torch.Tensor  # (1, H, W) filled and smoothed
    grasps: torch.Tensor  # (N, 7) in this sample's pixels
    intrinsics: Any  # CameraIntrinsics
    scale: float
    valid_size: tuple[int, int]

    _ARRAYS = ("rgb", "depth_raw", "depth", "grasps", "intrinsics", "scale", "valid_size")

    def save(self, path: Path) -> None:
        from graspnet_planar.fileio import write_npz_atomic

        write_npz_atomic(
            path,
            {
                "rgb": self.rgb.numpy(),
                "depth_raw": self.depth_raw.numpy(),
                "depth": self.depth.numpy(),
                "grasps": self.grasps.numpy(),
                "intrinsics": np.array(json.dumps(dataclasses.asdict(self.intrinsics))),
                "scale": np.array(self.scale, dtype=np.float64),
                "valid_size": np.array(self.valid_size, dtype=np.int64),
            },
        )

    @classmethod
    def load(cls, path: Path) -> _Prepared:
        """Read an entry; ``ValueError`` (or ``OSError``, ``KeyError``...) when it is not a whole one."""
        from graspnet_planar.camera import CameraIntrinsics
        from graspnet_planar.fileio import read_npz

        stored = read_npz(path)
        arrays = {name: stored[name] for name in cls._ARRAYS}
        rgb, depth_raw, depth, grasps = (arrays[n] for n in ("rgb", "depth_raw", "depth", "grasps"))
        if rgb.ndim != 3 or rgb.shape[0] != 3 or depth.shape != (1, *rgb.shape[1:]) or depth_raw.shape != depth.shape:
            raise ValueError(f"image shapes {rgb.shape}, {depth_raw.shape}, {depth.shape} do not match")
        if grasps.ndim != 2 or grasps.shape[1] != 7 or arrays["valid_size"].shape != (2,):
            raise ValueError(f"grasps {grasps.shape} / valid_size {arrays['valid_size'].shape} malformed")
        w, h = (int(x) for x in arrays["valid_size"])
        return cls(
            torch.from_numpy(rgb),
            torch.from_numpy(depth_raw),
            torch.from_numpy(depth),
            torch.from_numpy(grasps),
            CameraIntrinsics(**json.loads(str(arrays["intrinsics"]))),
            float(arrays["scale"]),
            (w, h),
        )


class _Readers:
    """Shard readers of one process, opened on first use; closed when the process's copy dies."""

    def __init__(self) -> None:
        self.pid = os.getpid()
        self.open: dict[Path, Any] = {}

    def get(self, path: Path) -> Any:
        from graspnet_planar.shards import ShardReader

        if self.pid != os.getpid():  # a forked worker: close our copies of the parent's files (the
            for inherited in self.open.values():  # parent's own descriptors stay open), open new ones
                inherited.close()
            self.open = {}
            self.pid = os.getpid()
        reader = self.open.get(path)
        if reader is None:
            reader = self.open[path] = ShardReader(path)
        return reader

    def close(self) -> None:
        if self.pid == os.getpid():
            for reader in self.open.values():
                reader.close()
        self.open = {}

    def __del__(self) -> None:
        self.close()


class ShardDataset(torch.utils.data.Dataset):
    """The views of a shard folder as model inputs.

    Parameters
    ----------
    root : path-like
        A finished build: shards plus ``manifest.json``.
    scenes : iterable of int, optional
        Keep only these scenes.
    cameras : iterable of str, optional
        Keep only these cameras (``"realsense"``, ``"kinect"``).
    split : str, optional
        Keep only the scenes of a GraspNet split (``"train"``, ``"test"``, ``"test_seen"``,
        ``"test_similar"``, ``"test_novel"``, ``"all"``).
    max_tilt_deg : float, optional
        Keep only views whose camera tilt (angle between the optical axis and the downward table
        normal) is under this angle, as the planar protocol does (``benchmark.protocol``: 15°).
        Builds already keep only such views; this reads every view's pose once, at construction.
    scale : float, optional
        Output pixels per original pixel (``0.5``: 1280×720 → 640×360). Default 1, or what
        ``image_size`` implies.
    image_size : (width, height), optional
        Output size. Without ``scale`` the image is scaled to fit (aspect kept); the rest is padded
        at the right and bottom (RGB black, depth holes), so pixel coordinates do not move.
    augment : Augmentation, optional
        Training augmentation; ``None`` (evaluation) leaves the views as they are.
    depth_filter : DepthFilter
        Hole filling and smoothing of ``depth``.
    seed : int, optional
        With a seed, the augmentation of item ``i`` in epoch ``e`` is drawn from
        ``numpy.random.default_rng([seed, e, i])`` — reproducible whatever the worker count; call
        :meth:`set_epoch` every epoch. Without one, every draw takes fresh OS entropy.
    refine : graspnet_planar.config.RefineConfig, optional
        Ground-truth refinement of each view's force-closure labels at load time, the label
        pipeline's own rule (:func:`graspnet_planar.pipeline.refine`: depth sanity against the
        observed depth, the top fraction by score, planar grasp NMS), as DGCAN trained on "top 10 %,
        depth filter, NMS 0.02 m / 10°" labels; ``None`` keeps every label. Its ``enabled`` flag is
        not read: passing one refines.
    cache_dir : path-like, optional
        Keep the prepared views (read, resized, depth-filtered, labelled) in this folder and reuse
        them in later epochs and runs (see the module notes); ``None``: prepare every access.

    Raises
    ------
    SourceDataError
        The folder has no valid manifest, or a listed shard cannot be opened.
    ConfigError
        A filter value is malformed, or the filters leave no view.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        *,
        scenes: Iterable[int] | None = None,
        cameras: Iterable[str] | None = None,
        split: str | None = None,
        max_tilt_deg: float | None = None,
        scale: float | None = None,
        image_size: tuple[int, int] | None = None,
        augment: Augmentation | None = None,
        depth_filter: DepthFilter | None = None,
        seed: int | None = None,
        refine: RefineConfig | None = None,
        cache_dir: str | os.PathLike[str] | None = None,
    ) -> None:
        from graspnet_planar.shards import read_manifest

        self.root = Path(root)
        manifest = read_manifest(self.root)
        entries = list(manifest["shards"])
        available_cameras = sorted({e["camera"] for e in entries})
        if cameras is not None:
            cameras = [cameras] if isinstance(cameras, str) else list(cameras)
            unknown = sorted(set(cameras) - set(available_cameras))
            if unknown:
                raise ConfigError(f"{self.root}: no shards of camera(s) {unknown}; the folder has {available_cameras}")
            entries = [e for e in entries if e["camera"] in cameras]
        if scenes is not None:
            wanted = {_scene_id(s) for s in ([scenes] if isinstance(scenes, int) else scenes)}
            entries = [e for e in entries if e["scene"] in wanted]
        if split is not None:
            from graspnet_planar.sources.graspnet import SPLITS

            if split not in SPLITS:
                raise ConfigError(f"unknown split {split!r}; expected one of {sorted(SPLITS)}")
            entries = [e for e in entries if e["scene"] in SPLITS[split]]
        if max_tilt_deg is not None and not (math.isfinite(max_tilt_deg) and max_tilt_deg > 0):
            raise ConfigError(f"max_tilt_deg must be a positive angle in degrees, got {max_tilt_deg!r}")
        if augment is not None and not isinstance(augment, Augmentation):
            raise ConfigError(f"augment must be an Augmentation or None, got {type(augment).__name__}")
        self.scale, self.image_size = _resolve_size(scale, image_size)
        self.augment = augment
        self.depth_filter = depth_filter if depth_filter is not None else DepthFilter()
        self.seed = seed
        self.epoch = 0
        self.max_tilt_deg = max_tilt_deg
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.refine = refine
        self._readers = _Readers()
        self.views: list[ViewKey] = []
        self._entries = sorted(entries, key=lambda e: (e["scene"], e["camera"]))
        self._shard_sha = {self.root / e["file"]: str(e["sha256"]) for e in self._entries}
        for entry in self._entries:
            path = self.root / entry["file"]
            reader = self._readers.get(path)
            view_ids = reader.view_ids()
            if max_tilt_deg is not None:
                from graspnet_planar.geometry.views import camera_tilt_deg

                poses = (
                    np.stack([reader.read_view(v).camera_pose for v in view_ids]) if view_ids else np.zeros((0, 4, 4))
                )
                tilt = camera_tilt_deg(poses)
                view_ids = [v for v, t in zip(view_ids, tilt.tolist(), strict=True) if t < max_tilt_deg]
            self.views.extend(ViewKey(path, int(entry["scene"]), str(entry["camera"]), int(v)) for v in view_ids)
        self._readers.close()  # workers open their own
        if not self.views:
            raise ConfigError(
                f"{self.root}: no view passes the filters (cameras={cameras}, scenes={scenes}, split={split}, "
                f"max_tilt_deg={max_tilt_deg}); the manifest lists {len(manifest['shards'])} shard(s)"
            )
        self.manifest_config_hash = str(manifest["config_hash"])
        log.info("%s: %d views from %d shards", self.root, len(self.views), len(self._entries))

    # ---------------------------------------------------------------- bookkeeping
    @property
    def manifest_hash(self) -> str:
        """SHA-256 (hex) of what this dataset reads: the build's config hash, the selected shards'
        files and SHA-256 sums, and the view filter — stable across rebuilds of the same data (the
        manifest's creation time does not enter)."""
        doc = {
            "config_hash": self.manifest_config_hash,
            "shards": [[e["file"], e["sha256"]] for e in self._entries],
            "views": [[k.scene, k.camera, k.view] for k in self.views],
        }
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    def label_depth_range(self) -> tuple[float, float]:
        """``(min, max)`` fingertip depth ``d`` (metres) of the force-closure labels of every view
        (read from the shards, no image decoded).

        Raises
        ------
        SourceDataError
            No view has a force-closure label.
        """
        lo, hi = math.inf, -math.inf
        for key in self.views:
            grasps = self._readers.get(key.shard).read_view(key.view).grasps
            d = grasps.d[grasps.friction_coefficient > 0]
            if d.size:
                lo, hi = min(lo, float(d.min())), max(hi, float(d.max()))
        self._readers.close()
        if not hi > lo:
            raise SourceDataError(f"{self.root}: no force-closure labels with a depth range in {len(self.views)} views")
        return lo, hi

    def set_epoch(self, epoch: int) -> None:
        """Set the epoch that seeds the augmentation (with ``seed``); call before each epoch's loader."""
        self.epoch = int(epoch)

    def close(self) -> None:
        """Close the shard files this process opened (they reopen on the next access)."""
        self._readers.close()

    def __enter__(self) -> ShardDataset:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:  # pickled into spawned workers without open files
        state = self.__dict__.copy()
        state["_readers"] = _Readers()
        return state

    def __len__(self) -> int:
        return len(self.views)

    # ---------------------------------------------------------------- one view
    def _rng(self, index: int) -> np.random.Generator:
        if self.seed is None:
            return np.random.default_rng()
        return np.random.default_rng([int(self.seed), self.epoch, int(index)])

    @property
    def cache_key(self) -> str:
        """16 hex digits of the settings that shape a prepared view (the cache entry's folder)."""
        from graspnet_planar import __version__

        doc = {
            "version": VIEW_CACHE_VERSION,
            "package": __version__,  # a release may change the resize, the filter or the refinement
            "scale": self.scale,
            "image_size": self.image_size,
            "depth_filter": dataclasses.asdict(self.depth_filter),
            "labels": self._label_rule(),
        }
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]

    def cache_path(self, index: int) -> Path | None:
        """The cache entry of view ``index`` (``None`` without a ``cache_dir``)."""
        if self.cache_dir is None:
            return None
        key = self.views[index]
        return self.cache_dir / self.cache_key / self._shard_sha[key.shard][:32] / f"{key.view:06d}.npz"

    def _label_rule(self) -> dict[str, Any]:
        rule: dict[str, Any] = {"keep": "friction_coefficient > 0"}
        if self.refine is not None:
            rule["refine"] = dataclasses.asdict(self.refine)
        return rule

    def __getitem__(self, index: int) -> ViewSample:
        if not -len(self.views) <= index < len(self.views):
            raise IndexError(f"view index {index} out of range for {len(self.views)} views")
        index = index % len(self.views)
        key = self.views[index]
        prepared = self._cached(index)
        rgb, depth_raw, depth, grasps = prepared.rgb, prepared.depth_raw, prepared.depth, prepared.grasps
        extra: dict[str, Any] = {"shard": str(key.shard), "valid_size": prepared.valid_size}
        if self.augment is not None:
            params = self.augment.sample(self._rng(index))
            rgb, depth_raw, grasps = apply_augmentation(
                params, rgb, depth_raw, grasps, drop_outside=self.augment.drop_outside
            )
            depth = augment_filled_depth(params, depth, fill=self.depth_filter.fill)
            extra.update(flip=params.flip, rotation=params.angle)
        meta = ViewMeta(
            scene=key.scene,
            camera=key.camera,
            view=key.view,
            scale=prepared.scale,
            intrinsics=prepared.intrinsics,
            extra=extra,
        )
        return ViewSample(normalize_rgb(rgb.clamp(0.0, 255.0)), depth, depth_raw, grasps.contiguous(), meta)

    def _cached(self, index: int) -> _Prepared:
        path = self.cache_path(index)
        if path is None:
            return self._prepare(index)
        if path.is_file():
            try:
                return _Prepared.load(path)
            except (OSError, ValueError, KeyError, EOFError, TypeError, zipfile.BadZipFile) as exc:
                log.warning("%s: unreadable view-cache entry (%s), rebuilding it", path, exc)
        prepared = self._prepare(index)
        try:
            prepared.save(path)
        except OSError as exc:  # a full or read-only cache slows training, it does not stop it
            log.warning("%s: cannot write the view-cache entry (%s)", path, exc)
        return prepared

    def _prepare(self, index: int) -> _Prepared:
        """Steps 1-3 of the module notes: read, decode, resize, pad, filter the depth, take the labels."""
        key = self.views[index]
        view = self._readers.get(key.shard).read_view(key.view)
        where = f"{key.shard}: scene {key.scene} {key.camera} view {key.view}"
        k = view.intrinsics
        rgb8 = view.rgb()
        depth16 = view.depth()
        depth_m = depth16.astype(np.float32) / np.float32(k.depth_scale)
        if rgb8.shape[:2] != depth_m.shape:
            raise SourceDataError(f"{where}: rgb is {rgb8.shape[1]}x{rgb8.shape[0]} but depth {depth_m.shape[::-1]}")
        height, width = depth_m.shape
        if self.scale is not None:
            scale = self.scale
        else:
            fit = self.image_size
            assert fit is not None  # _resolve_size gives a scale, an image size, or both
            scale = min(fit[0] / width, fit[1] / height)
        out_h, out_w = resized_shape(height, width, scale)

        rgb = torch.from_numpy(rgb8.astype(np.float32)).permute(2, 0, 1)
        depth_raw = torch.from_numpy(depth_m)
        if (out_h, out_w) != (height, width) or scale != 1.0:
            rgb = resize_image(rgb, scale, (out_h, out_w))
            depth_raw = resize_depth(depth_raw, scale, (out_h, out_w))
        if self.image_size is not None:
            pad_w, pad_h = self.image_size[0] - out_w, self.image_size[1] - out_h
            if pad_w < 0 or pad_h < 0:
                raise ConfigError(f"{where}: the resized image {out_w}x{out_h} exceeds image_size {self.image_size}")
            if pad_w or pad_h:
                rgb = F.pad(rgb, (0, pad_w, 0, pad_h))
                depth_raw = F.pad(depth_raw, (0, pad_w, 0, pad_h))
        depth_raw = depth_raw[None].contiguous()
        try:
            depth = self.depth_filter(depth_raw, scale)
        except SourceDataError as exc:
            raise SourceDataError(f"{where}: {exc}") from exc

        planar = view.grasps[view.grasps.friction_coefficient > 0]
        if self.refine is not None:
            from graspnet_planar.pipeline import refine as refine_labels

            planar = refine_labels(planar, depth16, k, self.refine)
        g = planar.fields()
        rows = np.stack([g[c] for c in ("u", "v", "d", "w", "h", "theta", "score")], axis=1)
        grasps = torch.from_numpy(rows.astype(np.float32).reshape(-1, 7))
        grasps[:, [0, 1, 3, 4]] *= scale
        return _Prepared(rgb.contiguous(), depth_raw, depth.contiguous(), grasps, k, float(scale), (out_w, out_h))


def _scene_id(scene: object) -> int:
    if isinstance(scene, bool) or not isinstance(scene, (int, np.integer)) or int(scene) < 0:
        raise ConfigError(f"scene ids must be non-negative ints, got {scene!r}")
    return int(scene)


def _resolve_size(scale: float | None, image_size: Sequence[int] | None) -> tuple[float | None, tuple[int, int] | None]:
    if scale is not None and not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ConfigError(f"scale must be a positive number, got {scale!r}")
    size = None
    if image_size is not None:
        if len(image_size) != 2 or not all(isinstance(v, (int, np.integer)) and v > 0 for v in image_size):
            raise ConfigError(f"image_size must be (width, height) in pixels, got {image_size!r}")
        size = (int(image_size[0]), int(image_size[1]))
    if scale is None and size is None:
        scale = 1.0
    return (float(scale) if scale is not None else None), size


# ----------------------------------------------------------------------------- batching
def collate_views(samples: Sequence[ViewSample]) -> Batch:
    """Stack samples into a :class:`Batch`; samples of different sizes are padded at the right and
    bottom to the largest (RGB 0 after normalisation, ``depth`` by edge replication, ``depth_raw``
    holes), which moves no pixel coordinate."""
    if not samples:
        raise ConfigError("cannot collate an empty list of samples")
    height = max(s.rgb.shape[-2] for s in samples)
    width = max(s.rgb.shape[-1] for s in samples)

    def pad(x: torch.Tensor, mode: str) -> torch.Tensor:
        ph, pw = height - x.shape[-2], width - x.shape[-1]
        if not (ph or pw):
            return x
        if mode == "replicate":
            return F.pad(x[None], (0, pw, 0, ph), mode="replicate")[0]
        return F.pad(x, (0, pw, 0, ph))

    return Batch(
        rgb=torch.stack([pad(s.rgb, "constant") for s in samples]),
        depth=torch.stack([pad(s.depth, "replicate") for s in samples]),
        depth_raw=torch.stack([pad(s.depth_raw, "constant") for s in samples]),
        grasps=[s.grasps for s in samples],
        meta=[s.meta for s in samples],
    )


def make_loader(
    dataset: ShardDataset,
    *,
    batch_size: int = 1,
    shuffle: bool = False,
    num_workers: int = 0,
    drop_last: bool = False,
    seed: int | None = None,
    prefetch_factor: int | None = None,
) -> torch.utils.data.DataLoader:
    """A ``DataLoader`` of :class:`Batch` over a :class:`ShardDataset`.

    Parameters
    ----------
    dataset : ShardDataset
    batch_size : int
    shuffle : bool
        Reshuffle every epoch; with ``seed`` the order is reproducible.
    num_workers : int
        Worker processes (each opens its own shard readers); 0 loads in this process.
    drop_last : bool
    seed : int, optional
        Seed of the shuffling.
    prefetch_factor : int, optional
        Batches each worker loads ahead (only with workers).
    """
    if not (isinstance(batch_size, int) and batch_size > 0):
        raise ConfigError(f"batch_size must be a positive int, got {batch_size!r}")
    if not (isinstance(num_workers, int) and num_workers >= 0):
        raise ConfigError(f"num_workers must be a non-negative int, got {num_workers!r}")
    generator = None
    if seed is not None:
        generator = torch.Generator()
        generator.manual_seed(int(seed))
    kwargs: dict[str, Any] = {}
    if num_workers > 0 and prefetch_factor is not None:
        kwargs["prefetch_factor"] = int(prefetch_factor)
    return torch.utils.data.DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=shuffle,
        num_workers=num_workers,
        collate_fn=collate_views,
        drop_last=drop_last,
        generator=generator,
        persistent_workers=False,  # workers restart per epoch and so see set_epoch()
        **kwargs,
    )
