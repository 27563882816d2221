"""A tiny folder dataset written with OpenCV for the training tests (no scene simulation)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from graspsel.labels import BACKGROUND, CLOTH, INNER_EDGE, OUTER_EDGE


def tiny_frame(seed: int, size: tuple[int, int] = (32, 48)) -> dict[str, np.ndarray]:
    """A frame with a cloth block, a collar (inner band, outer rim), textured RGB whose colour
    depends on the class, depth in millimetres with holes, and its labels."""
    rng = np.random.default_rng(seed)
    h, w = size
    label = np.full((h, w), BACKGROUND, np.uint8)
    top, left = int(rng.integers(4, h // 3)), int(rng.integers(4, w // 3))
    bottom, right = int(rng.integers(2 * h // 3, h - 3)), int(rng.integers(2 * w // 3, w - 3))
    label[top:bottom, left:right] = CLOTH
    label[top:top + 4, left:right] = INNER_EDGE
    label[top:top + 1, left:right] = OUTER_EDGE
    palette = np.array([[40, 60, 200], [250, 40, 40], [240, 220, 40], [30, 200, 80]], np.int32)
    rgb = palette[label] + rng.integers(-20, 21, size=(h, w, 3))
    rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    depth = np.full((h, w), 1500, np.uint16)
    depth[label != BACKGROUND] = 900 + rng.integers(0, 30, size=int((label != BACKGROUND).sum()))
    holes = rng.random((h, w)) < 0.05
    depth[holes] = 0
    return {"rgb": rgb, "depth": depth, "label": label}


def write_tiny_dataset(root: str | Path, n_train: int = 4, n_test: int = 2,
                       size: tuple[int, int] = (32, 48), seed: int = 0) -> Path:
    """Write ``n_train + n_test`` frames in the folder layout; returns ``root``."""
    import cv2

    root = Path(root)
    for sub in ("rgb", "depth", "label", "meta"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    names = [f"{i:04d}" for i in range(n_train + n_test)]
    for i, name in enumerate(names):
        f = tiny_frame(seed * 1000 + i, size)
        cv2.imwrite(str(root / "rgb" / f"{name}.png"), f["rgb"][..., ::-1])
        cv2.imwrite(str(root / "depth" / f"{name}.png"), f["depth"])
        cv2.imwrite(str(root / "label" / f"{name}.png"), f["label"])
        h, w = size
        meta = {"camera": {"fx": 40.0, "fy": 40.0, "cx": w / 2, "cy": h / 2, "width": w,
                           "height": h}, "depth_scale": 0.001}
        (root / "meta" / f"{name}.json").write_text(json.dumps(meta))
    (root / "train.txt").write_text("".join(f"{n}\n" for n in names[:n_train]))
    (root / "test.txt").write_text("".join(f"{n}\n" for n in names[n_train:]))
    return root
