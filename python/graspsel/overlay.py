"""Pictures of grasps: the label mask in colour, each grasp with its approach arrow, a legend."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graspsel._core import Grasp, default_T_base_camera
from graspsel._optional import require
from graspsel.io import atomic_write
from graspsel.labels import CLASS_NAMES

# BGR colours of the SPEC classes (OpenCV order): background, outer, inner, cloth.
_PALETTE = np.array(
    [[40, 40, 40], [60, 200, 255], [60, 90, 230], [170, 150, 120]], dtype=np.uint8
)
# BGR colour of each side's grasp: green left, magenta right (apart from every class colour).
_SIDE_COLOUR = {"left": (60, 230, 60), "right": (230, 60, 230)}
# The approach arrow shows the gripper's last APPROACH_M metres before the grasp point.
APPROACH_M = 0.08
_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")


def colorize(mask: np.ndarray) -> np.ndarray:
    """(H, W) labels to a (H, W, 3) BGR picture; labels beyond the palette are white."""
    out = np.full((*mask.shape, 3), 255, np.uint8)
    known = (mask >= 0) & (mask < len(_PALETTE))
    out[known] = _PALETTE[mask[known].astype(np.intp)]
    return out


def check_overlay_path(path: str | Path, arg: str = "overlay") -> Path:
    """Refuse, before any work is done, a picture path whose suffix names no image format.

    Args:
        path: where the overlay is to go.
        arg: the argument's name, for the message.
    """
    path = Path(path)
    if path.suffix.lower() not in _SUFFIXES:
        raise ValueError(f"{arg}: {path} has suffix {path.suffix!r}; use one of "
                         f"{', '.join(_SUFFIXES)}")
    if path.is_dir():
        raise ValueError(f"{arg}: {path} is a directory")
    return path


def _approach_segment(
    g: Grasp, camera: Any, T_base_camera: Any
) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """Pixels of the approach's start (APPROACH_M before the grasp point) and of the point,
    projected through the camera; None without a pose or when the start is behind it."""
    if camera is None or g.point_base is None or g.approach is None:
        return None
    T = default_T_base_camera() if T_base_camera is None else np.asarray(T_base_camera, float)
    T_cam_base = np.linalg.inv(T)
    ends = []
    for p in (np.asarray(g.point_base) - APPROACH_M * np.asarray(g.approach),
              np.asarray(g.point_base)):
        x, y, z = T_cam_base[:3, :3] @ p + T_cam_base[:3, 3]
        if z <= 1e-6:
            return None
        ends.append((round(camera.fx * x / z + camera.cx), round(camera.fy * y / z + camera.cy)))
    return ends[0], ends[1]


def _legend(cv2: Any, img: np.ndarray, mask: np.ndarray, grasps: Sequence[Grasp],
            points: list[tuple[int, int]], scale: float, title: str | None,
            projected: bool) -> None:
    font, fs = cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale
    th = max(1, round(scale))
    line = max(12, round(18 * scale))
    rows: list[tuple[str, tuple[int, int, int] | None]] = []
    if title:
        rows.append((title, None))
    rows += [(name.replace("_", " "), tuple(int(c) for c in _PALETTE[i]))
             for i, name in enumerate(CLASS_NAMES)]
    for g in grasps:
        rows.append((f"{g.side} grasp ({g.side[0].upper()}), F={g.flatness:.3g}",
                     _SIDE_COLOUR[g.side]))
    rows.append(("arrow: approach, last 8 cm" if projected else "arrow: image direction", None))
    width = max(cv2.getTextSize(t, font, fs, th)[0][0] for t, _ in rows) + line + 12
    height = line * len(rows) + 8
    h, w = img.shape[:2]
    bw, bh = min(w, width), min(h, height)
    # The corner that hides no grasp and the fewest collar pixels.
    collar = (mask == 1) | (mask == 2)
    best = None
    for x0, y0 in ((0, 0), (w - bw, 0), (0, h - bh), (w - bw, h - bh)):
        hidden = sum(x0 - 10 <= u < x0 + bw + 10 and y0 - 10 <= v < y0 + bh + 10
                     for u, v in points)
        score = (hidden, int(collar[y0:y0 + bh, x0:x0 + bw].sum()))
        if best is None or score < best[0]:
            best = (score, x0, y0)
    assert best is not None
    _, x0, y0 = best
    # A dark box under the text, so the legend reads on any image.
    box = img[y0:y0 + bh, x0:x0 + bw]
    box[:] = (box.astype(np.uint16) // 3).astype(np.uint8)
    for k, (text, colour) in enumerate(rows):
        y = y0 + 4 + line * k
        x = x0 + 6
        if colour is not None:
            cv2.rectangle(img, (x, y + 2), (x + line - 6, y + line - 4), colour, -1)
        cv2.putText(img, text, (x + (line if colour is not None else 0), y + line - 5), font,
                    fs, (255, 255, 255), th, cv2.LINE_AA)


def draw_grasps(
    mask: np.ndarray,
    grasps: Sequence[Grasp],
    background: np.ndarray | None = None,
    *,
    camera: Any = None,
    T_base_camera: Any = None,
    title: str | None = None,
    legend: bool = True,
) -> np.ndarray:
    """The mask (or an RGB image blended with it) with the grasps drawn, BGR uint8.

    Each grasp gets a dot in its side's colour and an arrow: with a camera and 3-D poses, the
    gripper's approach over its last 8 cm projected into the image (ending at the grasp point);
    otherwise the outward image direction from the point.

    Args:
        mask: (H, W) label image.
        grasps: what ``graspsel.select`` returned.
        background: optional (H, W, 3) RGB image to blend under the labels.
        camera: the ``graspsel.Camera`` the grasps were computed with, to project approaches.
        T_base_camera: the transform they were computed with (None: the default).
        title: a first legend line, e.g. what segmented the mask.
        legend: draw the legend box in the top-left corner.
    """
    cv2 = require("cv2")
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must have shape (H, W), got {mask.shape}")
    img = colorize(mask)
    if background is not None:
        if background.shape != (*mask.shape, 3):
            raise ValueError(f"background must have shape {(*mask.shape, 3)}, got "
                             f"{background.shape}")
        bgr = np.ascontiguousarray(background[..., ::-1]).astype(np.uint8)
        img = cv2.addWeighted(bgr, 0.5, img, 0.5, 0.0)
    scale = max(mask.shape) / 500.0
    length = max(8, round(40 * scale))
    thickness = max(1, round(2 * scale))
    projected = False
    points: list[tuple[int, int]] = []
    for g in grasps:
        colour = _SIDE_COLOUR.get(g.side, (255, 255, 255))
        u, v = g.pixel
        seg = _approach_segment(g, camera, T_base_camera)
        if seg is not None:
            projected = True
            start, end = seg
            points += [start, end]
            cv2.arrowedLine(img, start, end, colour, thickness, cv2.LINE_AA, tipLength=0.25)
        else:
            du, dv = g.direction
            tip = (round(u + du * length), round(v + dv * length))
            points.append(tip)
            cv2.arrowedLine(img, (u, v), tip, colour, thickness, cv2.LINE_AA, tipLength=0.3)
        points.append((u, v))
        cv2.circle(img, (u, v), max(3, round(5 * scale)), colour, -1, cv2.LINE_AA)
        cv2.circle(img, (u, v), max(3, round(5 * scale)), (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, g.side[0].upper(), (u + 8, v - 8), cv2.FONT_HERSHEY_SIMPLEX,
                    0.6 * scale, colour, thickness, cv2.LINE_AA)
    if legend:
        _legend(cv2, img, mask, grasps, points, max(scale, 0.6), title, projected)
    return img


def write_overlay(path: str | Path, mask: np.ndarray, grasps: Sequence[Grasp],
                  background: np.ndarray | None = None, **options: Any) -> Path:
    """Draws the grasps (see :func:`draw_grasps`, whose keywords ``options`` takes) and
    writes the picture atomically, its format from the suffix (e.g. .png)."""
    cv2 = require("cv2")
    path = check_overlay_path(path)
    ok, data = cv2.imencode(path.suffix.lower(), draw_grasps(mask, grasps, background,
                                                             **options))
    if not ok:
        raise ValueError(f"overlay: OpenCV could not encode {path}")
    with atomic_write(path) as f:
        f.write(data.tobytes())
    return path
