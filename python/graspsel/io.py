"""Reading masks, depth images and camera files, and writing results atomically."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

from graspsel._core import Camera
from graspsel._optional import require


def read_array(path: str | Path, arg: str) -> np.ndarray:
    """A 2-D image as stored: ``.npy`` with numpy, anything else with OpenCV, unchanged
    (16-bit PNGs stay uint16).

    Args:
        path: the file.
        arg: the argument's name, for error messages.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{arg}: no such file {path}")
    if path.suffix == ".npy":
        array = np.load(path, allow_pickle=False)
    else:
        cv2 = require("cv2")
        array = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if array is None:
            raise ValueError(f"{arg}: OpenCV cannot read {path} as an image")
    if array.ndim == 3 and array.shape[2] in (3, 4):
        # A label PNG saved in colour with equal channels is still a label image.
        if not (array[..., 0] == array[..., 1]).all() or not (array[..., 0] == array[..., 2]).all():
            raise ValueError(f"{arg}: {path} has {array.shape[2]} differing channels; expected a "
                             "single-channel image")
        array = array[..., 0]
    return array


def read_camera(path: str | Path) -> tuple[Camera, np.ndarray | None, float | None]:
    """A camera JSON: ``{"fx", "fy", "cx", "cy"}`` or ``{"K": 3x3}``, optionally with
    ``"T_base_camera"`` (4x4) and ``"depth_scale"`` (metres per unit).

    Returns:
        The camera, the transform or None, the depth scale or None.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"camera: no such file {path}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"camera: {path} is not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"camera: {path} must hold a JSON object")
    if "K" in data:
        camera = Camera.from_matrix(np.asarray(data["K"], dtype=np.float64))
    else:
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
        if missing:
            raise ValueError(f"camera: {path} lacks {', '.join(missing)} (or a 3x3 'K')")
        camera = Camera(*(float(data[k]) for k in ("fx", "fy", "cx", "cy")))
    transform = data.get("T_base_camera")
    scale = data.get("depth_scale")
    return (
        camera,
        None if transform is None else np.asarray(transform, dtype=np.float64),
        None if scale is None else float(scale),
    )


@contextmanager
def atomic_write(path: str | Path, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` and move it over ``path`` once the block ends
    without an error (flushed and fsynced first), so that a reader, or a run interrupted
    mid-write, sees the old file or the whole new one, never part of one.

    Args:
        path: the file to write.
        mode: ``"wb"`` or ``"w"``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: str | Path, obj: Any) -> Path:
    """Writes JSON atomically (see :func:`atomic_write`)."""
    with atomic_write(path, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")
    return Path(path)
