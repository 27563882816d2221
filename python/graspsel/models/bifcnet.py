"""BiFCNet and its ablation variants (RGB-only DeepLab V3+, RGB-D stacking), with builders."""

from __future__ import annotations

from typing import TypeVar

import torch
from torch import Tensor, nn

from graspsel.models._registry import register_model
from graspsel.models.decoder import DeepLabV3PlusDecoder
from graspsel.models.encoders import PathLike, make_encoder, read_torchvision_weights
from graspsel.models.fusion import FractalCrossFusion, StackingFusion

FUSIONS = ("fcf", "stacking")
DEFAULT_BACKBONE = "resnet18"


def _check_common(num_classes: int, depth_channels: int) -> None:
    if num_classes < 1:
        raise ValueError(f"num_classes must be positive, got {num_classes}")
    if depth_channels not in (1, 3):
        raise ValueError(f"depth_channels must be 1 (raw depth) or 3 (HHA), got {depth_channels}")


class BiFCNet(nn.Module):
    """Two encoders (RGB, depth) fused after every stage, with a DeepLab V3+ decoder.

    After stage i both branches are fused into ``f_i`` and ``f_i`` is added back into both
    (bi-directional propagation). The decoder takes ``f_1`` as its low-level input and ``f_4``
    as its high-level input (and, with ``decoder_stride=2``, both stems' outputs as its
    stride-2 input). ``fusion="fcf"`` is BiFCNet, ``fusion="stacking"`` the concatenation
    baseline with the same propagation.

    Args:
        backbone: ``resnet18`` (default), ``resnet34``, ``resnet50``, ``resnet101`` (the
            paper's) or ``mobilenet_v3_large``.
        num_classes: number of output classes.
        depth_channels: 1 for raw depth, 3 for HHA.
        fusion: ``"fcf"`` or ``"stacking"``.
        eps: the rescaling floor of the fractal processes (FCF only).
        decoder_channels: width of ASPP and the decoder's refinement (256 in DeepLab V3+).
        decoder_stride: 4 (DeepLab V3+), 2 (one more refinement step on the stems) or 1 (and a
            full-resolution correction from the input image).
    """

    def __init__(
        self,
        *,
        backbone: str = DEFAULT_BACKBONE,
        num_classes: int = 4,
        depth_channels: int = 1,
        fusion: str = "fcf",
        eps: float = 1e-2,
        decoder_channels: int = 256,
        decoder_stride: int = 4,
    ) -> None:
        super().__init__()
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {fusion!r}")
        _check_common(num_classes, depth_channels)
        self.num_classes = num_classes
        self.depth_channels = depth_channels
        self.uses_depth = True
        self.rgb_encoder = make_encoder(backbone, in_channels=3)
        self.depth_encoder = make_encoder(backbone, in_channels=depth_channels)
        channels = self.rgb_encoder.out_channels
        stage_channels = channels[1:]
        if fusion == "fcf":
            fusions = [FractalCrossFusion(c, eps=eps) for c in stage_channels]
        else:
            fusions = [StackingFusion(c) for c in stage_channels]
        self.fusions = nn.ModuleList(fusions)
        self.decoder = DeepLabV3PlusDecoder(
            stage_channels[0],
            stage_channels[-1],
            num_classes,
            aspp_channels=decoder_channels,
            stride=decoder_stride,
            fine_in_channels=2 * channels[0],
            full_in_channels=3 + depth_channels,
        )

    def forward(self, rgb: Tensor, depth: Tensor) -> Tensor:
        r = self.rgb_encoder.stem(rgb)
        d = self.depth_encoder.stem(depth)
        fine = torch.cat([r, d], dim=1) if self.decoder.stride <= 2 else None
        fused = []
        for rgb_stage, depth_stage, fuse in zip(
            self.rgb_encoder.stages, self.depth_encoder.stages, self.fusions
        ):
            r = rgb_stage(r)
            d = depth_stage(d)
            f = fuse(r, d)
            r = r + f
            d = d + f
            fused.append(f)
        full = torch.cat([rgb, depth], dim=1) if self.decoder.stride == 1 else None
        return self.decoder(fused[0], fused[-1], rgb.shape[-2:], fine, full)

    def load_encoder_weights(self, path: PathLike) -> None:
        """Initialise both encoders from a local torchvision ImageNet state dict.

        Args:
            path: the ``.pth`` file; the depth stem gets the RGB kernels summed over channels.
        """
        state_dict = read_torchvision_weights(path)
        self.rgb_encoder.load_torchvision_state_dict(state_dict)
        self.depth_encoder.load_torchvision_state_dict(state_dict)


