"""ResNet encoders that return the stem and the four stage features, at output stride 16."""

from __future__ import annotations

import os
from collections import OrderedDict
from typing import Callable, Dict, List, Mapping, Tuple, Union, cast

import torch
from torch import Tensor, nn
from torchvision.models import resnet

# backbone name -> (torchvision constructor, channels of stem and stages 1..4, bottleneck?)
_BACKBONES: Dict[str, Tuple[Callable[..., resnet.ResNet], Tuple[int, ...], bool]] = {
    "resnet18": (resnet.resnet18, (64, 64, 128, 256, 512), False),
    "resnet34": (resnet.resnet34, (64, 64, 128, 256, 512), False),
    "resnet50": (resnet.resnet50, (64, 256, 512, 1024, 2048), True),
    "resnet101": (resnet.resnet101, (64, 256, 512, 1024, 2048), True),
}

BACKBONES: Tuple[str, ...] = tuple(_BACKBONES)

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


class ResNetEncoder(nn.Module):
    """A torchvision ResNet cut into a stem and four stages, the last one dilated.

    ``forward`` returns ``[stem, stage1, stage2, stage3, stage4]`` at strides 2, 4, 8, 16, 16;
    ``out_channels`` declares their channel counts. ``stem`` and ``stages`` are public so that a
    two-branch model can step both encoders stage by stage and fuse in between.

    Args:
        backbone: one of :data:`BACKBONES`.
        in_channels: channels of the input image: 3 for RGB or HHA, 1 for raw depth.
    """

    def __init__(self, backbone: str = "resnet101", *, in_channels: int = 3) -> None:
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
            net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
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

    def forward(self, x: Tensor) -> List[Tensor]:
        features = [self.stem(x)]
        for stage in self.stages:
            features.append(stage(features[-1]))
        return features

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
            if key == "conv1.weight" and value.shape[1] != self.in_channels:
                if self.in_channels == 1 and value.shape[1] == 3:
                    value = value.sum(dim=1, keepdim=True)
                else:
                    raise ValueError(
                        f"conv1.weight has {value.shape[1]} input channels; cannot initialise "
                        f"a {self.in_channels}-channel stem from it"
                    )
            mapped[new_key] = value
        if unexpected:
            raise ValueError(
                f"not a torchvision ResNet state dict: unexpected keys {unexpected[:5]}"
            )
        try:
            self.load_state_dict(mapped, strict=True)
        except RuntimeError as exc:
            raise ValueError(
                f"the state dict does not fit a {self.backbone} encoder: {exc}"
            ) from None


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
