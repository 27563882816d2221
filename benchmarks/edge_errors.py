"""Where a model's outer-edge IoU is lost, on a dataset split: the plain IoU of one class,
its precision, recall and F1 within a tolerance of t pixels (a predicted pixel of the class
within t px of a true one counts as right, and a true one within t px of a predicted one as
found: the boundary F-measure of contour benchmarks, applied to a thin band), and what the
class's true pixels are predicted as (and its predicted pixels truly are); and where the
predicted pixels further than 3 px from any true one (invented ones) lie, by the model's
probability of the class and by the size of their connected piece.

    OMP_NUM_THREADS=1 python benchmarks/edge_errors.py --data out/data/synth480v2 --split test

Prints JSON. A band a few pixels wide loses much of its IoU to one-pixel shifts of its
borders, which a grasp does not feel; the figures within 1-3 px separate that from missed or
invented pieces of the edge (docs/model-card.md).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TOLERANCES = (1, 2, 3)
# Where the "invented" predicted pixels (further than the largest tolerance from any true one)
# lie: by the class probability at the pixel and by the area of its connected component.
PROB_EDGES = (0.0, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
AREA_EDGES = (0, 20, 50, 100, 200, 400)


class EdgeErrors:
    """Counts over frames of one class's agreement, plain and within each tolerance."""

    def __init__(self, cls: int, num_classes: int, tolerances: Sequence[int] = TOLERANCES):
        self.cls, self.num_classes, self.tolerances = cls, num_classes, tuple(tolerances)
        self.inter = self.union = 0
        self.as_what = np.zeros(num_classes, np.int64)
        self.truly = np.zeros(num_classes, np.int64)
        self.near = {t: np.zeros(4, np.int64) for t in self.tolerances}
        # [predicted, invented] pixel counts per probability bin / component-area bin.
        self.by_prob = np.zeros((len(PROB_EDGES) - 1, 2), np.int64)
        self.by_area = np.zeros((len(AREA_EDGES), 2), np.int64)

    def update(self, pred: np.ndarray, label: np.ndarray,
               prob: np.ndarray | None = None) -> None:
        """One frame: ``pred`` and ``label`` (H, W) class maps (labels >= num_classes, such
        as 255, are ignored pixels: they count for neither), and optionally ``prob`` (H, W),
        the model's probability of the class, for the invented pixels' breakdown."""
        import cv2

        valid = label < self.num_classes
        t, p = (label == self.cls) & valid, (pred == self.cls) & valid
        self.inter += int((t & p).sum())
        self.union += int((t | p).sum())
        self.as_what += np.bincount(pred[t], minlength=self.num_classes)[:self.num_classes]
        self.truly += np.bincount(label[p], minlength=self.num_classes)[:self.num_classes]
        # Distance of every pixel to the nearest true / predicted pixel of the class (exact
        # Euclidean; an empty mask is infinitely far away).
        far = float("inf")
        dt = (cv2.distanceTransform((~t).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
              if t.any() else np.full(t.shape, far))
        dp = (cv2.distanceTransform((~p).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
              if p.any() else np.full(p.shape, far))
        for k in self.tolerances:
            self.near[k] += [int((p & (dt <= k)).sum()), int(p.sum()),
                             int((t & (dp <= k)).sum()), int(t.sum())]
        invented = (dt > max(self.tolerances))[p]
        _, comp, stats, _ = cv2.connectedComponentsWithStats(p.astype(np.uint8), connectivity=8)
        area = stats[:, cv2.CC_STAT_AREA][comp[p]]
        self._tally(self.by_area, np.searchsorted(AREA_EDGES, area, side="right") - 1, invented)
        if prob is not None:
            # Bins [a, b), the last one closed: a probability of exactly 1 is in it.
            b = np.clip(np.searchsorted(PROB_EDGES, prob[p], side="right") - 1, 0,
                        len(PROB_EDGES) - 2)
            self._tally(self.by_prob, b, invented)

    @staticmethod
    def _tally(table: np.ndarray, bins: np.ndarray, invented: np.ndarray) -> None:
        n = table.shape[0]
        table[:, 0] += np.bincount(bins, minlength=n)[:n]
        table[:, 1] += np.bincount(bins[invented], minlength=n)[:n]

    def result(self, names: Sequence[str] | None = None) -> dict:
        names = list(names) if names else [str(i) for i in range(self.num_classes)]

        def share(v: np.ndarray) -> dict:
            return {n: float(x) / max(int(v.sum()), 1) for n, x in zip(names, v)}

        out = {"iou": self.inter / self.union if self.union else None,
               "true_predicted_as": share(self.as_what), "predicted_truly": share(self.truly)}
        for k, (tp_p, n_p, tp_t, n_t) in self.near.items():
            prec = tp_p / n_p if n_p else None
            rec = tp_t / n_t if n_t else None
            f1 = (2 * prec * rec / (prec + rec) if prec is not None and rec is not None
                  and prec + rec > 0 else None)
            out[f"within_{k}px"] = {"precision": prec, "recall": rec, "f1": f1}
        far = max(self.tolerances)

        def rows(table: np.ndarray, edges: Sequence[float], last: str) -> list[dict]:
            lows = list(edges) if len(edges) == len(table) else list(edges[:-1])
            highs = [*lows[1:], last]
            return [{"from": lo, "to": hi, "predicted": int(a), "invented": int(b)}
                    for lo, hi, (a, b) in zip(lows, highs, table)]

        out[f"invented_beyond_{far}px"] = {
            "pixels": int(self.by_area[:, 1].sum()), "of_predicted": int(self.by_area[:, 0].sum()),
            "by_component_area": rows(self.by_area, AREA_EDGES, "inf"),
            "by_probability": rows(self.by_prob, PROB_EDGES, "1.0 (closed)")
            if self.by_prob.any() else None}
        return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="a dataset folder")
    ap.add_argument("--split", default="test")
    ap.add_argument("--checkpoint", type=Path, help="default: the shipped model")
    ap.add_argument("--class-index", type=int, default=1, help="default 1, the outer edge")
    ap.add_argument("--max-frames", type=int)
    ap.add_argument("--flip", action="store_true", help="Segmenter(flip=True)")
    args = ap.parse_args(argv)

    import torch

    from graspsel.data.folder import read_frame, read_split
    from graspsel.labels import CLASS_NAMES
    from graspsel.segmenter import Segmenter

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    seg = (Segmenter.from_checkpoint(args.checkpoint, device="cpu", flip=args.flip)
           if args.checkpoint else Segmenter.default(device="cpu", flip=args.flip))
    names = read_split(args.data, args.split)[:args.max_frames]
    errors = EdgeErrors(args.class_index, seg.num_classes)
    for name in names:
        s, _ = read_frame(args.data, name)
        mask, probs = seg.predict(s["rgb"], s["depth"], return_probs=True)
        errors.update(mask, s["label"], probs[args.class_index])
    out = {"benchmark": "edge_errors", "data": str(args.data), "split": args.split,
           "frames": len(names), "checkpoint": str(args.checkpoint or "shipped"),
           "flip": args.flip, "class": CLASS_NAMES[args.class_index]
           if args.class_index < len(CLASS_NAMES) else args.class_index,
           **errors.result(CLASS_NAMES[:seg.num_classes]
                           if seg.num_classes <= len(CLASS_NAMES) else None)}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