class DeepLabV3PlusRGB(nn.Module):
    """The RGB-only baseline: one encoder and the same DeepLab V3+ decoder.

    ``forward`` takes a depth argument and ignores it, so every variant is called alike.

    Args:
        backbone: as for :class:`BiFCNet`.
        num_classes: number of output classes.
        decoder_channels: width of ASPP and the decoder's refinement.
        decoder_stride: 4, 2 (the stride-2 step takes the stem's output) or 1 (and the input).
    """

    def __init__(
        self,
        *,
        backbone: str = DEFAULT_BACKBONE,
        num_classes: int = 4,
        decoder_channels: int = 256,
        decoder_stride: int = 4,
    ) -> None:
        super().__init__()
        _check_common(num_classes, 1)
        self.num_classes = num_classes
        self.depth_channels = 0
        self.uses_depth = False
        self.rgb_encoder = make_encoder(backbone, in_channels=3)
        channels = self.rgb_encoder.out_channels
        self.decoder = DeepLabV3PlusDecoder(
            channels[1],
            channels[-1],
            num_classes,
            aspp_channels=decoder_channels,
            stride=decoder_stride,
            fine_in_channels=channels[0],
            full_in_channels=3,
        )

    def forward(self, rgb: Tensor, depth: Tensor | None = None) -> Tensor:
        features = self.rgb_encoder(rgb)
        fine = features[0] if self.decoder.stride <= 2 else None
        full = rgb if self.decoder.stride == 1 else None
        return self.decoder(features[1], features[-1], rgb.shape[-2:], fine, full)

    def load_encoder_weights(self, path: PathLike) -> None:
        """Initialise the encoder from a local torchvision ImageNet state dict.

        Args:
            path: the ``.pth`` file.
        """
        self.rgb_encoder.load_torchvision_state_dict(read_torchvision_weights(path))


_M = TypeVar("_M", BiFCNet, DeepLabV3PlusRGB)


def _with_weights(model: _M, weights_path: PathLike | None) -> _M:
    """The builders' shared last step: ImageNet encoder weights from a local file, if given."""
    if weights_path is not None:
        model.load_encoder_weights(weights_path)
    return model


# The builders share one keyword set (so a training config can switch variants by name alone):
# backbone, num_classes, depth_channels, eps, decoder_channels, decoder_stride, weights_path.
# A variant ignores what it has no use for (deeplabv3plus_rgb: depth_channels, eps; stacking:
# eps), after checking it is a valid value.


@register_model
def bifcnet(
    *,
    backbone: str = DEFAULT_BACKBONE,
    num_classes: int = 4,
    depth_channels: int = 1,
    eps: float = 1e-2,
    decoder_channels: int = 256,
    decoder_stride: int = 4,
    weights_path: PathLike | None = None,
) -> BiFCNet:
    """BiFCNet: two encoders fused by FCF after every stage, DeepLab V3+ decoder.

    Args:
        backbone: encoder of both branches: ``resnet18`` (default), ``resnet34``,
            ``resnet50``, ``resnet101`` (the paper's) or ``mobilenet_v3_large``.
        num_classes: number of classes (4 for collars: background, outer, inner, cloth).
        depth_channels: 1 for raw depth, 3 for HHA.
        eps: the rescaling floor of the fractal processes (``FractalProcess``).
        decoder_channels: width of ASPP and the decoder's refinement convolutions.
        decoder_stride: 4 (DeepLab V3+), 2 (an extra refinement on the stems' outputs) or 1
            (and a full-resolution correction from the input image).
        weights_path: a local torchvision ImageNet state dict for both encoders; nothing is
            downloaded, and without it the encoders start from random weights.
    """
    model = BiFCNet(
        backbone=backbone,
        num_classes=num_classes,
        depth_channels=depth_channels,
        fusion="fcf",
        eps=eps,
        decoder_channels=decoder_channels,
        decoder_stride=decoder_stride,
    )
    return _with_weights(model, weights_path)


@register_model
def stacking(
    *,
    backbone: str = DEFAULT_BACKBONE,
    num_classes: int = 4,
    depth_channels: int = 1,
    eps: float = 1e-2,
    decoder_channels: int = 256,
    decoder_stride: int = 4,
    weights_path: PathLike | None = None,
) -> BiFCNet:
    """The RGB-D stacking ablation: BiFCNet with concatenation + 1x1 conv instead of FCF.

    Args:
        backbone: encoder of both branches.
        num_classes: number of classes.
        depth_channels: 1 for raw depth, 3 for HHA.
        eps: accepted for a common keyword set and checked; stacking has no fractal process.
        decoder_channels: width of ASPP and the decoder's refinement convolutions.
        decoder_stride: 4, 2 or 1.
        weights_path: a local torchvision ImageNet state dict for both encoders.
    """
    if not eps > 0:
        raise ValueError(f"eps must be positive, got {eps}")
    model = BiFCNet(
        backbone=backbone,
        num_classes=num_classes,
        depth_channels=depth_channels,
        fusion="stacking",
        decoder_channels=decoder_channels,
        decoder_stride=decoder_stride,
    )
    return _with_weights(model, weights_path)


@register_model
def deeplabv3plus_rgb(
    *,
    backbone: str = DEFAULT_BACKBONE,
    num_classes: int = 4,
    depth_channels: int = 1,
    eps: float = 1e-2,
    decoder_channels: int = 256,
    decoder_stride: int = 4,
    weights_path: PathLike | None = None,
) -> DeepLabV3PlusRGB:
    """The RGB-only ablation: DeepLab V3+ on one encoder.

    Args:
        backbone: encoder.
        num_classes: number of classes.
        depth_channels: accepted for a common keyword set and checked (1 or 3); unused.
        eps: accepted for a common keyword set and checked; unused.
        decoder_channels: width of ASPP and the decoder's refinement convolutions.
        decoder_stride: 4, 2 or 1.
        weights_path: a local torchvision ImageNet state dict for the encoder.
    """
    _check_common(num_classes, depth_channels)
    if not eps > 0:
        raise ValueError(f"eps must be positive, got {eps}")
    model = DeepLabV3PlusRGB(
        backbone=backbone,
        num_classes=num_classes,
        decoder_channels=decoder_channels,
        decoder_stride=decoder_stride,
    )
    return _with_weights(model, weights_path)
