"""Training BiFCNet and its variants: configuration, losses, the loop and evaluation.

``graspsel train`` and ``graspsel eval`` are the command-line front ends; :func:`main` is the
loop (torchvision references shape: ``main``, ``train_one_epoch``, ``evaluate``).
"""

from graspsel.train.config import SCHEMA, defaults, dump_config, load_config
from graspsel.train.loop import TensorModel, build_dataset, evaluate, main, train_one_epoch
from graspsel.train.losses import SegmentationLoss, class_weights_from_frequencies

__all__ = [
    "SCHEMA",
    "SegmentationLoss",
    "TensorModel",
    "build_dataset",
    "class_weights_from_frequencies",
    "defaults",
    "dump_config",
    "evaluate",
    "load_config",
    "main",
    "train_one_epoch",
]
