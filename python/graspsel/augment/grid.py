"""A PNG grid of original and augmented samples, so a user can see what the augmenter does."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graspsel._optional import require
from graspsel.io import atomic_write
from graspsel.overlay import colorize

# White gap between tiles, in pixels.
GAP = 2
COLUMNS = ("rgb", "rgb_a", "depth", "depth_a", "label", "label_a")


def _numpy(x, name: str, channels: bool):
    torch = require("torch")
    if isinstance(x, torch.Tensor):
        x = x.detach().float().cpu().numpy() if channels else x.detach().cpu().numpy()
    x = np.asarray(x)
    want = 4 if channels else 3
    if x.ndim == want - 1:
        x = x[None]
    if x.ndim != want:
        raise ValueError(f"{name}: expected a batch {'(N, C, H, W)' if channels else '(N, H, W)'}"
                         f" or one sample, got shape {x.shape}")
    return x


def _rgb_tile(rgb: np.ndarray) -> np.ndarray:
    """(3, H, W) in [0, 1] to BGR uint8."""
    img = (np.clip(rgb.transpose(1, 2, 0), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return np.ascontiguousarray(img[..., ::-1])


def _depth_tile(cv2, depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(C, H, W) depth to BGR uint8: one channel through a colour map over [lo, hi] with holes
    black; three channels (HHA in [0, 1]) shown as they are."""
    if depth.shape[0] == 3:
        return _rgb_tile(depth)
    d = depth[0]
    valid = d != 0
    t = np.clip((d - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    img = cv2.applyColorMap((t * 255.0 + 0.5).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~valid] = 0
    return img


def render_grid(rgb, depth, label, rgb_a, depth_a, label_a, *, max_samples: int = 8) -> np.ndarray:
    """The grid as a BGR uint8 array: one row per sample (at most ``max_samples``), columns
    original RGB, augmented RGB, depth, augmented depth, labels, augmented labels (class
    colours of ``graspsel.overlay``, 255 white), tiles separated by 2 white pixels.

    Args:
        rgb: (N, 3, H, W) in [0, 1], tensor or array (one sample without N also works).
        depth: (N, C_d, H, W) or None (the depth columns are then black).
        label: (N, H, W) labels.
        rgb_a: the augmented RGB.
        depth_a: the augmented depth or None.
        label_a: the augmented labels.
        max_samples: rows at most.
    """
    cv2 = require("cv2")
    rgb, rgb_a = _numpy(rgb, "rgb", True), _numpy(rgb_a, "rgb_a", True)
    label, label_a = _numpy(label, "label", False), _numpy(label_a, "label_a", False)
    if max_samples < 1:
        raise ValueError(f"max_samples: must be >= 1, got {max_samples}")
    n, c, h, w = rgb.shape
    if c != 3 or rgb_a.shape[1] != 3:
        raise ValueError(f"rgb: expected 3 channels, got shapes {rgb.shape} and {rgb_a.shape}")
    depths = None
    if depth is not None and depth_a is not None:
        depths = (_numpy(depth, "depth", True), _numpy(depth_a, "depth_a", True))
    for name, arr in (("rgb_a", rgb_a), ("label", label), ("label_a", label_a),
                      *((("depth", depths[0]), ("depth_a", depths[1])) if depths else ())):
        if arr.shape[0] != n or arr.shape[-2:] != (h, w):
            raise ValueError(f"{name}: expected {n} samples of {h}x{w}, got shape {arr.shape}")
    rows = min(n, max_samples)
    out = np.full((rows * h + (rows - 1) * GAP, 6 * w + 5 * GAP, 3), 255, np.uint8)
    for i in range(rows):
        tiles = [_rgb_tile(rgb[i]), _rgb_tile(rgb_a[i])]
        if depths is not None:
            valid = depths[0][i][depths[0][i] != 0]
            # One range for both so the colours compare; from the original's valid depth.
            lo, hi = (float(valid.min()), float(valid.max())) if valid.size else (0.0, 1.0)
            tiles += [_depth_tile(cv2, depths[0][i], lo, hi),
                      _depth_tile(cv2, depths[1][i], lo, hi)]
        else:
            tiles += [np.zeros((h, w, 3), np.uint8)] * 2
        tiles += [colorize(label[i].astype(np.int64)), colorize(label_a[i].astype(np.int64))]
        y = i * (h + GAP)
        for j, tile in enumerate(tiles):
            x = j * (w + GAP)
            out[y:y + h, x:x + w] = tile
    return out


def save_grid(path: str | Path, rgb, depth, label, rgb_a, depth_a, label_a, *,
              max_samples: int = 8) -> Path:
    """Writes :func:`render_grid` as a PNG, atomically.

    Args:
        path: the PNG file (its folder is created).
        rgb: (N, 3, H, W) in [0, 1].
        depth: (N, C_d, H, W) or None.
        label: (N, H, W).
        rgb_a: augmented RGB.
        depth_a: augmented depth or None.
        label_a: augmented labels.
        max_samples: rows at most.
    """
    cv2 = require("cv2")
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"path: expected a .png file, got {path}")
    img = render_grid(rgb, depth, label, rgb_a, depth_a, label_a, max_samples=max_samples)
    ok, data = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"path: OpenCV could not encode {path}")
    with atomic_write(path) as f:
        f.write(data.tobytes())
    return path
