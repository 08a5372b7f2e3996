"""Drawing planar grasps on images (the DGCAN paper's Fig. 5 style)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from graspnet_planar.grasps import PlanarGrasps

__all__ = ["draw_planar_grasps", "score_colors"]


def score_colors(score: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """Blue (score 0) → cyan → yellow → red (score 1), as (n, 3) uint8; scores are clipped to [0, 1]."""
    s = np.clip(np.asarray(score, dtype=np.float64), 0.0, 1.0)
    stops = np.array([[0, 0, 255], [0, 255, 255], [255, 255, 0], [255, 0, 0]], dtype=np.float64)
    pos = s * (len(stops) - 1)
    lo = np.minimum(pos.astype(int), len(stops) - 2)
    frac = (pos - lo)[:, None]
    return np.round(stops[lo] * (1 - frac) + stops[lo + 1] * frac).astype(np.uint8)


def draw_planar_grasps(
    rgb: npt.NDArray[np.uint8],
    grasps: PlanarGrasps,
    *,
    max_grasps: int | None = 200,
    jaw_width: int = 3,
) -> npt.NDArray[np.uint8]:
    """RGB image with each grasp's rectangle: jaws (the short sides) thick, coloured by score.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    grasps : PlanarGrasps
    max_grasps : int, optional
        Draw only the best-scoring ones (all if None); the best are drawn last, on top.

    Returns
    -------
    (H, W, 3) uint8
    """
    from PIL import Image, ImageDraw

    img = Image.fromarray(np.ascontiguousarray(rgb[:, :, :3]))
    draw = ImageDraw.Draw(img)
    order = np.argsort(grasps.score, kind="stable")
    if max_grasps is not None:
        order = order[len(order) - max_grasps :] if len(order) > max_grasps else order
    corners = grasps.corners()
    colors = score_colors(grasps.score)
    for i in order:
        c = [tuple(map(float, p)) for p in corners[i]]
        color = tuple(int(v) for v in colors[i])
        # sides 0-1 and 2-3 run along the closing axis; 1-2 and 3-0 are the jaws
        draw.line([c[0], c[1]], fill=color, width=1)
        draw.line([c[2], c[3]], fill=color, width=1)
        draw.line([c[1], c[2]], fill=color, width=jaw_width)
        draw.line([c[3], c[0]], fill=color, width=jaw_width)
    return np.asarray(img)
