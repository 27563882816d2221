"""Inference: a trained model and its input normalisation, from images to a label mask."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Dict, Mapping, Sequence, Tuple, Union, cast

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from graspsel.checkpoint import load_checkpoint, validate_normalization
from graspsel.models import create

__all__ = [
    "DEFAULT_WEIGHTS",
    "NormalizedModel",
    "Segmenter",
    "class_probabilities",
    "default_weights_path",
]

PathLike = Union[str, "os.PathLike[str]"]

# The model that ships in the wheel (docs/model-card.md), next to this file's package.
DEFAULT_WEIGHTS = "bifcnet-synthetic.pt"


def default_weights_path() -> Path:
    """Where the shipped model lives: ``graspsel/weights/bifcnet-synthetic.pt``."""
    return Path(__file__).resolve().parent / "weights" / DEFAULT_WEIGHTS


class NormalizedModel(nn.Module):
    """A segmentation model with its input normalisation built in.

    Inputs are what a camera gives, as float tensors: ``rgb (N, 3, H, W)`` in 0..255 and
    ``depth (N, 1, H, W)`` in metres, where 0, NaN and inf mean "no depth" (HHA depth is
    ``(N, 3, H, W)`` in 0..255). The output is the class logits ``(N, C, H, W)``. This is the
    module that ONNX export writes out, so a deployment needs no Python-side preprocessing.

    Args:
        model: a graspsel model, called as ``model(rgb, depth)``.
        normalization: a validated normalisation dict (see ``graspsel.checkpoint``).
    """

    rgb_mean: Tensor
    rgb_std: Tensor
    depth_mean: Tensor
    depth_std: Tensor

    def __init__(self, model: nn.Module, normalization: Mapping[str, Any]) -> None:
        super().__init__()
        self.model = model
        self.uses_depth = bool(getattr(model, "uses_depth", True))
        self.depth_channels = int(getattr(model, "depth_channels", 1)) if self.uses_depth else 0
        self.num_classes = int(cast(int, model.num_classes))
        norm = validate_normalization(normalization)
        if self.uses_depth and len(norm["depth_mean"]) != self.depth_channels:
            raise ValueError(
                f"normalization has {len(norm['depth_mean'])} depth statistics but the model "
                f"takes {self.depth_channels} depth channels"
            )

        def column(values: Any) -> Tensor:
            return torch.tensor(values, dtype=torch.float32).view(1, -1, 1, 1)

        # 1/255 folded into the RGB statistics: (x/255 - mean)/std = (x - 255 mean)/(255 std).
        self.register_buffer("rgb_mean", column(norm["rgb_mean"]) * 255.0)
        self.register_buffer("rgb_std", column(norm["rgb_std"]) * 255.0)
        depth_unit = 255.0 if self.depth_channels == 3 else 1.0
        if self.uses_depth:
            self.register_buffer("depth_mean", column(norm["depth_mean"]) * depth_unit)
            self.register_buffer("depth_std", column(norm["depth_std"]) * depth_unit)
        else:
            self.register_buffer("depth_mean", torch.zeros(1, 1, 1, 1))
            self.register_buffer("depth_std", torch.ones(1, 1, 1, 1))

    def normalize(self, rgb: Tensor, depth: Tensor | None) -> Tuple[Tensor, Tensor | None]:
        """Normalise camera-scale inputs as the model was trained on them."""
        rgb = (rgb - self.rgb_mean) / self.rgb_std
        if depth is not None and self.uses_depth:
            depth = torch.where(torch.isfinite(depth), depth, torch.zeros_like(depth))
            depth = (depth - self.depth_mean) / self.depth_std
        return rgb, depth

    def depth_fill(self) -> Tensor:
        """The normalised value of "no depth" (0), used for padding."""
        return (-self.depth_mean / self.depth_std).view(1, -1, 1, 1)

    def forward(self, rgb: Tensor, depth: Tensor) -> Tensor:
        rgb_n, depth_n = self.normalize(rgb, depth)
        return self.model(rgb_n, depth_n)


def class_probabilities(
    forward: Callable[[Tensor, Tensor | None], Tensor],
    rgb: Tensor,
    depth: Tensor | None,
    *,
    flip: bool = False,
    scales: Sequence[float] = (1.0,),
) -> Tensor:
    """Softmax class probabilities ``(N, C, H, W)`` of ``forward(rgb, depth)``; with ``flip``
    and ``scales``, the mean over the frame resized by each scale and, with ``flip``, its
    mirror image too (test-time augmentation).

    The mirror is taken of the unpadded frame and ``forward`` pads it, so both passes see the
    feature grid aligned with the image as in training. Training flips frames left-right, so
    the mirrored frame is as likely an input as the frame itself; averaging the two halves the
    variance of the thin collar bands' borders, at twice the cost (``docs/model-card.md``).
    A scale resizes RGB bilinearly and depth by nearest neighbour (holes stay holes, as the
    training's ``RandomScale`` does) and brings the probabilities back bilinearly; a pass at
    scale s costs about s² of one at the frame's size.

    Args:
        forward: ``(rgb, depth) -> logits`` at the frame's size.
        rgb: ``(N, 3, H, W)``.
        depth: ``(N, D, H, W)`` or None.
        flip: also run the mirrored frame and average.
        scales: the resize factors whose probabilities are averaged (1.0 is the frame as is).
    """
    scales = _check_scales(scales)
    size = rgb.shape[-2:]
    total: Tensor | None = None
    for s in scales:
        if s == 1.0:
            rgb_s, depth_s = rgb, depth
        else:
            out = (max(1, round(size[0] * s)), max(1, round(size[1] * s)))
            rgb_s = F.interpolate(rgb, size=out, mode="bilinear", align_corners=False)
            depth_s = (None if depth is None
                       else F.interpolate(depth, size=out, mode="nearest-exact"))
        probs = torch.softmax(forward(rgb_s, depth_s).float(), dim=1)
        if flip:
            mirrored = forward(rgb_s.flip(-1), None if depth_s is None else depth_s.flip(-1))
            probs = (probs + torch.softmax(mirrored.float(), dim=1).flip(-1)) / 2
        if s != 1.0:
            probs = F.interpolate(probs, size=size, mode="bilinear", align_corners=False)
        total = probs if total is None else total + probs
    assert total is not None
    return total / len(scales)


def _check_scales(scales: Sequence[float]) -> tuple[float, ...]:
    """``scales`` as a tuple of positive finite floats, or a ValueError naming the argument."""
    try:
        values = tuple(float(s) for s in scales)
    except (TypeError, ValueError):
        raise ValueError(f"scales must be a sequence of numbers, got {scales!r}") from None
    if not values:
        raise ValueError("scales must hold at least one factor, got none")
    bad = [s for s in values if not (np.isfinite(s) and 0.25 <= s <= 4.0)]
    if bad:
        raise ValueError(f"scales must lie in [0.25, 4], got {bad}")
    return values


def _pick_device(device: Union[str, torch.device, None]) -> torch.device:
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


class Segmenter:
    """Segments aligned RGB-D frames into background, outer edge, inner edge and cloth.

    Typical use::

        seg = Segmenter.from_checkpoint("bifcnet.pt")
        labels = seg.predict(rgb, depth_mm, depth_scale=0.001)

    Args:
        model: a graspsel model (``graspsel.models.create(...)``) with trained weights.
        normalization: the input normalisation it was trained with.
        device: ``"cpu"``, ``"cuda"``, ``"cuda:1"``...; None picks CUDA when available.
        pad_multiple: inputs are padded on the bottom and right to a multiple of this (the
            encoder's output stride), with the mean colour and "no depth", so that the feature
            grid lines up with the image as in training; 1 turns padding off.
        flip: average the class probabilities of each frame and its mirror image (twice the
            time; a little more accurate on thin collar bands, ``docs/model-card.md``).
        scales: average the class probabilities over the frame resized by each of these
            factors (test-time multi-scale averaging; default ``(1.0,)``, the frame as is; a
            pass at scale s costs about s² of one at full size).
        channels_last: hold the weights in the channels-last (NHWC) memory layout, so the
            convolutions run oneDNN's NHWC kernels (on this project's 2-core CPU a 480x640
            frame took 0.77 of the NCHW time with the same labels, ``docs/model-card.md``;
            off by default, since the gain depends on the CPU and is unmeasured on GPUs).
    """

    def __init__(
        self,
        model: nn.Module,
        normalization: Mapping[str, Any],
        *,
        device: Union[str, torch.device, None] = None,
        pad_multiple: int = 16,
        flip: bool = False,
        scales: Sequence[float] = (1.0,),
        channels_last: bool = False,
    ) -> None:
        if pad_multiple < 1:
            raise ValueError(f"pad_multiple must be at least 1, got {pad_multiple}")
        self.device = _pick_device(device)
        self.module = NormalizedModel(model, normalization).to(self.device).eval()
        self.channels_last = bool(channels_last)
        if self.channels_last:
            # Only the weights change layout: a convolution whose weight is channels-last
            # computes in NHWC and hands NHWC on, so the NCHW input needs no conversion.
            self.module = self.module.to(memory_format=torch.channels_last)
        if self.module.num_classes > 256:
            raise ValueError("a uint8 label mask holds at most 256 classes")
        self.normalization: Dict[str, Any] = validate_normalization(normalization)
        self.pad_multiple = pad_multiple
        self.flip = bool(flip)
        self.scales = _check_scales(scales)

    @classmethod
    def from_checkpoint(
        cls,
        path: PathLike,
        device: Union[str, torch.device, None] = None,
        *,
        pad_multiple: int = 16,
        flip: bool = False,
        scales: Sequence[float] = (1.0,),
        channels_last: bool = False,
    ) -> Segmenter:
        """Build the checkpoint's model, load its weights and its normalisation.

        Args:
            path: a file written by ``graspsel.checkpoint.save_checkpoint``.
            device: as for :class:`Segmenter`.
            pad_multiple: as for :class:`Segmenter`.
            flip: as for :class:`Segmenter`.
            scales: as for :class:`Segmenter`.
            channels_last: as for :class:`Segmenter`.
        """
        data = load_checkpoint(path, map_location="cpu")
        model = create(data["model"]["name"], **data["model"]["kwargs"])
        try:
            model.load_state_dict(data["state_dict"], strict=True)
        except RuntimeError as exc:
            raise ValueError(
                f"{os.fspath(path)!r}: the state dict does not fit model "
                f"{data['model']['name']!r} with {data['model']['kwargs']}: {exc}"
            ) from None
        return cls(model, data["normalization"], device=device, pad_multiple=pad_multiple,
                   flip=flip, scales=scales, channels_last=channels_last)

    @classmethod
    def default(
        cls,
        device: Union[str, torch.device, None] = None,
        *,
        pad_multiple: int = 16,
        flip: bool = False,
        scales: Sequence[float] = (1.0,),
        channels_last: bool = False,
    ) -> Segmenter:
        """The model shipped with graspsel (trained on synthetic scenes only, see
        ``docs/model-card.md``).

        Args:
            device: as for :class:`Segmenter`.
            pad_multiple: as for :class:`Segmenter`.
            flip: as for :class:`Segmenter`.
            scales: as for :class:`Segmenter`.
            channels_last: as for :class:`Segmenter`.

        Raises:
            FileNotFoundError: the installation carries no shipped model file.
        """
        path = default_weights_path()
        if not path.is_file():
            raise FileNotFoundError(
                f"the shipped model {str(path)!r} is missing from this graspsel installation; "
                "use Segmenter.from_checkpoint(PATH) with a checkpoint of your own"
            )
        return cls.from_checkpoint(path, device=device, pad_multiple=pad_multiple, flip=flip,
                                   scales=scales, channels_last=channels_last)

    @property
    def num_classes(self) -> int:
        """Number of classes the model predicts."""
        return self.module.num_classes

    def _rgb_tensor(self, rgb: Any) -> Tensor:
        if not isinstance(rgb, np.ndarray):
            raise ValueError(f"rgb must be a numpy array, got {type(rgb).__name__}")
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must have shape (H, W, 3), got {rgb.shape}")
        if rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be uint8, got {rgb.dtype}")
        if rgb.shape[0] == 0 or rgb.shape[1] == 0:
            raise ValueError(f"rgb is empty: shape {rgb.shape}")
        t = torch.from_numpy(np.ascontiguousarray(rgb)).to(self.device)
        return t.permute(2, 0, 1).unsqueeze(0).float()

    def _depth_tensor(self, depth: Any, size: Tuple[int, int], depth_scale: float | None) -> Tensor:
        if not isinstance(depth, np.ndarray):
            raise ValueError(f"depth must be a numpy array, got {type(depth).__name__}")
        if self.module.depth_channels == 3:
            if depth.ndim != 3 or depth.shape[2] != 3:
                raise ValueError(f"depth (HHA) must have shape (H, W, 3), got {depth.shape}")
            if depth.dtype != np.uint8:
                raise ValueError(f"depth (HHA) must be uint8, got {depth.dtype}")
            if depth.shape[:2] != size:
                raise ValueError(f"depth is {depth.shape[:2]} but rgb is {size}")
            if depth_scale is not None:
                raise ValueError("depth_scale does not apply to HHA depth")
            t = torch.from_numpy(np.ascontiguousarray(depth)).to(self.device)
            return t.permute(2, 0, 1).unsqueeze(0).float()
        if depth.ndim != 2:
            raise ValueError(f"depth must have shape (H, W), got {depth.shape}")
        if depth.shape != size:
            raise ValueError(f"depth is {depth.shape} but rgb is {size}")
        if depth.dtype == np.uint16:
            scale = depth_scale if depth_scale is not None else self.normalization["depth_scale"]
            if scale is None:
                raise ValueError(
                    "depth is uint16 but no depth_scale was given and the checkpoint has none; "
                    "pass depth_scale (metres per unit, e.g. 0.001 for millimetres)"
                )
            if not scale > 0:
                raise ValueError(f"depth_scale must be positive, got {scale}")
            metres = depth.astype(np.float32) * np.float32(scale)
        elif depth.dtype in (np.float32, np.float64):
            if depth_scale is not None:
                raise ValueError(
                    "depth_scale applies to uint16 depth only; float depth is in metres"
                )
            metres = depth.astype(np.float32)
        else:
            raise ValueError(
                "depth must be uint16 (sensor units) or float32/float64 (metres), "
                f"got {depth.dtype}"
            )
        return torch.from_numpy(np.ascontiguousarray(metres)).to(self.device)[None, None]

    def predict(
        self,
        rgb: np.ndarray,
        depth: np.ndarray | None = None,
        *,
        depth_scale: float | None = None,
        return_probs: bool = False,
    ) -> Union[np.ndarray, Tuple[np.ndarray, np.ndarray]]:
        """Segment one aligned RGB-D frame.

        Args:
            rgb: ``uint8 (H, W, 3)``, RGB channel order.
            depth: ``uint16 (H, W)`` in sensor units or ``float32/64 (H, W)`` in metres (0 and
                NaN mean no depth); ``uint8 (H, W, 3)`` for an HHA model; the RGB-only model
                ignores it (None is fine).
            depth_scale: metres per unit of uint16 depth; defaults to the checkpoint's.
            return_probs: also return the class probabilities.

        Returns:
            The ``uint8 (H, W)`` label mask, and with ``return_probs`` also the ``float32
            (C, H, W)`` softmax probabilities.
        """
        rgb_t = self._rgb_tensor(rgb)
        size = (rgb.shape[0], rgb.shape[1])
        if not self.module.uses_depth:
            # The RGB-only baseline ignores depth, so pipelines may pass it unconditionally.
            depth_t = None
        elif depth is None:
            raise ValueError("depth is required by this RGB-D model")
        else:
            depth_t = self._depth_tensor(depth, size, depth_scale)
        with torch.inference_mode():
            probs = class_probabilities(self._logits, rgb_t, depth_t, flip=self.flip,
                                        scales=self.scales)[0]
            labels = probs.argmax(dim=0).to(torch.uint8)
        mask = labels.cpu().numpy()
        if return_probs:
            return mask, probs.float().cpu().numpy()
        return mask

    def _logits(self, rgb: Tensor, depth: Tensor | None) -> Tensor:
        height, width = rgb.shape[-2:]
        rgb, depth = self.module.normalize(rgb, depth)
        pad_h = -height % self.pad_multiple
        pad_w = -width % self.pad_multiple
        if pad_h or pad_w:
            # Mean colour (0 after normalising) and "no depth": the modalities' neutral values.
            rgb = F.pad(rgb, (0, pad_w, 0, pad_h))
            if depth is not None:
                fill = self.module.depth_fill()
                depth = F.pad(depth - fill, (0, pad_w, 0, pad_h)) + fill
        logits = self.module.model(rgb, depth)
        return logits[..., :height, :width]
