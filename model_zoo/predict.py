"""The prediction recipe: weights + shards → a validated ``planar-v1`` submission.

The checkpoint carries the recipe, so the model is rebuilt exactly as it was trained and the
views are prepared as in training (same scale, no augmentation). Each view's grasps are mapped
from batch pixels back to the original image (``u, v, w, h`` divided by
:attr:`~model_zoo.api.ViewMeta.scale`), optionally passed through the model-free collision
filter (DGCAN-CD, :func:`model_zoo.collision_filter.collision_free`, on the view's observed depth),
cut to the best ``max_per_view``, and written with :class:`benchmark.submission.SubmissionWriter`,
which moves the folder into place only when every view is written. Rows that the benchmark would
reject (non-finite values, a centre outside the image, a fingertip depth outside the submission
limits, a jaw wider than the absurd-width limit) are dropped and counted, never written. The
finished submission is validated with :func:`benchmark.submission.validate` before returning.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from graspnet_planar.errors import ConfigError, SourceDataError, SubmissionError
from model_zoo.api import COL_SCORE
from model_zoo.checkpoint import load_checkpoint, load_state_dict_checked

if TYPE_CHECKING:
    import torch

    from graspnet_planar.camera import CameraIntrinsics
    from model_zoo.api import ViewMeta
    from model_zoo.config import ZooConfig

__all__ = ["PredictResult", "load_model", "predict_shards", "sanitize_rows", "shard_scenes", "to_original_pixels"]

log = logging.getLogger(__name__)


@dataclass
class PredictResult:
    """What a prediction run wrote."""

    path: Path
    camera: str
    scenes: list[int]
    views: int
    grasps: int
    #: Rows dropped because the benchmark would reject them, by reason.
    dropped: dict[str, int] = field(default_factory=dict)
    #: Grasps removed by the collision filter (0 when it is off).
    collisions: int = 0
    seconds: float = 0.0
    #: Model forward time only, per view.
    seconds_per_view: float = 0.0


def load_model(weights: str | os.PathLike[str], *, device: str | torch.device = "cpu") -> tuple[Any, ZooConfig]:
    """The model of a checkpoint (or a run folder: its ``model.pt``, else its newest checkpoint) and its recipe.

    Raises
    ------
    SourceDataError
        No checkpoint there, an unreadable one, or weights that do not fit the recipe's model.
    """
    from model_zoo.registry import build_model
    from model_zoo.train import FINAL_NAME, latest_checkpoint

    path = Path(weights)
    if path.is_dir():
        final = path / FINAL_NAME
        found = final if final.is_file() else latest_checkpoint(path)
        if found is None:
            raise SourceDataError(f"{path}: no {FINAL_NAME} and no checkpoints/step_*.pt in this run folder")
        path = found
    ckpt = load_checkpoint(path)
    config = ckpt.zoo_config()
    model = build_model(config)
    load_state_dict_checked(model, ckpt.model, source=str(path))
    model.to(device).eval()
    return model, config


def shard_scenes(shards: str | os.PathLike[str]) -> dict[str, list[int]]:
    """``{camera: [scene ids]}`` listed in a shard folder's manifest."""
    from graspnet_planar.shards import read_manifest

    out: dict[str, list[int]] = {}
    for entry in read_manifest(shards)["shards"]:
        out.setdefault(entry["camera"], []).append(int(entry["scene"]))
    return {camera: sorted(scenes) for camera, scenes in sorted(out.items())}


def to_original_pixels(rows: npt.NDArray[np.float64], meta: ViewMeta) -> npt.NDArray[np.float64]:
    """``(n, 7)`` grasp rows from batch pixels to the original image: ``u, v, w, h`` divided by the scale."""
    out = np.array(rows, dtype=np.float64, copy=True).reshape(-1, 7)
    out[:, [0, 1, 3, 4]] /= float(meta.scale)
    return out


