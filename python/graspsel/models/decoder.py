"""The DeepLab V3+ decoder: ASPP on the high-level map, refinement with the low-level map."""

from __future__ import annotations

from typing import Sequence, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from graspsel.models.fusion import conv_bn_relu


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling: a 1x1 branch, three dilated 3x3 branches, image pooling.

    The image-pooling branch has no BatchNorm: its map is 1x1, so BatchNorm in training would
    see a single value per channel for a batch of one and fail; a bias takes its place.

    Args:
        in_channels: channels of the high-level feature map.
        out_channels: channels of every branch and of the output (256 in DeepLab V3+).
        rates: dilation rates of the 3x3 branches (6, 12, 18 at output stride 16).
        dropout: dropout after the projection, as in the DeepLab reference (keep 0.9).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int = 256,
        rates: Sequence[int] = (6, 12, 18),
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        branches = [conv_bn_relu(in_channels, out_channels, 1)]
        for rate in rates:
            branches.append(
                nn.Sequential(
                    nn.Conv2d(
                        in_channels, out_channels, 3, padding=rate, dilation=rate, bias=False
                    ),
                    nn.BatchNorm2d(out_channels),
                    nn.ReLU(inplace=True),
                )
            )
        self.branches = nn.ModuleList(branches)
        self.pooling = nn.Sequential(
            nn.AdaptiveAvgPool2d(1),
            nn.Conv2d(in_channels, out_channels, 1),
            nn.ReLU(inplace=True),
        )
        self.project = nn.Sequential(
            conv_bn_relu((len(rates) + 2) * out_channels, out_channels, 1),
            nn.Dropout(dropout),
        )

    def forward(self, x: Tensor) -> Tensor:
        outputs = [branch(x) for branch in self.branches]
        pooled = self.pooling(x)
        # expand, not interpolate: a 1x1 map upsampled bilinearly is a broadcast anyway.
        outputs.append(pooled.expand(-1, -1, x.shape[2], x.shape[3]))
        return self.project(torch.cat(outputs, dim=1))


DECODER_STRIDES = (4, 2, 1)


