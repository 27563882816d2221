"""Datasets (folder layout, LabelMe, NYUDv2), paired transforms and data statistics.

Submodules are imported on first use, so that ``graspsel.data.labelme`` or
``graspsel.data.hha`` work without torch, and the torch dataset classes load only when asked.
"""

from __future__ import annotations

import importlib
from typing import Any

# public name -> submodule that defines it
_LAZY = {
    "FolderDataset": "graspsel.data.folder",
    "read_frame": "graspsel.data.folder",
    "seed_worker": "graspsel.data.folder",
    "Compose": "graspsel.data.transforms",
    "RandomScale": "graspsel.data.transforms",
    "RandomCrop": "graspsel.data.transforms",
    "RandomFlip": "graspsel.data.transforms",
    "ColorJitter": "graspsel.data.transforms",
    "Resize": "graspsel.data.transforms",
    "depth_statistics": "graspsel.data.stats",
    "class_frequencies": "graspsel.data.stats",
    "normalization_from_data": "graspsel.data.stats",
    "NYUDv2": "graspsel.data.nyu",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'graspsel.data' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
