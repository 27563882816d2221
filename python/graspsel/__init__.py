"""graspsel: pick a hanging garment up by its collar from RGB-D semantic segmentation.

The grasp geometry (``select``, ``Camera``, ``Grasp``, ``flatness_map``) needs numpy only.
The segmentation model (``graspsel.models``, ``Segmenter``), the synthetic scenes
(``graspsel.synth``) and the grasp-trial simulator (``graspsel.sim``) are imported on first use;
the model needs the ``full`` extra (``pip install 'graspsel[full]'``).
"""

from __future__ import annotations

import importlib
from typing import Any

from graspsel._core import (
    FLATNESS_RESOLUTION,
    Camera,
    Grasp,
    InputError,
    Selection,
    __version__,
    default_T_base_camera,
    flatness_map,
    select,
    select_report,
)

__all__ = [
    "FLATNESS_RESOLUTION",
    "Camera",
    "Grasp",
    "InputError",
    "Segmenter",
    "Selection",
    "__version__",
    "default_T_base_camera",
    "flatness_map",
    "select",
    "select_report",
]

# Attributes that pull in heavy dependencies, resolved on first access (PEP 562).
_LAZY = {
    "Segmenter": ("graspsel.segmenter", "Segmenter"),
    "models": ("graspsel.models", None),
    "synth": ("graspsel.synth", None),
    "sim": ("graspsel.sim", None),
}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'graspsel' has no attribute {name!r}")
    module_name, attr = _LAZY[name]
    module = importlib.import_module(module_name)
    value = module if attr is None else getattr(module, attr)
    globals()[name] = value
    return value
