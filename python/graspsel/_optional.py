"""Imports of optional dependencies, with an error that says which extra to install."""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any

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
    "rosbags": "ros",
}


class MissingDependencyError(ImportError):
    """An optional dependency is not installed; the message names the extra that brings it."""


def extra_for(module: str) -> str | None:
    """The extra that brings ``module`` (an import name, dotted or not), or None if none does."""
    return _EXTRA.get(module.split(".")[0])


def missing_message(module: str, extra: str | None = None) -> str:
    """The message of a missing optional module: which extra to install.

    Args:
        module: the import name.
        extra: the extra to name; default the one :func:`extra_for` gives, else ``full``.
    """
    extra = extra or extra_for(module) or "full"
    return (f"this needs the optional dependency {module!r}; install it with "
            f"`pip install 'graspsel[{extra}]'`")


def require(module: str, extra: str | None = None) -> ModuleType:
    """Import ``module`` or raise :class:`MissingDependencyError` naming the extra to install.

    Args:
        module: the import name, for example ``"torch"`` or ``"cv2"``.
        extra: the extra to name when a lighter one than :func:`extra_for`'s suffices (for
            example ``"io"`` for OpenCV alone).
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(missing_message(module, extra)) from exc


def torch_device(spec: str, arg: str = "--device") -> Any:
    """A ``torch.device`` that exists and works on this machine, or a ValueError naming the
    argument (a typo, ``cuda`` without a GPU, ``cuda:3`` on a one-GPU machine).

    Args:
        spec: what the user gave, for example ``"cpu"``, ``"cuda"`` or ``"cuda:1"``.
        arg: the argument's name, for error messages.
    """
    torch = require("torch")
    try:
        device = torch.device(spec)
    except (RuntimeError, ValueError, TypeError):
        raise ValueError(f"{arg}: {spec!r} is not a torch device (for example cpu, cuda, "
                         "cuda:1)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"{arg}: {spec!r}: no CUDA device is available on this machine "
                         "(use cpu)")
    try:
        # Allocating the smallest tensor is the one check every backend answers the same way.
        torch.empty(0, device=device)
    except (RuntimeError, AssertionError) as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{arg}: {spec!r} is not usable here ({reason})") from None
    return device