def sanitize_rows(
    rows: npt.NDArray[np.float64], intrinsics: CameraIntrinsics
) -> tuple[npt.NDArray[np.float64], dict[str, int]]:
    """Drop the rows the benchmark's validation would reject; returns the kept rows and counts by reason.

    Parameters
    ----------
    rows : (n, 7) float
        ``u, v, d, w, h, θ, score`` in original pixels.
    intrinsics : CameraIntrinsics
        The view's camera (image size, fx for metric widths).
    """
    from benchmark.submission import LIMITS

    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    reasons: dict[str, npt.NDArray[np.bool_]] = {}
    finite = np.asarray(np.isfinite(rows).all(axis=1), dtype=bool)
    reasons["non-finite"] = ~finite
    safe = np.where(finite[:, None], rows, 0.0)
    u, v, d, w, h = safe[:, :5].T
    w_img, h_img = intrinsics.width, intrinsics.height
    inside = (u >= -0.5) & (u < w_img - 0.5) & (v >= -0.5) & (v < h_img - 0.5)
    reasons["centre outside the image"] = finite & ~inside
    depth_ok = (d > LIMITS.min_fingertip_depth) & (d < LIMITS.max_fingertip_depth)
    reasons["fingertip depth out of range"] = finite & inside & ~depth_ok
    size_ok = (
        (w >= 0) & (h >= 0) & (w * d / intrinsics.fx <= LIMITS.max_width) & (h * d / intrinsics.fx <= LIMITS.max_height)
    )
    reasons["absurd width or height"] = finite & inside & depth_ok & ~size_ok
    keep = finite & inside & depth_ok & size_ok
    return rows[keep], {k: int(m.sum()) for k, m in reasons.items() if m.any()}


def predict_shards(
    weights: str | os.PathLike[str],
    shards: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    camera: str | None = None,
    scenes: Sequence[int] | None = None,
    collision_filter: bool | None = None,
    root: str | os.PathLike[str] | None = None,
    device: str = "auto",
    batch_size: int | None = None,
    max_per_view: int | None = None,
    overwrite: bool = False,
    method: str | None = None,
    progress: bool = True,
) -> PredictResult:
    """Predict every view of ``shards`` (one camera) and write a validated planar-v1 submission to ``out``.

    Parameters
    ----------
    weights : path
        A checkpoint (``model.pt`` or ``checkpoints/step_*.pt``) or a run folder.
    shards : path
        Shard folder with the views to predict.
    out : path
        The submission folder (or ``.zip``).
    camera : str, optional
        Needed when the shards hold both cameras.
    scenes : sequence of int, optional
        Default: every scene of that camera in the shards.
    collision_filter : bool, optional
        DGCAN-CD's model-free collision filter; default the recipe's ``predict.collision_filter``.
    root : path, optional
        The GraspNet tree, to validate against its intrinsics and view lists (default: the
        shards' views and the camera presets).
    device, batch_size, max_per_view : optional
        Defaults ``auto`` and the recipe's ``[predict]``.
    overwrite : bool
        Replace an existing ``out``.
    method : str, optional
        ``submission.json``'s method name (default: the recipe's name).

    Raises
    ------
    ConfigError
        An ambiguous camera, scenes not in the shards.
    SubmissionError
        The written submission does not validate (``.problems`` lists every problem).
    SourceDataError
        Unreadable weights or shards.
    """
    import torch
    from tqdm import tqdm

    from benchmark.submission import ROW_CAP, Submission, SubmissionWriter, validate
    from graspnet_planar.grasps import PlanarGrasps
    from model_zoo.data import collate_views
    from model_zoo.train import make_dataset, resolve_device

    t0 = time.perf_counter()
    dev = resolve_device(device)
    model, config = load_model(weights, device=dev)
    p_cfg = config.predict
    available = shard_scenes(shards)
    if camera is None:
        if len(available) != 1:
            raise ConfigError(f"{shards} holds shards of {', '.join(available) or 'no camera'}: pass --camera")
        camera = next(iter(available))
    if camera not in available:
        raise ConfigError(f"{shards} has no {camera} shards (cameras: {', '.join(available) or 'none'})")
    scenes = sorted(set(scenes)) if scenes is not None else available[camera]
    if missing := [s for s in scenes if s not in available[camera]]:
        raise ConfigError(f"{shards}: no {camera} shard for scene(s) {missing}")
    use_filter = p_cfg.collision_filter if collision_filter is None else collision_filter
    cap = min(max_per_view or p_cfg.max_per_view or ROW_CAP, ROW_CAP)
    dataset = make_dataset(config, shards, train=False, cameras=[camera], scenes=scenes)
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_size=batch_size or p_cfg.batch_size,
        shuffle=False,
        collate_fn=collate_views,
        num_workers=config.data.num_workers,
    )
    depth_source = None
    if use_filter:
        depth_filter = dataset.depth_filter if p_cfg.collision_depth == "filtered" else None
        depth_source = _DepthSource(Path(shards), camera, depth_filter)
    views: dict[int, list[int]] = {s: [] for s in scenes}
    dropped: dict[str, int] = {}
    n_grasps = collisions = 0
    forward_s = 0.0
    meta = {"method": method or config.name, "zoo": _extra(config, weights, use_filter)}
    try:
        with (
            SubmissionWriter(out, "planar-v1", camera=camera, meta=meta, overwrite=overwrite) as writer,
            tqdm(total=len(dataset), desc=f"predict {config.name}", unit="view", disable=not progress) as bar,
            torch.no_grad(),
        ):
            for batch in loader:
                t_fwd = time.perf_counter()
                predictions = model.predict(batch.to(dev))
                forward_s += time.perf_counter() - t_fwd
                for rows, view_meta in zip(predictions, batch.meta, strict=True):
                    k = view_meta.intrinsics
                    rows = to_original_pixels(rows.detach().float().cpu().numpy(), view_meta)
                    rows, why = sanitize_rows(rows, k)
                    for reason, count in why.items():
                        dropped[reason] = dropped.get(reason, 0) + count
                    if depth_source is not None and len(rows):
                        from graspnet_planar.gripper import GripperSpec
                        from model_zoo.collision_filter import collision_free

                        free = collision_free(
                            rows, depth_source.depth_m(view_meta.scene, view_meta.view), k,
                            gripper=GripperSpec.graspnet_baseline_detector(),  # what DGCAN-CD used
                            voxel_size=p_cfg.collision_voxel_size, approach_dist=p_cfg.collision_approach_dist,
                            collision_thresh=p_cfg.collision_thresh,
                        )  # fmt: skip
                        collisions += int((~free).sum())
                        rows = rows[free]
                    order = np.argsort(-rows[:, COL_SCORE], kind="stable")[:cap]
                    rows = rows[order]
                    u, v, d, w, h, theta, score = rows.T
                    grasps = PlanarGrasps(u=u, v=v, d=d, w=w, h=h, theta=theta, score=score)
                    writer.write_view(view_meta.scene, camera, view_meta.view, grasps, intrinsics=k)
                    views[view_meta.scene].append(view_meta.view)
                    n_grasps += len(grasps)
                    bar.update()
    finally:
        if depth_source is not None:
            depth_source.close()
    n_views = sum(len(v) for v in views.values())
    if dropped:
        log.warning("dropped %s rows the benchmark would reject: %s", sum(dropped.values()), dropped)
    from graspnet_planar.sources.graspnet import GraspNetDataset

    dataset_gt = GraspNetDataset(Path(root)) if root is not None else None
    with Submission.open(out) as submission:
        problems = validate(submission, dataset=dataset_gt, scenes=scenes, camera=camera, views=views)
    if problems:
        error = SubmissionError(f"{out}: the written submission has {len(problems)} problems: {problems[0]}")
        error.problems = list(problems)  # type: ignore[attr-defined]
        raise error
    return PredictResult(
        path=Path(out), camera=camera, scenes=list(scenes), views=n_views, grasps=n_grasps, dropped=dropped,
        collisions=collisions, seconds=time.perf_counter() - t0, seconds_per_view=forward_s / max(n_views, 1),
    )  # fmt: skip


