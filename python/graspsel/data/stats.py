"""Statistics of a training split: depth normalisation (holes excluded) and class frequencies."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from graspsel.checkpoint import default_normalization, validate_normalization
from graspsel.labels import IGNORE_INDEX

Sample = dict[str, Any]


def _as_numpy(value: Any) -> np.ndarray:
    if hasattr(value, "detach"):  # a torch tensor (tensor-level sample): channels last again
        value = value.detach().cpu().numpy()
        if value.ndim == 3:
            value = value.transpose(1, 2, 0)
    return np.asarray(value)


def iter_samples(data: Any, max_frames: int | None = None) -> Iterator[Sample]:
    """Untransformed samples of a dataset: ``data.load(i)`` where the dataset has it (the
    numpy level, before augmentation), else ``data[i]``, else iteration over ``data``.

    Args:
        data: a dataset or an iterable of samples.
        max_frames: use at most this many frames, spread evenly over the dataset.
    """
    if hasattr(data, "__len__") and (hasattr(data, "load") or hasattr(data, "__getitem__")):
        n = len(data)
        if n == 0:
            raise ValueError("data: the dataset is empty")
        index = range(n)
        if max_frames is not None and max_frames < n:
            index = np.linspace(0, n - 1, max_frames).round().astype(int).tolist()
        get = data.load if hasattr(data, "load") else data.__getitem__
        for i in index:
            yield get(i)
        return
    for k, sample in enumerate(data):
        if max_frames is not None and k >= max_frames:
            return
        yield sample


def scan(data: Any, num_classes: int, *, max_frames: int | None = None,
         depth: bool = True) -> dict[str, Any]:
    """One pass over ``data``: per-channel mean and std of valid depth (a pixel that is 0 in
    every channel, or non-finite in any, is a hole and left out), class pixel counts (ignore
    pixels left out) and the frame count.

    Args:
        data: a dataset or an iterable of samples (see :func:`iter_samples`).
        num_classes: number of classes to count.
        max_frames: as for :func:`iter_samples`.
        depth: False for data without depth: depth statistics are then 0 and 1.
    """
    total: np.ndarray | None = None
    total_sq: np.ndarray | None = None
    valid = 0
    counts = np.zeros(num_classes, dtype=np.int64)
    frames = 0
    for sample in iter_samples(data, max_frames):
        image = _as_numpy(sample["depth"]).astype(np.float64)
        if image.ndim == 2:
            image = image[..., None]
        ok = np.all(np.isfinite(image), axis=-1) & np.any(image != 0, axis=-1)
        d = image[ok]
        if total is None:
            total = np.zeros(image.shape[-1])
            total_sq = np.zeros(image.shape[-1])
        if d.shape[-1] != total.shape[0]:
            raise ValueError("data: frames have different numbers of depth channels")
        total += d.sum(axis=0)
        total_sq += (d * d).sum(axis=0)
        valid += int(ok.sum())
        label = _as_numpy(sample["label"]).astype(np.int64).ravel()
        label = label[label != IGNORE_INDEX]
        if label.size and (label.min() < 0 or label.max() >= num_classes):
            raise ValueError(f"data: sample {sample.get('name', '?')!r} has labels outside "
                             f"0..{num_classes - 1} and {IGNORE_INDEX}")
        counts += np.bincount(label, minlength=num_classes)
        frames += 1
    if frames == 0 or total is None or total_sq is None:
        raise ValueError("data: no frames to compute statistics from")
    if not depth:
        return {"depth_mean": [0.0] * total.size, "depth_std": [1.0] * total.size,
                "class_counts": counts, "frames": frames, "valid_depth_pixels": 0}
    if valid == 0:
        raise ValueError("data: no valid depth pixel in the frames")
    mean = total / valid
    std = np.sqrt(np.maximum(total_sq / valid - mean * mean, 0.0))
    return {"depth_mean": mean.tolist(), "depth_std": std.tolist(), "class_counts": counts,
            "frames": frames, "valid_depth_pixels": valid}


def depth_statistics(data: Any, *, max_frames: int | None = None) -> tuple[list, list]:
    """Mean and std per depth channel over valid pixels only (holes excluded).

    Args:
        data: a dataset or an iterable of samples (see :func:`iter_samples`).
        max_frames: as for :func:`iter_samples`.
    """
    s = scan(data, 256, max_frames=max_frames)
    return s["depth_mean"], s["depth_std"]


def class_frequencies(data: Any, num_classes: int, *, max_frames: int | None = None
                      ) -> np.ndarray:
    """Share of the labelled pixels per class (sums to 1; ignore pixels left out).

    Args:
        data: a dataset or an iterable of samples.
        num_classes: number of classes.
        max_frames: as for :func:`iter_samples`.
    """
    counts = scan(data, num_classes, max_frames=max_frames)["class_counts"]
    if counts.sum() == 0:
        raise ValueError("data: no labelled pixel in the frames")
    return counts / counts.sum()


def normalization_from_stats(depth_mean: Iterable[float], depth_std: Iterable[float], *,
                             depth_scale: float | None) -> dict[str, Any]:
    """A checkpoint normalisation dict: ImageNet RGB statistics (the encoders' pretraining) and
    the given depth statistics (a zero std, e.g. flat synthetic depth, becomes 1)."""
    mean = [float(v) for v in depth_mean]
    std = [float(v) if v > 1e-6 else 1.0 for v in depth_std]
    norm = default_normalization(depth_channels=len(mean))
    norm.update(depth_mean=mean, depth_std=std, depth_scale=depth_scale)
    return validate_normalization(norm)


def normalization_from_data(data: Any, *, depth_scale: float | None = None,
                            max_frames: int | None = None) -> dict[str, Any]:
    """The input normalisation of a training split (see :func:`normalization_from_stats`).

    Args:
        data: the training dataset.
        depth_scale: metres per depth unit of the training frames, stored for inference on
            integer depth; None if unknown or mixed.
        max_frames: as for :func:`iter_samples`.
    """
    mean, std = depth_statistics(data, max_frames=max_frames)
    return normalization_from_stats(mean, std, depth_scale=depth_scale)
