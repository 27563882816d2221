"""Segmentation losses: cross-entropy with ignore label and class weights, Dice, Lovász-softmax.

The collar edges are 0.1-0.5 % of the pixels and a few pixels wide; a plain cross-entropy
learns them slowly. Class weights rebalance the pixel counts, and the two region losses
(Dice, Lovász-softmax, Berman et al. CVPR 2018) score each class by its overlap, so a thin
class weighs as much as a large one. They combine: ``ce * CE + dice * Dice + lovasz * Lovász``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from graspsel.labels import IGNORE_INDEX


def class_weights_from_frequencies(frequencies: Sequence[float], kind: str) -> list[float]:
    """Per-class weights from pixel shares, scaled so that the pixel-weighted mean weight is 1
    (``sum_c f_c w_c = 1``): the loss keeps the scale of the unweighted one. A class that never
    occurs gets the largest weight of the others (it has no pixels to weigh anyway).

    Args:
        frequencies: the share of labelled pixels per class.
        kind: ``"inverse_sqrt_frequency"`` (1/sqrt(f)) or ``"inverse_frequency"`` (1/f).
    """
    f = np.asarray(frequencies, dtype=np.float64)
    if f.ndim != 1 or f.size == 0 or (f < 0).any() or f.sum() <= 0:
        raise ValueError(f"frequencies must be non-negative shares, got {f.tolist()}")
    f = f / f.sum()
    present = f > 0
    if kind == "inverse_sqrt_frequency":
        w = np.where(present, 1.0 / np.sqrt(np.where(present, f, 1.0)), 0.0)
    elif kind == "inverse_frequency":
        w = np.where(present, 1.0 / np.where(present, f, 1.0), 0.0)
    else:
        raise ValueError(f"class weight kind must be inverse_sqrt_frequency or "
                         f"inverse_frequency, got {kind!r}")
    w = w / float((f * w).sum())
    w[~present] = w[present].max()
    return w.tolist()


def dice_loss(logits: Tensor, target: Tensor, ignore_index: int = IGNORE_INDEX,
              smooth: float = 1.0) -> Tensor:
    """1 - soft Dice of the softmax, averaged over the classes present in ``target``.

    Args:
        logits: (N, C, H, W).
        target: (N, H, W) labels; ``ignore_index`` pixels are left out.
        ignore_index: label to skip.
        smooth: added to numerator and denominator.
    """
    num_classes = logits.shape[1]
    probs = logits.float().softmax(1)
    valid = (target != ignore_index)
    t = torch.where(valid, target, torch.zeros_like(target))
    onehot = F.one_hot(t, num_classes).permute(0, 3, 1, 2).float()
    mask = valid.unsqueeze(1).float()
    inter = (probs * onehot * mask).sum((0, 2, 3))
    denom = (probs * mask).sum((0, 2, 3)) + (onehot * mask).sum((0, 2, 3))
    dice = (2 * inter + smooth) / (denom + smooth)
    present = (onehot * mask).sum((0, 2, 3)) > 0
    if not present.any():
        return logits.sum() * 0.0
    return 1.0 - dice[present].mean()


def _lovasz_grad(fg_sorted: Tensor) -> Tensor:
    """Gradient of the Lovász extension of the Jaccard loss for errors sorted descending."""
    gts = fg_sorted.sum()
    intersection = gts - fg_sorted.cumsum(0)
    union = gts + (1.0 - fg_sorted).cumsum(0)
    jaccard = 1.0 - intersection / union
    if fg_sorted.numel() > 1:
        jaccard[1:] = jaccard[1:] - jaccard[:-1]
    return jaccard


def lovasz_softmax(logits: Tensor, target: Tensor, ignore_index: int = IGNORE_INDEX) -> Tensor:
    """The Lovász-softmax loss over the batch's pixels, averaged over classes present.

    Args:
        logits: (N, C, H, W).
        target: (N, H, W) labels; ``ignore_index`` pixels are left out.
        ignore_index: label to skip.
    """
    num_classes = logits.shape[1]
    probs = logits.float().softmax(1).permute(0, 2, 3, 1).reshape(-1, num_classes)
    t = target.reshape(-1)
    keep = t != ignore_index
    probs, t = probs[keep], t[keep]
    if t.numel() == 0:
        return logits.sum() * 0.0
    losses = []
    for c in range(num_classes):
        fg = (t == c).float()
        if fg.sum() == 0:
            continue
        errors = (fg - probs[:, c]).abs()
        errors_sorted, order = torch.sort(errors, descending=True)
        losses.append(torch.dot(errors_sorted, _lovasz_grad(fg[order])))
    return torch.stack(losses).mean()


class SegmentationLoss(nn.Module):
    """``ce * CE(weights) + dice * Dice + lovasz * Lovász``, ignore label skipped everywhere.

    Args:
        ce: weight of the cross-entropy term.
        class_weights: per-class CE weights or None.
        dice: weight of the Dice term.
        lovasz: weight of the Lovász-softmax term.
        ignore_index: the ignore label.
    """

    def __init__(self, *, ce: float = 1.0, class_weights: Sequence[float] | None = None,
                 dice: float = 0.0, lovasz: float = 0.0,
                 ignore_index: int = IGNORE_INDEX) -> None:
        super().__init__()
        if min(ce, dice, lovasz) < 0 or ce + dice + lovasz == 0:
            raise ValueError(f"loss weights must be non-negative and not all 0, got ce={ce}, "
                             f"dice={dice}, lovasz={lovasz}")
        self.ce, self.dice, self.lovasz = float(ce), float(dice), float(lovasz)
        self.ignore_index = int(ignore_index)
        weight = None if class_weights is None else torch.tensor(
            [float(w) for w in class_weights], dtype=torch.float32)
        self.register_buffer("class_weights", weight)

    def forward(self, logits: Tensor, target: Tensor) -> Tensor:
        target = target.long()
        total: Any = 0.0
        valid = target != self.ignore_index
        if self.ce:
            if valid.any():
                ce = F.cross_entropy(logits.float(), target, weight=self.class_weights,
                                     ignore_index=self.ignore_index)
            else:  # all-ignore batch: cross_entropy would give NaN
                ce = logits.sum() * 0.0
            total = total + self.ce * ce
        if self.dice:
            total = total + self.dice * dice_loss(logits, target, self.ignore_index)
        if self.lovasz:
            total = total + self.lovasz * lovasz_softmax(logits, target, self.ignore_index)
        return total

    def extra_repr(self) -> str:
        return f"ce={self.ce}, dice={self.dice}, lovasz={self.lovasz}"