def _extra(config: ZooConfig, weights: str | os.PathLike[str], collision_filter: bool) -> dict[str, Any]:
    from model_zoo.config import recipe_hash

    return {
        "model": config.model.name,
        "recipe": config.name,
        "recipe_hash": recipe_hash(config),
        "weights": Path(weights).name,
        "collision_filter": collision_filter,
    }


class _DepthSource:
    """Original-resolution observed depth (metres) of shard views, for the collision filter: raw, or
    filled and smoothed by ``depth_filter`` (a :class:`model_zoo.transforms.DepthFilter`, at scale 1)."""

    def __init__(self, shards: Path, camera: str, depth_filter: Any = None) -> None:
        self.shards, self.camera = shards, camera
        self.depth_filter = depth_filter
        self._readers: dict[int, Any] = {}

    def depth_m(self, scene: int, view: int) -> npt.NDArray[np.float64]:
        from graspnet_planar.shards import ShardReader, shard_name

        if scene not in self._readers:
            self._readers[scene] = ShardReader(self.shards / shard_name(scene, self.camera))
        v = self._readers[scene].read_view(view)
        depth = v.depth().astype(np.float64) / float(v.intrinsics.depth_scale)
        if self.depth_filter is None:
            return depth
        import torch

        filtered = self.depth_filter(torch.from_numpy(depth.astype(np.float32)), 1.0)
        return filtered.numpy().astype(np.float64)  # type: ignore[no-any-return]

    def close(self) -> None:
        for reader in self._readers.values():
            reader.close()
        self._readers.clear()
