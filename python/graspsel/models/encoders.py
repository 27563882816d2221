"""Image encoders (ResNet, MobileNetV3) returning the stem and four stage features, stride 16."""

from __future__ import annotations

import os
from collections import OrderedDict
from typing import Callable, Dict, List, Mapping, Tuple, Union, cast

import torch
from torch import Tensor, nn
from torchvision.models import mobilenetv3, resnet


def _resnet18_slim(*, weights: None = None) -> resnet.ResNet:
    """ResNet-18 at half width (32, 64, 128, 256 channels): a quarter of its parameters and
    multiply-adds, for CPU training and a shippable file. There are no ImageNet weights for
    it; it is built with torchvision's blocks and torchvision's initialisation.
    """
    net = resnet.ResNet(resnet.BasicBlock, [2, 2, 2, 2])
    net.inplanes = 32
    net.conv1 = nn.Conv2d(3, 32, kernel_size=7, stride=2, padding=3, bias=False)
    net.bn1 = nn.BatchNorm2d(32)
    net.layer1 = net._make_layer(resnet.BasicBlock, 32, 2)
    net.layer2 = net._make_layer(resnet.BasicBlock, 64, 2, stride=2)
    net.layer3 = net._make_layer(resnet.BasicBlock, 128, 2, stride=2)
    net.layer4 = net._make_layer(resnet.BasicBlock, 256, 2, stride=2)
    net.fc = nn.Linear(256, 1000)
    for module in net.modules():
        if isinstance(module, nn.Conv2d):
            nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(module, nn.BatchNorm2d):
            nn.init.ones_(module.weight)
            nn.init.zeros_(module.bias)
    return net


# backbone name -> (torchvision constructor, channels of stem and stages 1..4, bottleneck?)
_BACKBONES: Dict[str, Tuple[Callable[..., resnet.ResNet], Tuple[int, ...], bool]] = {
    "resnet18_slim": (_resnet18_slim, (32, 32, 64, 128, 256), False),
    "resnet18": (resnet.resnet18, (64, 64, 128, 256, 512), False),
    "resnet34": (resnet.resnet34, (64, 64, 128, 256, 512), False),
    "resnet50": (resnet.resnet50, (64, 256, 512, 1024, 2048), True),
    "resnet101": (resnet.resnet101, (64, 256, 512, 1024, 2048), True),
}

# MobileNetV3-Large (torchvision, dilated): its ``features`` cut into stem and four stages.
# Ranges of ``features`` indices; the final 1x1 conv to 960 channels (index 16) is left out,
# so stage 4 ends with the 160-channel inverted residuals and FCF stays small there.
_MOBILENET_GROUPS: Tuple[Tuple[int, int], ...] = ((0, 2), (2, 4), (4, 7), (7, 13), (13, 16))
_MOBILENET_CHANNELS: Tuple[int, ...] = (16, 24, 40, 112, 160)

BACKBONES: Tuple[str, ...] = (*_BACKBONES, "mobilenet_v3_large")

PathLike = Union[str, "os.PathLike[str]"]


def _dilate_basic_stage(stage: nn.Sequential, dilation: int = 2) -> None:
    """Turn a strided BasicBlock stage into a dilated one, in place.

    torchvision's ``replace_stride_with_dilation`` refuses BasicBlock (ResNet-18/34), so this
    reproduces what it does for Bottleneck: the first block loses its stride (and so does its
    shortcut) but keeps dilation 1; every later block's 3x3 convolutions get the dilation. The
    weights keep their shapes, so ImageNet state dicts still load.
    """
    blocks = [cast(resnet.BasicBlock, block) for block in stage]
    first = blocks[0]
    first.conv1.stride = (1, 1)
    first.stride = 1
    if first.downsample is not None:
        cast(nn.Conv2d, first.downsample[0]).stride = (1, 1)
    for block in blocks[1:]:
        for conv in (block.conv1, block.conv2):
            conv.dilation = (dilation, dilation)
            conv.padding = (dilation, dilation)


class _StagedEncoder(nn.Module):
    """A stem and a ModuleList of stages; ``forward`` returns every stage's output, stem first,
    which is the list the decoders and the two-branch models take."""

    stem: nn.Module
    stages: nn.ModuleList

    def forward(self, x: Tensor) -> List[Tensor]:
        features = [self.stem(x)]
        for stage in self.stages:
            features.append(stage(features[-1]))
        return features


