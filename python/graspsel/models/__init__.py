"""Segmentation models (BiFCNet and its ablation variants) and the Table V grasp-regression
baseline, built by name from one registry."""

from graspsel.models._registry import create, list_models, register_model
from graspsel.models.bifcnet import (
    BiFCNet,
    DeepLabV3PlusRGB,
    bifcnet,
    deeplabv3plus_rgb,
    stacking,
)
from graspsel.models.encoders import BACKBONES, MobileNetV3Encoder, ResNetEncoder, make_encoder
from graspsel.models.params import param_groups
from graspsel.models.regressor import grasp_regressor  # registers it: one list on any import order
from graspsel.models.shipping import shipping_state_dict, write_shipping_checkpoint

__all__ = [
    "BACKBONES",
    "BiFCNet",
    "DeepLabV3PlusRGB",
    "MobileNetV3Encoder",
    "ResNetEncoder",
    "bifcnet",
    "create",
    "deeplabv3plus_rgb",
    "grasp_regressor",
    "list_models",
    "make_encoder",
    "param_groups",
    "register_model",
    "shipping_state_dict",
    "stacking",
    "write_shipping_checkpoint",
]
