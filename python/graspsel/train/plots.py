"""Pictures a training run writes: the metric curves and a grid of training samples (OpenCV
only, no plotting library)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graspsel._optional import require
from graspsel.io import atomic_write

# BGR colours of the curves, in order
_COLOURS = [(200, 80, 30), (30, 30, 200), (40, 160, 40), (0, 140, 255), (160, 40, 160),
            (120, 120, 0), (0, 0, 0), (90, 90, 200)]


def _write_png(path: str | Path, bgr: np.ndarray) -> Path:
    cv2 = require("cv2")
    ok, buf = cv2.imencode(".png", bgr)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    with atomic_write(path) as f:
        f.write(buf.tobytes())
    return Path(path)


def _panel(cv2: Any, title: str, series: Mapping[str, Sequence[float | None]],
           epochs: Sequence[float], size: tuple[int, int], fixed: tuple | None) -> np.ndarray:
    h, w = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 60, 150, 30, 40
    values = [v for s in series.values() for v in s if v is not None and np.isfinite(v)]
    if fixed is not None:
        lo, hi = fixed
    elif values:
        lo, hi = min(values), max(values)
        if hi - lo < 1e-9:
            lo, hi = lo - 0.5, hi + 0.5
    else:
        lo, hi = 0.0, 1.0
    e_lo, e_hi = (min(epochs), max(epochs)) if epochs else (0, 1)
    if e_hi == e_lo:
        e_hi = e_lo + 1

    def xy(e: float, v: float) -> tuple[int, int]:
        x = left + (e - e_lo) / (e_hi - e_lo) * (w - left - right)
        y = h - bottom - (v - lo) / (hi - lo) * (h - top - bottom)
        return round(x), round(y)

    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    for k in range(5):
        v = lo + (hi - lo) * k / 4
        _, y = xy(e_lo, v)
        cv2.putText(img, f"{v:.3g}", (4, y + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.line(img, (left, y), (w - right, y), (225, 225, 225), 1)
    cv2.putText(img, title, (left, 20), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"epoch {e_lo:g}..{e_hi:g}", (left, h - 12), font, 0.4, (0, 0, 0), 1,
                cv2.LINE_AA)
    for k, (name, s) in enumerate(series.items()):
        colour = _COLOURS[k % len(_COLOURS)]
        pts = [xy(e, v) for e, v in zip(epochs, s) if v is not None and np.isfinite(v)]
        for a, b in zip(pts, pts[1:]):
            cv2.line(img, a, b, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 3, colour, -1, cv2.LINE_AA)
        cv2.putText(img, name[:18], (w - right + 8, top + 16 + 18 * k), font, 0.42, colour, 1,
                    cv2.LINE_AA)
    return img


def plot_curves(path: str | Path, history: Sequence[Mapping[str, Any]]) -> Path:
    """Training loss (left) and validation mIoU, pixel accuracy and per-class IoU (right)
    against the epoch.

    Args:
        path: the PNG to write.
        history: the rows of metrics.csv (dicts with "epoch", "train_loss", "val_miou",
            "val_pixel_accuracy" and "iou_<class>" keys).
    """
    cv2 = require("cv2")
    epochs = [float(r["epoch"]) for r in history]
    loss = {"train loss": [r.get("train_loss") for r in history]}
    val: dict[str, list] = {"mIoU": [r.get("val_miou") for r in history],
                            "PA": [r.get("val_pixel_accuracy") for r in history]}
    keys = [k for k in (history[0] if history else {}) if k.startswith("iou_")]
    for k in keys:
        val[k[4:]] = [r.get(k) for r in history]
    left = _panel(cv2, "training loss", loss, epochs, (360, 520), None)
    right = _panel(cv2, "validation", val, epochs, (360, 520), (0.0, 1.0))
    return _write_png(path, np.concatenate([left, right], axis=1))


def _label_colours(label: np.ndarray) -> np.ndarray:
    palette = np.array([[40, 40, 40], [0, 0, 230], [0, 200, 255], [60, 180, 60],
                        [200, 120, 0], [200, 0, 200], [120, 120, 255], [0, 120, 120]], np.uint8)
    out = palette[np.asarray(label, np.int64) % len(palette)]
    out[np.asarray(label) == 255] = 255
    return out


def _depth_tile(depth: np.ndarray) -> np.ndarray:
    cv2 = require("cv2")
    d = depth[..., 0] if depth.ndim == 3 else depth
    valid = d > 0
    lo, hi = (d[valid].min(), d[valid].max()) if valid.any() else (0.0, 1.0)
    scaled = np.clip((d - lo) / max(hi - lo, 1e-6) * 255, 0, 255).astype(np.uint8)
    tile = cv2.applyColorMap(scaled, cv2.COLORMAP_VIRIDIS)
    tile[~valid] = 0
    return tile


def save_sample_grid(path: str | Path, samples: Sequence[Mapping[str, Any]],
                     max_samples: int = 6) -> Path:
    """One row per numpy-level sample: RGB, depth (holes black), labels (255 white).

    Args:
        path: the PNG to write.
        samples: numpy-level samples, e.g. the original and the augmented frame in turn.
        max_samples: rows at most.
    """
    cv2 = require("cv2")
    rows = []
    width = None
    for s in samples[:max_samples]:
        rgb = np.asarray(s["rgb"])[..., ::-1]
        tiles = [rgb, _depth_tile(np.asarray(s["depth"])), _label_colours(s["label"])]
        row = np.concatenate([np.ascontiguousarray(t) for t in tiles], axis=1)
        if width is None:
            width = row.shape[1]
        if row.shape[1] != width:
            row = cv2.resize(row, (width, max(1, round(row.shape[0] * width / row.shape[1]))),
                             interpolation=cv2.INTER_NEAREST)
        rows.append(row)
    if not rows:
        raise ValueError("samples is empty")
    return _write_png(path, np.concatenate(rows, axis=0))