class DeepLabV3PlusDecoder(nn.Module):
    """DeepLab V3+: ASPP on the high-level map, 48-channel low-level projection, 3x3 refinement.

    ``forward(low, high, size, fine=None)`` returns class logits at ``size``, upsampled
    bilinearly, so the output matches any input size (750x750 is not a multiple of the output
    stride).

    With ``stride=2`` a third, finer step follows the DeepLab V3+ refinement: the stride-4 map
    is upsampled to the stride-2 ``fine`` map (the encoders' stems), ``fine`` projected to
    ``fine_project_channels``, and one 3x3 conv-BN-ReLU of ``fine_channels`` feeds the
    classifier. It exists for structures a few pixels wide (the collar's outer edge), which
    the stride-4 logits can only draw as a blurred ramp.

    With ``stride=1`` a residual full-resolution step follows the stride-2 one: the stride-2
    features, reduced to ``full_channels`` by a 1x1 convolution and upsampled, meet a 3x3
    convolution of the network's input (``full``: the normalised RGB and depth), and one 3x3
    conv-BN-ReLU and a 1x1 classifier add a correction to the upsampled stride-2 logits. The
    outer edge is 3-4 px wide at 480x640, so a one-pixel shift of its borders costs half its
    IoU; the stride-2 logits interpolated to full size cannot place a border between their
    2-px cells, the input image can. The correction's classifier starts at zero, so a
    stride-1 model initialised from a stride-2 checkpoint (``train.init_strict: false``)
    starts out computing exactly what the checkpoint computes.

    Args:
        low_channels: channels of the low-level (stride 4) map.
        high_channels: channels of the high-level (stride 16) map.
        num_classes: number of output classes.
        aspp_channels: width of ASPP and of the refinement convolutions (256).
        low_level_channels: width of the low-level projection (48).
        rates: ASPP dilation rates.
        stride: 4 (DeepLab V3+), 2 (the extra stride-2 step; needs ``fine_in_channels``) or 1
            (stride 2 and the full-resolution correction; needs ``full_in_channels`` too).
        fine_in_channels: channels of the stride-2 map given to ``forward`` as ``fine``.
        fine_project_channels: width of its projection (32).
        fine_channels: width of the stride-2 convolution (64).
        full_in_channels: channels of the full-resolution input given as ``full``.
        full_channels: width of the full-resolution step (16 from each side, 32 after).
    """

    def __init__(
        self,
        low_channels: int,
        high_channels: int,
        num_classes: int,
        *,
        aspp_channels: int = 256,
        low_level_channels: int = 48,
        rates: Sequence[int] = (6, 12, 18),
        stride: int = 4,
        fine_in_channels: int = 0,
        fine_project_channels: int = 32,
        fine_channels: int = 64,
        full_in_channels: int = 0,
        full_channels: int = 32,
    ) -> None:
        super().__init__()
        if stride not in DECODER_STRIDES:
            raise ValueError(f"decoder stride must be one of {DECODER_STRIDES}, got {stride}")
        if aspp_channels < 1:
            raise ValueError(f"decoder channels must be positive, got {aspp_channels}")
        if stride <= 2 and fine_in_channels < 1:
            raise ValueError(f"a stride-{stride} decoder needs fine_in_channels (the stem's "
                             "channels)")
        if stride == 1 and (full_in_channels < 1 or full_channels < 2):
            raise ValueError("a stride-1 decoder needs full_in_channels (the input's channels) "
                             f"and full_channels >= 2, got {full_in_channels}, {full_channels}")
        self.stride = stride
        self.aspp = ASPP(high_channels, aspp_channels, rates)
        self.low_project = conv_bn_relu(low_channels, low_level_channels, 1)
        # Two 3x3 convolutions, as in the DeepLab V3+ reference decoder.
        self.refine = nn.Sequential(
            conv_bn_relu(aspp_channels + low_level_channels, aspp_channels, 3),
            conv_bn_relu(aspp_channels, aspp_channels, 3),
        )
        head_channels = aspp_channels
        if stride <= 2:
            self.fine_project = conv_bn_relu(fine_in_channels, fine_project_channels, 1)
            self.fine_refine = conv_bn_relu(aspp_channels + fine_project_channels, fine_channels, 3)
            head_channels = fine_channels
        self.classifier = nn.Conv2d(head_channels, num_classes, 1)
        if stride == 1:
            half = full_channels // 2
            # Reduce before upsampling: a 3x3 convolution over 64 upsampled channels at full
            # size would cost as much as an encoder.
            self.full_reduce = conv_bn_relu(fine_channels, half, 1)
            self.full_project = conv_bn_relu(full_in_channels, full_channels - half, 3)
            self.full_refine = conv_bn_relu(full_channels, full_channels, 3)
            self.full_classifier = nn.Conv2d(full_channels, num_classes, 1)
            nn.init.zeros_(self.full_classifier.weight)
            nn.init.zeros_(self.full_classifier.bias)

    def forward(
        self,
        low: Tensor,
        high: Tensor,
        size: Tuple[int, int],
        fine: Tensor | None = None,
        full: Tensor | None = None,
    ) -> Tensor:
        low = self.low_project(low)
        high = F.interpolate(
            self.aspp(high), size=low.shape[-2:], mode="bilinear", align_corners=False
        )
        x = self.refine(torch.cat([high, low], dim=1))
        if self.stride <= 2:
            if fine is None:
                raise ValueError(f"a stride-{self.stride} decoder needs the stride-2 map (fine)")
            fine = self.fine_project(fine)
            x = F.interpolate(x, size=fine.shape[-2:], mode="bilinear", align_corners=False)
            x = self.fine_refine(torch.cat([x, fine], dim=1))
        logits = F.interpolate(self.classifier(x), size=size, mode="bilinear",
                               align_corners=False)
        if self.stride == 1:
            if full is None or tuple(full.shape[-2:]) != tuple(size):
                raise ValueError("a stride-1 decoder needs the full-resolution input (full) at "
                                 f"the output size {tuple(size)}")
            coarse = F.interpolate(self.full_reduce(x), size=size, mode="bilinear",
                                   align_corners=False)
            y = self.full_refine(torch.cat([coarse, self.full_project(full)], dim=1))
            logits = logits + self.full_classifier(y)
        return logits