class ResNetEncoder(_StagedEncoder):
    """A torchvision ResNet cut into a stem and four stages, the last one dilated.

    ``forward`` returns ``[stem, stage1, stage2, stage3, stage4]`` at strides 2, 4, 8, 16, 16;
    ``out_channels`` declares their channel counts. ``stem`` and ``stages`` are public so that a
    two-branch model can step both encoders stage by stage and fuse in between.

    Args:
        backbone: one of :data:`BACKBONES`.
        in_channels: channels of the input image: 3 for RGB or HHA, 1 for raw depth.
    """

    def __init__(self, backbone: str = "resnet18", *, in_channels: int = 3) -> None:
        super().__init__()
        if backbone not in _BACKBONES:
            raise ValueError(f"unknown backbone {backbone!r}; known: {', '.join(BACKBONES)}")
        if in_channels not in (1, 3):
            raise ValueError(f"in_channels must be 1 or 3, got {in_channels}")
        make, channels, bottleneck = _BACKBONES[backbone]
        # weights=None: nothing is ever downloaded; pretrained weights come from weights_path.
        if bottleneck:
            net = make(weights=None, replace_stride_with_dilation=[False, False, True])
        else:
            net = make(weights=None)
            _dilate_basic_stage(net.layer4)
        if in_channels != 3:
            net.conv1 = nn.Conv2d(
                in_channels, channels[0], kernel_size=7, stride=2, padding=3, bias=False
            )
            # The same initialisation torchvision gives its own convolutions.
            nn.init.kaiming_normal_(net.conv1.weight, mode="fan_out", nonlinearity="relu")
        self.backbone = backbone
        self.in_channels = in_channels
        self.out_channels: Tuple[int, ...] = channels
        self.output_stride = 16
        self.stem = nn.Sequential(OrderedDict(conv1=net.conv1, bn1=net.bn1, relu=net.relu))
        self.stages = nn.ModuleList(
            [
                nn.Sequential(OrderedDict(maxpool=net.maxpool, layer1=net.layer1)),
                net.layer2,
                net.layer3,
                net.layer4,
            ]
        )

    def load_torchvision_state_dict(self, state_dict: Mapping[str, Tensor]) -> None:
        """Load a torchvision ResNet state dict (``fc.*`` is ignored).

        A 3-channel ``conv1`` kernel loaded into a 1-channel stem is summed over its input
        channels, so a grey image (the same value in R, G and B) gives the same response.

        Args:
            state_dict: keys as torchvision names them (``conv1.weight``, ``layer1.0...``).
        """
        mapped: Dict[str, Tensor] = {}
        unexpected = []
        for key, value in state_dict.items():
            head, _, rest = key.partition(".")
            if head == "fc":
                continue
            if head in ("conv1", "bn1"):
                new_key = f"stem.{key}"
            elif head == "layer1":
                new_key = f"stages.0.{key}"
            elif head in ("layer2", "layer3", "layer4"):
                new_key = f"stages.{int(head[-1]) - 1}.{rest}"
            else:
                unexpected.append(key)
                continue
            if key == "conv1.weight":
                value = _stem_kernel(key, value, self.in_channels)
            mapped[new_key] = value
        _load_mapped(self, mapped, unexpected, "ResNet", self.backbone)


def _stem_kernel(key: str, value: Tensor, in_channels: int) -> Tensor:
    """A torchvision first-layer kernel for a stem with ``in_channels`` inputs: summed over
    its RGB inputs for a 1-channel (depth) stem, so a grey image gives the same response."""
    if value.shape[1] == in_channels:
        return value
    if in_channels == 1 and value.shape[1] == 3:
        return value.sum(dim=1, keepdim=True)
    raise ValueError(
        f"{key} has {value.shape[1]} input channels; cannot initialise a {in_channels}-channel "
        "stem from it"
    )


def _load_mapped(
    module: nn.Module, mapped: Dict[str, Tensor], unexpected: List[str], family: str, name: str
) -> None:
    """Load renamed torchvision weights strictly, with errors that say what did not fit."""
    if unexpected:
        raise ValueError(
            f"not a torchvision {family} state dict: unexpected keys {unexpected[:5]}"
        )
    try:
        module.load_state_dict(mapped, strict=True)
    except RuntimeError as exc:
        raise ValueError(f"the state dict does not fit a {name} encoder: {exc}") from None


