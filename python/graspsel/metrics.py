"""Segmentation metrics from one confusion matrix: per-class IoU, mIoU and pixel accuracy.

Training, ``graspsel eval`` and the demo all score through :class:`ConfusionMatrix`, so the
numbers they report are computed the same way. Rows are the true class, columns the prediction;
pixels whose target is the ignore label are skipped. A class with no pixel in the targets nor
in the predictions has no IoU (NaN, ``None`` in JSON) and is left out of the mean.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graspsel.labels import IGNORE_INDEX


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch") and hasattr(x, "detach")


class ConfusionMatrix:
    """A ``(num_classes, num_classes)`` count of (target, prediction) pixel pairs.

    Args:
        num_classes: number of classes.
        ignore_index: target value to skip.
    """

    def __init__(self, num_classes: int, ignore_index: int = IGNORE_INDEX) -> None:
        if isinstance(num_classes, bool) or not isinstance(num_classes, int) or num_classes < 1:
            raise ValueError(f"num_classes must be a positive int, got {num_classes!r}")
        self.num_classes = num_classes
        self.ignore_index = int(ignore_index)
        self.matrix = np.zeros((num_classes, num_classes), dtype=np.int64)

    def reset(self) -> None:
        self.matrix[...] = 0

    def update(self, pred: Any, target: Any) -> ConfusionMatrix:
        """Count one batch of predictions (class indices, not logits) against targets.

        Args:
            pred: integer class indices, numpy array or torch tensor, any shape.
            target: integer labels of the same shape; ``ignore_index`` pixels are skipped.
        """
        n = self.num_classes
        if tuple(pred.shape) != tuple(target.shape):
            raise ValueError(f"pred has shape {tuple(pred.shape)} but target "
                             f"{tuple(target.shape)}")
        if _is_torch(pred) or _is_torch(target):
            import torch

            p = torch.as_tensor(pred).reshape(-1).long()
            t = torch.as_tensor(target).to(p.device).reshape(-1).long()
            keep = t != self.ignore_index
            p, t = p[keep], t[keep]
            if p.numel():
                self._check_range(int(p.min()), int(p.max()), int(t.min()), int(t.max()))
                counts = torch.bincount(t * n + p, minlength=n * n).cpu().numpy()
            else:
                counts = np.zeros(n * n, dtype=np.int64)
        else:
            p = np.asarray(pred).reshape(-1).astype(np.int64)
            t = np.asarray(target).reshape(-1).astype(np.int64)
            keep = t != self.ignore_index
            p, t = p[keep], t[keep]
            if p.size:
                self._check_range(int(p.min()), int(p.max()), int(t.min()), int(t.max()))
            counts = np.bincount(t * n + p, minlength=n * n)
        self.matrix += counts.reshape(n, n).astype(np.int64)
        return self

    def _check_range(self, pmin: int, pmax: int, tmin: int, tmax: int) -> None:
        if pmin < 0 or pmax >= self.num_classes:
            raise ValueError(f"pred holds class {pmin if pmin < 0 else pmax}; classes are "
                             f"0..{self.num_classes - 1}")
        if tmin < 0 or tmax >= self.num_classes:
            raise ValueError(f"target holds label {tmin if tmin < 0 else tmax}; labels are "
                             f"0..{self.num_classes - 1} and {self.ignore_index} (ignored)")

    def __iadd__(self, other: ConfusionMatrix) -> ConfusionMatrix:
        if other.num_classes != self.num_classes:
            raise ValueError("confusion matrices of different class counts")
        self.matrix += other.matrix
        return self

    def all_reduce(self) -> ConfusionMatrix:
        """Sum the matrix over all processes when torch.distributed is initialised."""
        import torch
        import torch.distributed as dist

        if dist.is_available() and dist.is_initialized():
            device = "cuda" if dist.get_backend() == "nccl" else "cpu"
            t = torch.from_numpy(self.matrix.copy()).to(device)
            dist.all_reduce(t)
            self.matrix = t.cpu().numpy().astype(np.int64)
        return self

    def iou(self) -> np.ndarray:
        """Per-class intersection over union; NaN for a class absent from targets and
        predictions."""
        m = self.matrix.astype(np.float64)
        tp = np.diag(m)
        union = m.sum(0) + m.sum(1) - tp
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(union > 0, tp / np.maximum(union, 1), np.nan)

    def miou(self) -> float:
        """Mean IoU over the classes that have one (NaN if none does)."""
        iou = self.iou()
        return float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan")

    def pixel_accuracy(self) -> float:
        """Share of counted pixels predicted right (NaN before any update)."""
        total = self.matrix.sum()
        return float(np.trace(self.matrix) / total) if total else float("nan")

    def class_accuracy(self) -> np.ndarray:
        """Per-class recall (NaN for a class with no target pixel)."""
        m = self.matrix.astype(np.float64)
        rows = m.sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(rows > 0, np.diag(m) / np.maximum(rows, 1), np.nan)

    def to_dict(self, class_names: Sequence[str] | None = None) -> dict[str, Any]:
        """``{"miou", "pixel_accuracy", "iou": {name: value}}`` with None for NaN (JSON-safe).

        Args:
            class_names: one name per class; default "0", "1", ...
        """
        names = _names(class_names, self.num_classes)

        def num(x: float) -> float | None:
            return None if not np.isfinite(x) else float(x)

        return {
            "miou": num(self.miou()),
            "pixel_accuracy": num(self.pixel_accuracy()),
            "iou": {name: num(v) for name, v in zip(names, self.iou())},
        }

    def save_png(self, path: str | Path, class_names: Sequence[str] | None = None) -> Path:
        """Draw the row-normalised matrix (each cell: share of the true class, and count).

        Args:
            path: the PNG to write (atomically).
            class_names: labels for the axes.
        """
        from graspsel._optional import require
        from graspsel.io import atomic_write

        cv2 = require("cv2")
        names = _names(class_names, self.num_classes)
        n = self.num_classes
        cell = 90 if n <= 10 else max(24, 900 // n)
        margin = 130
        img = np.full((margin + n * cell + 20, margin + n * cell + 20, 3), 255, np.uint8)
        rows = self.matrix.sum(1, keepdims=True)
        share = np.where(rows > 0, self.matrix / np.maximum(rows, 1), 0.0)
        font = cv2.FONT_HERSHEY_SIMPLEX
        small = n > 10
        for i in range(n):
            for j in range(n):
                y0, x0 = margin + i * cell, margin + j * cell
                level = int(255 * (1 - share[i, j]))
                cv2.rectangle(img, (x0, y0), (x0 + cell - 1, y0 + cell - 1),
                              (255, level, level), -1)
                if not small:
                    colour = (255, 255, 255) if share[i, j] > 0.5 else (0, 0, 0)
                    cv2.putText(img, f"{100 * share[i, j]:.1f}%", (x0 + 6, y0 + cell // 2),
                                font, 0.45, colour, 1, cv2.LINE_AA)
                    cv2.putText(img, str(int(self.matrix[i, j])), (x0 + 6, y0 + cell // 2 + 18),
                                font, 0.35, colour, 1, cv2.LINE_AA)
            if not small:
                cv2.putText(img, names[i][:14], (4, margin + i * cell + cell // 2), font, 0.45,
                            (0, 0, 0), 1, cv2.LINE_AA)
                cv2.putText(img, names[i][:12], (margin + i * cell + 4, margin - 10), font, 0.4,
                            (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, "true \\ predicted", (4, 24), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        ok, buf = cv2.imencode(".png", img[..., ::-1])
        if not ok:
            raise RuntimeError("PNG encoding failed")
        with atomic_write(path) as f:
            f.write(buf.tobytes())
        return Path(path)


def _names(class_names: Sequence[str] | None, n: int) -> list[str]:
    if class_names is None:
        return [str(i) for i in range(n)]
    names = [str(c) for c in class_names]
    if len(names) != n:
        raise ValueError(f"class_names has {len(names)} names for {n} classes")
    return names


def miou_of(pred: Any, target: Any, num_classes: int, ignore_index: int = IGNORE_INDEX) -> float:
    """The mIoU of one prediction against one target (see :class:`ConfusionMatrix`).

    Args:
        pred: class indices.
        target: labels of the same shape.
        num_classes: number of classes.
        ignore_index: target value to skip.
    """
    return ConfusionMatrix(num_classes, ignore_index).update(pred, target).miou()


class GraspTally:
    """How well predicted masks serve grasp selection, frame by frame.

    Segmentation scores alone do not say whether a robot gets its grasps: a mask can score a
    good mIoU and still give ``select`` one side only, or put a grasp on the inner edge next
    to the outer one. Per frame this runs ``graspsel.select`` (default settings) on the
    predicted mask and on the labels, and counts:

    - ``two_grasps``: frames where the predicted mask gives both grasps;
    - ``two_grasps_on_labels``: the same on the exact labels (what the frames allow);
    - ``near_true_outer_edge``: selected grasp pixels with a labelled outer-edge pixel within
      ``radius`` pixels (Chebyshev distance), out of ``grasps``.
    """

    def __init__(self, *, outer_class: int = 1, radius: int = 3) -> None:
        if radius < 0:
            raise ValueError(f"radius must be non-negative, got {radius}")
        self.outer_class = int(outer_class)
        self.radius = int(radius)
        self.frames = self.two_grasps = self.two_grasps_on_labels = 0
        self.grasps = self.near_true_outer_edge = 0

    def update(self, pred: Any, label: Any, depth: Any, camera: Any, *,
               T_base_camera: Any = None, depth_scale: float | None = None) -> GraspTally:
        """Count one frame.

        Args:
            pred: (H, W) predicted class indices.
            label: (H, W) labels of the frame (255 = ignore).
            depth: (H, W) depth as ``graspsel.select`` takes it (float metres, or integer
                sensor units with ``depth_scale``).
            camera: the frame's ``graspsel.Camera``.
            T_base_camera: optional 4x4 camera pose.
            depth_scale: metres per depth unit of integer depth.
        """
        from graspsel import select

        pred = np.ascontiguousarray(np.asarray(pred), dtype=np.uint8)
        label = np.ascontiguousarray(np.asarray(label), dtype=np.uint8)
        if pred.shape != label.shape:
            raise ValueError(f"pred has shape {pred.shape}, label {label.shape}; they must match")
        kw: dict[str, Any] = {"camera": camera}
        if T_base_camera is not None:
            kw["T_base_camera"] = np.asarray(T_base_camera, dtype=np.float64)
        if depth_scale is not None:
            kw["depth_scale"] = depth_scale
        grasps = select(pred, depth, **kw)
        self.frames += 1
        self.two_grasps += len(grasps) == 2
        self.two_grasps_on_labels += len(select(label, depth, **kw)) == 2
        r, (h, w) = self.radius, label.shape
        for g in grasps:
            u, v = g.pixel
            window = label[max(v - r, 0):min(v + r + 1, h), max(u - r, 0):min(u + r + 1, w)]
            self.grasps += 1
            self.near_true_outer_edge += bool((window == self.outer_class).any())
        return self

    def to_dict(self) -> dict[str, Any]:
        """Counts and shares (None where nothing was counted), JSON-ready."""

        def share(k: int, n: int) -> float | None:
            return k / n if n else None

        return {
            "frames": self.frames,
            "two_grasps": self.two_grasps,
            "two_grasps_rate": share(self.two_grasps, self.frames),
            "two_grasps_on_labels": self.two_grasps_on_labels,
            "grasps": self.grasps,
            "near_true_outer_edge": self.near_true_outer_edge,
            "near_true_outer_edge_rate": share(self.near_true_outer_edge, self.grasps),
            "radius_px": self.radius,
        }
