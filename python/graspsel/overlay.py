"""Pictures of grasps: the label mask in colour with each grasp point and direction drawn."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from graspsel._core import Grasp
from graspsel._optional import require

# BGR colours of the SPEC classes (OpenCV order): background, outer, inner, cloth.
_PALETTE = np.array(
    [[40, 40, 40], [60, 200, 255], [60, 90, 230], [170, 150, 120]], dtype=np.uint8
)


def colorize(mask: np.ndarray) -> np.ndarray:
    """(H, W) labels to a (H, W, 3) BGR picture; labels beyond the palette are white."""
    out = np.full((*mask.shape, 3), 255, np.uint8)
    known = (mask >= 0) & (mask < len(_PALETTE))
    out[known] = _PALETTE[mask[known].astype(np.intp)]
    return out


def draw_grasps(
    mask: np.ndarray, grasps: Sequence[Grasp], background: np.ndarray | None = None
) -> np.ndarray:
    """The mask (or an RGB image blended with it) with the grasps drawn, BGR uint8.

    Args:
        mask: (H, W) label image.
        grasps: what ``graspsel.select`` returned.
        background: optional (H, W, 3) RGB image to blend under the labels.
    """
    cv2 = require("cv2")
    img = colorize(mask)
    if background is not None:
        bgr = np.ascontiguousarray(background[..., ::-1])
        img = cv2.addWeighted(bgr, 0.5, img, 0.5, 0.0)
    scale = max(mask.shape) / 500.0
    length = round(40 * scale)
    thickness = max(1, round(2 * scale))
    for g in grasps:
        u, v = g.pixel
        du, dv = g.direction
        tip = (round(u + du * length), round(v + dv * length))
        cv2.arrowedLine(img, (u, v), tip, (0, 255, 0), thickness, tipLength=0.3)
        cv2.circle(img, (u, v), max(3, round(6 * scale)), (0, 0, 255), -1)
        cv2.putText(
            img, g.side[0].upper(), (u + 8, v - 8), cv2.FONT_HERSHEY_SIMPLEX,
            0.6 * scale, (255, 255, 255), thickness,
        )
    return img


def write_overlay(path: str | Path, mask: np.ndarray, grasps: Sequence[Grasp],
                  background: np.ndarray | None = None) -> Path:
    """Draws the grasps and writes the picture (format from the suffix, e.g. .png)."""
    cv2 = require("cv2")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), draw_grasps(mask, grasps, background)):
        raise ValueError(f"overlay: OpenCV could not write {path} (unknown image suffix?)")
    return path
