"""NYUDv2 (40 classes) in its common folder layout: RGB/, Depth/ or HHA/, Label/, train.txt and
test.txt, as a torch Dataset of graspsel samples (labels 1..40 -> 0..39, void 0 -> ignore)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graspsel._optional import require
from graspsel.labels import IGNORE_INDEX

Sample = dict[str, Any]

NUM_CLASSES = 40
# The 40-class names of Gupta et al. 2013, in label order (label k is CLASS_NAMES[k - 1]).
CLASS_NAMES = (
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf",
    "picture", "counter", "blinds", "desk", "shelves", "curtain", "dresser", "pillow", "mirror",
    "floor mat", "clothes", "ceiling", "books", "refrigerator", "television", "paper", "towel",
    "shower curtain", "box", "whiteboard", "person", "night stand", "toilet", "sink", "lamp",
    "bathtub", "bag", "otherstructure", "otherfurniture", "otherprop",
)
# The NYUDv2 toolbox's colour-camera intrinsics for the 640x480 frames.
CAMERA = {"fx": 518.8579, "fy": 519.4696, "cx": 325.5824, "cy": 253.7362,
          "width": 640, "height": 480}
# NYUDv2 depth stored as 16-bit PNG is in millimetres; .npy depth is in metres.
PNG_DEPTH_SCALE = 0.001
DEPTH_MODES = ("raw", "hha")

_RGB = ("RGB", (".jpg", ".png"))
_DEPTH = ("Depth", (".npy", ".png"))
_HHA = ("HHA", (".jpg", ".png"))
_LABEL = ("Label", (".png",))


def map_labels(label: np.ndarray, *, where: str = "label") -> np.ndarray:
    """NYUDv2 40-class labels (0 = void, 1..40) to training labels: k -> k - 1, void -> 255.

    Args:
        label: uint8 (H, W) with values 0..40.
        where: what to call the array in an error message (e.g. its path).
    """
    label = np.asarray(label)
    if label.ndim != 2:
        raise ValueError(f"{where}: expected a single-channel label image, got shape "
                         f"{label.shape}")
    bad = np.unique(label[(label < 0) | (label > NUM_CLASSES)])
    if bad.size:
        raise ValueError(f"{where}: holds labels {bad.tolist()[:8]}; NYUDv2 40-class labels "
                         f"are 0 (void) and 1..{NUM_CLASSES}")
    # A lookup table: 0 -> 255, k -> k-1.
    lut = np.arange(-1, 255, dtype=np.int64)
    lut[0] = IGNORE_INDEX
    return lut[label.astype(np.int64)].astype(np.uint8)


def read_split(root: str | Path, split: str) -> list[str]:
    """Frame names listed in ``root/<split>.txt``. A line is a bare name (``"2"``) or the
    whitespace-separated relative paths the common layout uses (``"RGB/2.jpg\\tLabel/2.png"``),
    whose first path's stem is the name.

    Args:
        root: the dataset folder.
        split: ``"train"``, ``"test"`` or another list file's stem.
    """
    path = Path(root) / f"{split}.txt"
    if not path.is_file():
        raise FileNotFoundError(f"nyu: no split file {path}")
    names = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        tokens = line.split()
        if not tokens:
            continue
        name = Path(tokens[0].replace("\\", "/")).stem
        if not name or name in (".", ".."):
            raise ValueError(f"nyu: {path}:{n}: cannot read a frame name from {line!r}")
        names.append(name)
    if not names:
        raise ValueError(f"nyu: split file {path} lists no frames")
    return names


def _find(root: Path, kind: tuple[str, tuple[str, ...]], name: str) -> Path | None:
    folder, suffixes = kind
    for suffix in suffixes:
        path = root / folder / f"{name}{suffix}"
        if path.is_file():
            return path
    return None


def _need(root: Path, kind: tuple[str, tuple[str, ...]], name: str) -> Path:
    path = _find(root, kind, name)
    if path is None:
        folder, suffixes = kind
        raise FileNotFoundError(f"nyu: no {folder}/{name}{{{','.join(suffixes)}}} in {root}")
    return path


def _imread(path: Path, flags: int) -> np.ndarray:
    cv2 = require("cv2")
    image = cv2.imdecode(np.fromfile(str(path), dtype=np.uint8), flags)
    if image is None:
        raise ValueError(f"nyu: OpenCV cannot read {path} as an image")
    return image


def read_depth(path: str | Path, png_depth_scale: float = PNG_DEPTH_SCALE) -> np.ndarray:
    """Depth in metres, float32, 0 = hole, from ``.npy`` (float metres, NaN read as a hole) or
    a 16-bit PNG (``png_depth_scale`` metres per unit).

    Args:
        path: the file.
        png_depth_scale: metres per unit of integer depth (PNG or integer .npy).
    """
    cv2 = require("cv2")
    path = Path(path)
    if path.suffix == ".npy":
        raw = np.load(path, allow_pickle=False)
    else:
        raw = _imread(path, cv2.IMREAD_UNCHANGED)
    if raw.ndim != 2:
        raise ValueError(f"nyu: {path}: depth must be a single-channel image, got shape "
                         f"{raw.shape}")
    if raw.dtype.kind == "f":
        depth = raw.astype(np.float32)
    elif raw.dtype.kind in "ui":
        depth = raw.astype(np.float32) * np.float32(png_depth_scale)
    else:
        raise ValueError(f"nyu: {path}: unsupported depth dtype {raw.dtype}")
    depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    return depth


def load_frame(
    root: str | Path,
    name: str,
    *,
    depth: str = "raw",
    png_depth_scale: float = PNG_DEPTH_SCALE,
    camera: dict[str, float] | None = None,
) -> Sample:
    """One NYUDv2 frame at the numpy level: ``rgb`` uint8 (H, W, 3), ``depth`` float32 (H, W)
    metres (``depth="raw"``) or float32 (H, W, 3) HHA in 0..1 (``depth="hha"``), ``label``
    uint8 (H, W) with classes 0..39 and 255 = void, ``name``.

    With ``depth="hha"`` the frame's HHA/NAME image is read; where the layout has no HHA/
    image for it, HHA is computed from Depth/NAME with :func:`graspsel.data.hha.hha` and the
    camera (about 0.4 s per 480x640 frame).

    Args:
        root: the dataset folder.
        name: the frame name.
        depth: ``"raw"`` or ``"hha"``.
        png_depth_scale: metres per unit of 16-bit PNG depth (NYUDv2: millimetres).
        camera: intrinsics for computing HHA (default: the NYUDv2 toolbox's).
    """
    cv2 = require("cv2")
    if depth not in DEPTH_MODES:
        raise ValueError(f"depth: must be one of {DEPTH_MODES}, got {depth!r}")
    root = Path(root)
    rgb = np.ascontiguousarray(_imread(_need(root, _RGB, name), cv2.IMREAD_COLOR)[..., ::-1])
    if depth == "hha" and (hha_path := _find(root, _HHA, name)) is not None:
        # Stored in RGB order (disparity, height, angle); OpenCV reads BGR.
        hha_img = _imread(hha_path, cv2.IMREAD_COLOR)[..., ::-1]
        d = hha_img.astype(np.float32) / np.float32(255.0)
    else:
        if depth == "hha" and _find(root, _DEPTH, name) is None:
            raise FileNotFoundError(f"nyu: frame {name!r} has neither HHA/{name}.jpg|png nor "
                                    f"Depth/{name}.npy|png in {root}")
        d = read_depth(_need(root, _DEPTH, name), png_depth_scale)
        if depth == "hha":
            from graspsel.data.hha import hha

            d = hha(d, camera or CAMERA).astype(np.float32) / np.float32(255.0)
    label_path = _need(root, _LABEL, name)
    raw_label = _imread(label_path, cv2.IMREAD_UNCHANGED)
    if raw_label.ndim == 3:
        # A grey label saved with three equal channels is still a label image.
        if not (raw_label == raw_label[..., :1]).all():
            raise ValueError(f"nyu: {label_path}: a colour image, not a label image")
        raw_label = raw_label[..., 0]
    label = map_labels(raw_label, where=f"nyu: {label_path}")
    size = rgb.shape[:2]
    if d.shape[:2] != size or label.shape != size:
        raise ValueError(f"nyu: frame {name!r} has rgb {size}, depth {d.shape[:2]}, label "
                         f"{label.shape}; they must be the same size")
    return {"rgb": rgb, "depth": d, "label": label, "name": name}


def _dataset_base() -> type:
    return require("torch").utils.data.Dataset


class NYUDv2(_dataset_base()):  # type: ignore[misc]
    """NYUDv2 frames as tensor-level samples (docs/data.md).

    ``dataset[i]`` is ``{"rgb": float32 (3, H, W) in [0, 1], "depth": float32 (1, H, W) metres
    or (3, H, W) HHA in [0, 1], "label": int64 (H, W) (0..39, 255 = void), "name": str}``,
    after ``transform`` (a paired transform on the numpy level, see graspsel.data.transforms)
    called with a generator seeded by ``(seed, epoch, i)``, so that a sample is augmented the
    same whatever the number of DataLoader workers. The object holds only paths and numbers,
    so it pickles into worker processes.

    Args:
        root: the dataset folder (RGB/, Depth/ and/or HHA/, Label/, train.txt, test.txt).
        split: the list file to read; ignored if ``names`` is given.
        depth: ``"raw"`` (metres) or ``"hha"`` (see :func:`load_frame`).
        transform: a callable ``t(sample, rng) -> sample`` on the numpy level.
        seed: seed of the augmentation generators.
        names: frame names to use instead of a split file.
        png_depth_scale: metres per unit of 16-bit PNG depth.
        camera: intrinsics for computing HHA where HHA/ lacks a frame.
    """

    num_classes = NUM_CLASSES
    class_names = CLASS_NAMES

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        *,
        depth: str = "raw",
        transform: Callable[[Sample, np.random.Generator], Sample] | None = None,
        seed: int = 0,
        names: Sequence[str] | None = None,
        png_depth_scale: float = PNG_DEPTH_SCALE,
        camera: dict[str, float] | None = None,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"nyu: {self.root} is not a folder")
        if depth not in DEPTH_MODES:
            raise ValueError(f"depth: must be one of {DEPTH_MODES}, got {depth!r}")
        if not png_depth_scale > 0:
            raise ValueError(f"png_depth_scale: must be positive, got {png_depth_scale}")
        if transform is not None and not callable(transform):
            raise TypeError(f"transform: expected a callable (sample, rng) -> sample, got "
                            f"{type(transform).__name__}")
        self.names = list(names) if names is not None else read_split(self.root, split)
        self.split = split
        self.depth = depth
        self.depth_channels = 1 if depth == "raw" else 3
        self.transform = transform
        self.seed = int(seed)
        self.epoch = 0
        self.png_depth_scale = float(png_depth_scale)
        self.camera = dict(camera) if camera is not None else dict(CAMERA)

    def __len__(self) -> int:
        return len(self.names)

    def set_epoch(self, epoch: int) -> None:
        """Use the augmentation generators of ``epoch`` from now on."""
        self.epoch = int(epoch)

    def rng(self, index: int) -> np.random.Generator:
        """The augmentation generator of sample ``index`` in the current epoch."""
        return np.random.default_rng([self.seed, self.epoch, int(index)])

    def load(self, index: int) -> Sample:
        """Frame ``index`` at the numpy level, untransformed."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} frames")
        return load_frame(self.root, self.names[index], depth=self.depth,
                          png_depth_scale=self.png_depth_scale, camera=self.camera)

    def __getitem__(self, index: int) -> dict[str, Any]:
        from graspsel.data.transforms import to_tensor

        sample = self.load(index)
        if self.transform is not None:
            sample = self.transform(sample, self.rng(index % len(self)))
        return to_tensor(sample)
