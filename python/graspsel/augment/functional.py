"""Pure, differentiable apply functions of the augmentation: colour scale/shift, one affine warp
for RGB, depth and label, and the losses of the augmenter's objective.

Nothing here owns parameters or draws random numbers: the augmenter networks produce the
parameters (scale, shift, affine matrices) and these functions apply them, so that the same
geometric parameters transform RGB, depth and label together.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from graspsel.labels import IGNORE_INDEX

# A depth sample is kept only where the bilinear weights of valid neighbours sum to (almost) 1;
# float rounding of the weights stays far below this.
_VALID_WEIGHT = 1.0 - 1e-4


def fold01(x: Tensor) -> Tensor:
    """Folds values back into [0, 1] by reflection at 0 and 1 (a triangle wave of period 2):
    identity on [0, 1], gradient ±1 everywhere, so the augmenter never meets a flat clamp."""
    y = torch.remainder(x, 2.0)
    return torch.where(y > 1.0, 2.0 - y, y)


def apply_color(rgb: Tensor, scale: Tensor, shift: Tensor) -> Tensor:
    """``rgb·scale + shift`` folded into [0, 1].

    Args:
        rgb: (N, 3, H, W) in [0, 1].
        scale: broadcastable to rgb, e.g. (N, 3, H, W) or (N, 3, 1, 1).
        shift: broadcastable to rgb.
    """
    return fold01(rgb * scale + shift)


def depth_validity(depth: Tensor) -> Tensor:
    """(N, 1, H, W) float mask: 1 where the pixel has depth. A pixel is a hole when all its
    depth channels are 0 (raw depth: 0 = no reading; HHA: the encoders leave holes at 0)."""
    if depth.shape[1] == 1:
        return (depth != 0).to(depth.dtype)
    return (depth != 0).any(dim=1, keepdim=True).to(depth.dtype)


def apply_depth_jitter(depth: Tensor, scale: Tensor, shift: Tensor, *, unit_range: bool) -> Tensor:
    """``depth·scale + shift`` on valid pixels; holes stay exactly 0.

    Args:
        depth: (N, C, H, W), 0 = hole.
        scale: broadcastable to depth.
        shift: broadcastable to depth.
        unit_range: True for depth encodings in [0, 1] (HHA): the result is folded into [0, 1].
            False for metric depth: the result is kept positive (>= 1 mm) so a valid pixel never
            turns into a hole.
    """
    valid = depth_validity(depth)
    out = depth * scale + shift
    out = fold01(out) if unit_range else out.clamp(min=1e-3)
    return out * valid


def affine_grid(theta: Tensor, size: tuple[int, int]) -> Tensor:
    """The sampling grid of (N, 2, 3) affine matrices for an output of ``size`` = (H, W),
    in normalised coordinates with ``align_corners=False`` (pixel centres at
    ``(2i + 1) / size - 1``): the identity matrix samples every pixel at its own centre."""
    n = theta.shape[0]
    return F.affine_grid(theta, [n, 1, size[0], size[1]], align_corners=False)


def warp_rgb(rgb: Tensor, grid: Tensor) -> Tensor:
    """Bilinear resampling; pixels from outside the image are 0 (black)."""
    return F.grid_sample(rgb, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def warp_depth(depth: Tensor, grid: Tensor, *, mode: str = "bilinear") -> Tensor:
    """Validity-aware resampling of depth: a hole never blends into valid depth.

    ``"bilinear"``: depth and its validity are sampled with the same bilinear weights; a sample
    is kept only where the weights of its valid neighbours sum to 1 (within float rounding), and
    is then divided by that sum, so every output value is a convex combination of valid depths
    only. Everything else (a hole or an out-of-image pixel among the neighbours) becomes a hole.
    ``"nearest"``: the nearest pixel's depth (a hole stays a hole, out-of-image is a hole); not
    differentiable with respect to the grid.

    Args:
        depth: (N, C, H, W), 0 = hole.
        grid: from :func:`affine_grid`.
        mode: ``"bilinear"`` or ``"nearest"``.
    """
    if mode == "nearest":
        return F.grid_sample(depth, grid, mode="nearest", padding_mode="zeros",
                             align_corners=False)
    if mode != "bilinear":
        raise ValueError(f"mode: expected 'bilinear' or 'nearest', got {mode!r}")
    valid = depth_validity(depth)
    num = F.grid_sample(depth * valid, grid, mode="bilinear", padding_mode="zeros",
                        align_corners=False)
    weight = F.grid_sample(valid, grid, mode="bilinear", padding_mode="zeros",
                           align_corners=False)
    keep = weight > _VALID_WEIGHT
    return torch.where(keep, num / weight.clamp(min=_VALID_WEIGHT), torch.zeros_like(num))


def warp_label(label: Tensor, grid: Tensor) -> Tensor:
    """Nearest resampling of (N, H, W) int64 labels with the same grid as the image, so a label
    pixel moves exactly with its image pixel; pixels from outside the image become
    ``IGNORE_INDEX`` (255)."""
    # Shift by one so that the zero padding of grid_sample marks out-of-image samples.
    shifted = (label.to(grid.dtype) + 1.0).unsqueeze(1)
    sampled = F.grid_sample(shifted, grid, mode="nearest", padding_mode="zeros",
                            align_corners=False).squeeze(1)
    out = sampled.round().long() - 1
    return torch.where(out < 0, torch.full_like(out, IGNORE_INDEX), out)


def sliced_wasserstein(x: Tensor, y: Tensor, directions: Tensor) -> Tensor:
    """Squared sliced Wasserstein distance between the colour distributions of two images,
    per image: the pixels of each are projected on the unit ``directions`` and the sorted
    projections compared.

    Args:
        x: (N, C, P) pixel colours (P pixels, possibly a subset).
        y: (N, C, P) the same pixels after the colour transform.
        directions: (C, K) unit vectors.

    Returns:
        (N,) mean squared difference of the sorted projections.
    """
    px = torch.einsum("ncp,ck->nkp", x, directions).sort(dim=-1).values
    py = torch.einsum("ncp,ck->nkp", y, directions).sort(dim=-1).values
    return (px - py).pow(2).mean(dim=(1, 2))


def nonsaturating_adversarial_loss(logits: Tensor, label: Tensor,
                                   ignore_index: int = IGNORE_INDEX,
                                   weight: Tensor | None = None) -> Tensor:
    """``mean(-log(1 - p_y))`` over labelled pixels: minimising it pushes the probability of the
    true class down, i.e. the model's cross-entropy up, with a gradient that does not vanish when
    the model is already fooled (TeachAugment's non-saturating form of ``-CE``).

    Args:
        logits: (N, K, H, W).
        label: (N, H, W) int64.
        ignore_index: label skipped.
        weight: optional (K,) class weights; the mean is then weighted as cross-entropy's is
            (sum of w_y·loss over sum of w_y).
    """
    valid = label != ignore_index
    target = torch.where(valid, label, torch.zeros_like(label))
    logp = F.log_softmax(logits.float(), dim=1).gather(1, target.unsqueeze(1)).squeeze(1)
    # log(1 - p) = log(-expm1(log p)); clamp keeps it finite when p -> 1.
    loss = -torch.log((-torch.expm1(logp)).clamp(min=1e-6))
    w = valid.to(loss.dtype)
    if weight is not None:
        w = w * weight.to(loss.device, loss.dtype)[target]
    return (loss * w).sum() / w.sum().clamp(min=1e-12)
