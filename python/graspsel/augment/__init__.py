"""Adversarial data augmentation (docs/method.md §5): differentiable colour and geometric ops, the
augmenter networks, the alternating model / augmenter steps, and a PNG grid of samples."""

from graspsel.augment import functional
from graspsel.augment.adversarial import (
    BOTH,
    COLOR,
    GEOMETRIC,
    PATH_NAMES,
    AdversarialAugmenter,
    AugmentParams,
    EMATeacher,
    frozen,
)
from graspsel.augment.grid import render_grid, save_grid
from graspsel.augment.networks import ColorAugmenter, GeometricAugmenter

__all__ = [
    "BOTH",
    "COLOR",
    "GEOMETRIC",
    "PATH_NAMES",
    "AdversarialAugmenter",
    "AugmentParams",
    "ColorAugmenter",
    "EMATeacher",
    "GeometricAugmenter",
    "frozen",
    "functional",
    "render_grid",
    "save_grid",
]
