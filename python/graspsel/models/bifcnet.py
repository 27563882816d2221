"""BiFCNet and its ablation variants (RGB-only DeepLab V3+, RGB-D stacking), with builders."""

from __future__ import annotations

from typing import TypeVar

from torch import Tensor, nn

from graspsel.models._registry import register_model
from graspsel.models.decoder import DeepLabV3PlusDecoder
from graspsel.models.encoders import PathLike, ResNetEncoder, read_torchvision_weights
from graspsel.models.fusion import FractalCrossFusion, StackingFusion

FUSIONS = ("fcf", "stacking")


class BiFCNet(nn.Module):
    """Two ResNets (RGB, depth) fused after every stage, with a DeepLab V3+ decoder.

    After stage i both branches are fused into ``f_i`` and ``f_i`` is added back into both
    (bi-directional propagation). The decoder takes ``f_1`` as its low-level input and ``f_4``
    as its high-level input. ``fusion="fcf"`` is BiFCNet, ``fusion="stacking"`` the
    concatenation baseline with the same propagation.

    Args:
        backbone: ``resnet18``, ``resnet34``, ``resnet50`` or ``resnet101``.
        num_classes: number of output classes.
        depth_channels: 1 for raw depth, 3 for HHA.
        fusion: ``"fcf"`` or ``"stacking"``.
    """

    def __init__(
        self,
        *,
        backbone: str = "resnet101",
        num_classes: int = 4,
        depth_channels: int = 1,
        fusion: str = "fcf",
    ) -> None:
        super().__init__()
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {fusion!r}")
        if num_classes < 1:
            raise ValueError(f"num_classes must be positive, got {num_classes}")
        self.num_classes = num_classes
        self.depth_channels = depth_channels
        self.uses_depth = True
        self.rgb_encoder = ResNetEncoder(backbone, in_channels=3)
        self.depth_encoder = ResNetEncoder(backbone, in_channels=depth_channels)
        stage_channels = self.rgb_encoder.out_channels[1:]
        make = FractalCrossFusion if fusion == "fcf" else StackingFusion
        self.fusions = nn.ModuleList([make(c) for c in stage_channels])
        self.decoder = DeepLabV3PlusDecoder(stage_channels[0], stage_channels[-1], num_classes)

    def forward(self, rgb: Tensor, depth: Tensor) -> Tensor:
        r = self.rgb_encoder.stem(rgb)
        d = self.depth_encoder.stem(depth)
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
        return self.decoder(fused[0], fused[-1], rgb.shape[-2:])

    def load_encoder_weights(self, path: PathLike) -> None:
        """Initialise both encoders from a local torchvision ImageNet state dict.

        Args:
            path: the ``.pth`` file; the depth stem gets the RGB kernels summed over channels.
        """
        state_dict = read_torchvision_weights(path)
        self.rgb_encoder.load_torchvision_state_dict(state_dict)
        self.depth_encoder.load_torchvision_state_dict(state_dict)


class DeepLabV3PlusRGB(nn.Module):
    """The RGB-only baseline: one ResNet and the same DeepLab V3+ decoder.

    ``forward`` takes a depth argument and ignores it, so every variant is called alike.

    Args:
        backbone: ``resnet18``, ``resnet34``, ``resnet50`` or ``resnet101``.
        num_classes: number of output classes.
    """

    def __init__(self, *, backbone: str = "resnet101", num_classes: int = 4) -> None:
        super().__init__()
        if num_classes < 1:
            raise ValueError(f"num_classes must be positive, got {num_classes}")
        self.num_classes = num_classes
        self.depth_channels = 0
        self.uses_depth = False
        self.rgb_encoder = ResNetEncoder(backbone, in_channels=3)
        channels = self.rgb_encoder.out_channels
        self.decoder = DeepLabV3PlusDecoder(channels[1], channels[-1], num_classes)

    def forward(self, rgb: Tensor, depth: Tensor | None = None) -> Tensor:
        features = self.rgb_encoder(rgb)
        return self.decoder(features[1], features[-1], rgb.shape[-2:])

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


@register_model
def bifcnet(
    *,
    backbone: str = "resnet101",
    num_classes: int = 4,
    depth_channels: int = 1,
    weights_path: PathLike | None = None,
) -> BiFCNet:
    """BiFCNet: two ResNets fused by FCF after every stage, DeepLab V3+ decoder.

    Args:
        backbone: ResNet depth of both encoders (the paper uses ``resnet101``).
        num_classes: number of classes (4 for collars: background, outer, inner, cloth).
        depth_channels: 1 for raw depth, 3 for HHA.
        weights_path: a local torchvision ImageNet state dict for both encoders; nothing is
            downloaded, and without it the encoders start from random weights.
    """
    model = BiFCNet(
        backbone=backbone, num_classes=num_classes, depth_channels=depth_channels, fusion="fcf"
    )
    return _with_weights(model, weights_path)


@register_model
def stacking(
    *,
    backbone: str = "resnet101",
    num_classes: int = 4,
    depth_channels: int = 1,
    weights_path: PathLike | None = None,
) -> BiFCNet:
    """The RGB-D stacking ablation: BiFCNet with concatenation + 1x1 conv instead of FCF.

    Args:
        backbone: ResNet depth of both encoders.
        num_classes: number of classes.
        depth_channels: 1 for raw depth, 3 for HHA.
        weights_path: a local torchvision ImageNet state dict for both encoders.
    """
    model = BiFCNet(
        backbone=backbone,
        num_classes=num_classes,
        depth_channels=depth_channels,
        fusion="stacking",
    )
    return _with_weights(model, weights_path)


@register_model
def deeplabv3plus_rgb(
    *,
    backbone: str = "resnet101",
    num_classes: int = 4,
    weights_path: PathLike | None = None,
) -> DeepLabV3PlusRGB:
    """The RGB-only ablation: DeepLab V3+ on one ResNet.

    Args:
        backbone: ResNet depth of the encoder.
        num_classes: number of classes.
        weights_path: a local torchvision ImageNet state dict for the encoder.
    """
    model = DeepLabV3PlusRGB(backbone=backbone, num_classes=num_classes)
    return _with_weights(model, weights_path)
