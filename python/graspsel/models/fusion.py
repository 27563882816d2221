"""RGB-D fusion modules: the fractal process (FP), fractal cross fusion (FCF) and stacking."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Box sizes r = 1..6 of the fractal process (paper §III-A, after FENet).
MAX_BOX_SIZE = 6


def conv_bn_relu(in_channels: int, out_channels: int, kernel_size: int = 1) -> nn.Sequential:
    """Convolution (no bias: the BatchNorm has one), BatchNorm, ReLU, with "same" padding."""
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, kernel_size, padding=kernel_size // 2, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


def gaussian_box_filters(max_size: int = MAX_BOX_SIZE) -> Tensor:
    """The fixed filter bank of the fractal process, shape ``(max_size, 1, K, K)``.

    Filter ``r - 1`` is the normalised r x r Gaussian (sigma r/2) times r², so that it sums
    to r², the "mass" of an r x r box of ones. The filters share one odd K x K window
    (K = 2 * (max_size // 2) + 1, 7 for six sizes) so that a single convolution with symmetric
    padding K // 2 gives every filter its own "same" padding: an even-sized filter sits so that
    its extra column and row fall on the right and bottom of the output pixel. Symmetric
    padding also keeps the ONNX graph free of a separate Pad node.

    Args:
        max_size: the largest box size; filters are made for r = 1..max_size.
    """
    half = max_size // 2
    window = 2 * half + 1
    bank = torch.zeros(max_size, 1, window, window, dtype=torch.float64)
    for r in range(1, max_size + 1):
        sigma = r / 2.0
        t = torch.arange(r, dtype=torch.float64) - (r - 1) / 2.0
        g = torch.exp(-(t**2) / (2.0 * sigma**2))
        kernel = torch.outer(g, g)
        kernel = kernel / kernel.sum() * r**2
        # "same" padding puts (r - 1) // 2 pixels before the output pixel, r // 2 after.
        offset = half - (r - 1) // 2
        bank[r - 1, 0, offset : offset + r, offset : offset + r] = kernel
    return bank.float()


def slope_weights(max_size: int = MAX_BOX_SIZE) -> Tensor:
    """Least-squares slope weights ``w_r = (Y_r - Ȳ) / Σ (Y_r - Ȳ)²`` with ``Y_r = log2 r``.

    Because ``Σ_r (Y_r - Ȳ) = 0``, the slope ``Σ (X_r - X̄)(Y_r - Ȳ) / Σ (Y_r - Ȳ)²`` of
    paper eq. 3 equals ``Σ_r w_r X_r``: the X̄ term drops out and the slope is a fixed linear
    combination of the six log maps.

    Args:
        max_size: the largest box size.
    """
    y = torch.log2(torch.arange(1, max_size + 1, dtype=torch.float64))
    centred = y - y.mean()
    return centred / (centred**2).sum()


class FractalProcess(nn.Module):
    """The fractal process: a local fractal-dimension estimate per channel, then BatchNorm.

    Each channel is processed on its own with the same fixed filters: it is rescaled to
    ``[0, value_range]``, filtered by the six Gaussian boxes, and the least-squares slope of
    ``log2(ReLU(mass_r) + 1)`` over ``log2 r`` is taken at every pixel.

    FENet rescales with the minimum and maximum of the whole batch, which makes a sample's
    output depend on the other samples in its batch. Here each (sample, channel) map is
    rescaled with its own minimum and maximum, so inference on one image gives the same
    result as inference on a batch; a constant map (max = min) becomes all zeros.

    Args:
        channels: number of channels (the paper's n = 3).
        value_range: the top of the rescaled range. 255 puts features on the scale of 8-bit
            intensities, where box-counting on images is defined and where the ``+ 1`` inside
            the logarithm matters only for the darkest pixels.
        eps: the smallest max - min divided by. FP's inputs are BatchNorm/ReLU features of
            order 1, and a map spanning less than 1 % of that is all but flat: stretching it to
            the full range would turn float rounding into "texture" and multiply gradients by
            up to 255 / range. With ``eps = 1e-2`` the gain is at most 255 / eps, and a
            constant map still becomes all zeros.
    """

    box_filters: Tensor
    slope_kernel: Tensor

    def __init__(self, channels: int = 3, *, value_range: float = 255.0, eps: float = 1e-2):
        super().__init__()
        self.channels = channels
        self.value_range = value_range
        self.eps = eps
        bank = gaussian_box_filters(MAX_BOX_SIZE)
        # One grouped convolution computes all six masses of all channels at once.
        self.register_buffer("box_filters", bank.repeat(channels, 1, 1, 1), persistent=False)
        # log2(m + 1) = log1p(m) / ln 2: fold 1/ln 2 into the weights, log1p is more precise.
        weights = slope_weights(MAX_BOX_SIZE) / math.log(2.0)
        self.register_buffer(
            "slope_kernel",
            weights.float().view(1, MAX_BOX_SIZE, 1, 1).repeat(channels, 1, 1, 1),
            persistent=False,
        )
        self.bn = nn.BatchNorm2d(channels)

    def rescale(self, x: Tensor) -> Tensor:
        """Map every (sample, channel) of ``x`` linearly onto ``[0, value_range]``.

        A map spanning less than ``eps`` is stretched by ``value_range / eps`` only.
        """
        flat = x.flatten(2)
        low = flat.amin(dim=2, keepdim=True).unsqueeze(-1)
        high = flat.amax(dim=2, keepdim=True).unsqueeze(-1)
        return (x - low) / (high - low).clamp_min(self.eps) * self.value_range

    def slope(self, x: Tensor) -> Tensor:
        """The least-squares slope of log-mass over log-scale at every pixel of ``x``.

        No rescaling and no BatchNorm: this is paper eq. 1-3 on ``x`` as given.
        """
        padding = self.box_filters.shape[-1] // 2
        mass = F.conv2d(x, self.box_filters, padding=padding, groups=self.channels)
        log_mass = torch.log1p(torch.relu(mass))
        return F.conv2d(log_mass, self.slope_kernel, groups=self.channels)

    def forward(self, x: Tensor) -> Tensor:
        return self.bn(self.slope(self.rescale(x)))


class FractalCrossFusion(nn.Module):
    """FCF: fuse stage features R and D into one map with C channels (SPEC §4).

    Cross-fusion path: ``r0, d0`` are R and D projected to ``n`` channels; ``r1 = FP(r0)``,
    ``d1 = FP(d0)``; each modality then takes in the other's fractal map,
    ``r2 = FP(r0 + d1)``, ``d2 = FP(d0 + r1)``; ``F_u = concat(R, D, r2, d2)``. Channel-weight
    path: an MLP on ``concat(GAP(R), GAP(D))`` and a sigmoid give one weight per channel of
    ``F_u``. Output: ``ReLU(BN(Conv1x1(F_u * W_f)))``. With the fractal channels and the
    weights removed this is exactly :class:`StackingFusion`, so the ablation measures what
    FCF adds. The four FP applications are separate modules: each sees differently
    distributed input and so gets its own BatchNorm.

    Args:
        channels: channels C of each input and of the output.
        fractal_channels: the paper's n (3).
        reduction: the MLP's hidden width is ``2C / reduction`` (at least 1).
        eps: the rescaling floor of the four fractal processes (:class:`FractalProcess`).
    """

    def __init__(
        self,
        channels: int,
        *,
        fractal_channels: int = 3,
        reduction: int = 16,
        eps: float = 1e-2,
    ) -> None:
        super().__init__()
        if not eps > 0:
            raise ValueError(f"eps must be positive, got {eps}")
        n = fractal_channels
        fused = 2 * channels + 2 * n
        self.project_rgb = conv_bn_relu(channels, n)
        self.project_depth = conv_bn_relu(channels, n)
        self.fp_rgb = FractalProcess(n, eps=eps)
        self.fp_depth = FractalProcess(n, eps=eps)
        self.fp_rgb_cross = FractalProcess(n, eps=eps)
        self.fp_depth_cross = FractalProcess(n, eps=eps)
        hidden = max(1, 2 * channels // reduction)
        self.channel_mlp = nn.Sequential(
            nn.Linear(2 * channels, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, fused),
        )
        self.fuse = conv_bn_relu(fused, channels)

    def forward(self, rgb: Tensor, depth: Tensor) -> Tensor:
        r0 = self.project_rgb(rgb)
        d0 = self.project_depth(depth)
        r1 = self.fp_rgb(r0)
        d1 = self.fp_depth(d0)
        r2 = self.fp_rgb_cross(r0 + d1)
        d2 = self.fp_depth_cross(d0 + r1)
        fused = torch.cat([rgb, depth, r2, d2], dim=1)
        pooled = torch.cat([rgb.mean(dim=(2, 3)), depth.mean(dim=(2, 3))], dim=1)
        weights = torch.sigmoid(self.channel_mlp(pooled))
        return self.fuse(fused * weights[:, :, None, None])


class StackingFusion(nn.Module):
    """The stacking baseline: ``ReLU(BN(Conv1x1(concat(R, D))))`` back to C channels.

    Args:
        channels: channels C of each input and of the output.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.fuse = conv_bn_relu(2 * channels, channels)

    def forward(self, rgb: Tensor, depth: Tensor) -> Tensor:
        return self.fuse(torch.cat([rgb, depth], dim=1))
