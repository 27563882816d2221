"""Imports of optional dependencies, with an error that says which extra to install."""

from __future__ import annotations

import importlib
from types import ModuleType

# pip name of the extra that brings each optional module.
_EXTRA = {
    "torch": "full",
    "torchvision": "full",
    "cv2": "full",
    "tqdm": "full",
    "yaml": "full",
    "scipy": "full",
    "onnx": "onnx",
    "onnxruntime": "onnx",
}


class MissingDependencyError(ImportError):
    """An optional dependency is not installed; the message names the extra that brings it."""


def extra_for(module: str) -> str | None:
    """The extra that brings ``module`` (an import name, dotted or not), or None if none does."""
    return _EXTRA.get(module.split(".")[0])


def missing_message(module: str) -> str:
    extra = extra_for(module) or "full"
    return (f"this needs the optional dependency {module!r}; install it with "
            f"`pip install 'graspsel[{extra}]'`")


def require(module: str) -> ModuleType:
    """Import ``module`` or raise :class:`MissingDependencyError` naming the extra to install.

    Args:
        module: the import name, for example ``"torch"`` or ``"cv2"``.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(missing_message(module)) from exc