def read_torchvision_weights(path: PathLike) -> Dict[str, Tensor]:
    """Read a local torchvision ImageNet state dict (e.g. ``resnet101-cd907fc2.pth``).

    Loaded with ``weights_only=True``: a weights file is data, it must not run code.

    Args:
        path: the ``.pth`` file; a dict with a ``"state_dict"`` entry is accepted too.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"weights_path {os.fspath(path)!r} is not a file")
    data = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(data, dict) and isinstance(data.get("state_dict"), dict):
        data = data["state_dict"]
    if not isinstance(data, dict) or not all(
        isinstance(k, str) and isinstance(v, Tensor) for k, v in data.items()
    ):
        raise ValueError(f"weights_path {os.fspath(path)!r} does not hold a state dict")
    return data


class MobileNetV3Encoder(_StagedEncoder):
    """torchvision's MobileNetV3-Large (dilated, output stride 16) as a stem and four stages.

    The same interface as :class:`ResNetEncoder`: ``forward`` returns ``[stem, stage1..4]`` at
    strides 2, 4, 8, 16, 16 with ``out_channels = (16, 24, 40, 112, 160)``. The last stage is
    torchvision's own dilated variant (``dilated=True``, as its DeepLab V3 uses); the final
    1x1 convolution to 960 channels is dropped, because the fusion and ASPP after it would
    cost more than the whole encoder. About 3.0 M parameters against ResNet-18's 11.2 M.

    Args:
        in_channels: 3 for RGB or HHA, 1 for raw depth.
    """

    def __init__(self, *, in_channels: int = 3) -> None:
        super().__init__()
        if in_channels not in (1, 3):
            raise ValueError(f"in_channels must be 1 or 3, got {in_channels}")
        net = mobilenetv3.mobilenet_v3_large(weights=None, dilated=True)
        features = net.features
        if in_channels != 3:
            old = cast(nn.Conv2d, features[0][0])
            conv = nn.Conv2d(in_channels, old.out_channels, 3, stride=2, padding=1, bias=False)
            nn.init.kaiming_normal_(conv.weight, mode="fan_out")
            features[0][0] = conv
        self.backbone = "mobilenet_v3_large"
        self.in_channels = in_channels
        self.out_channels: Tuple[int, ...] = _MOBILENET_CHANNELS
        self.output_stride = 16
        # Children keep their torchvision index as their name, so ImageNet keys map 1:1.
        groups = [
            nn.Sequential(OrderedDict((str(i), features[i]) for i in range(lo, hi)))
            for lo, hi in _MOBILENET_GROUPS
        ]
        self.stem = groups[0]
        self.stages = nn.ModuleList(groups[1:])

    def load_torchvision_state_dict(self, state_dict: Mapping[str, Tensor]) -> None:
        """Load a torchvision MobileNetV3-Large state dict (``classifier.*``, ``features.16``
        are ignored); a 3-channel first kernel loaded into a 1-channel stem is summed.

        Args:
            state_dict: keys as torchvision names them (``features.0.0.weight``...).
        """
        mapped: Dict[str, Tensor] = {}
        unexpected = []
        for key, value in state_dict.items():
            head, _, rest = key.partition(".")
            if head == "classifier":
                continue
            index_text, _, tail = rest.partition(".")
            if head != "features" or not index_text.isdigit():
                unexpected.append(key)
                continue
            index = int(index_text)
            groups = [g for g, (lo, hi) in enumerate(_MOBILENET_GROUPS) if lo <= index < hi]
            if not groups:
                continue  # features.16, the dropped 960-channel convolution
            prefix = "stem" if groups[0] == 0 else f"stages.{groups[0] - 1}"
            if key == "features.0.0.weight":
                value = _stem_kernel(key, value, self.in_channels)
            mapped[f"{prefix}.{index}.{tail}"] = value
        _load_mapped(self, mapped, unexpected, "MobileNetV3", "mobilenet_v3_large")


Encoder = Union[ResNetEncoder, MobileNetV3Encoder]


def make_encoder(backbone: str, *, in_channels: int = 3) -> Encoder:
    """The encoder for a backbone name from :data:`BACKBONES`.

    Args:
        backbone: ``resnet18``/``34``/``50``/``101`` or ``mobilenet_v3_large``.
        in_channels: 3 for RGB or HHA, 1 for raw depth.
    """
    if backbone == "mobilenet_v3_large":
        return MobileNetV3Encoder(in_channels=in_channels)
    return ResNetEncoder(backbone, in_channels=in_channels)
