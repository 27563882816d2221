"""Optimiser parameter groups: weight decay on weights, none on normalisation layers and biases."""

from __future__ import annotations

from typing import Any, Dict, List

from torch import nn

# Layers whose affine parameters are scales and shifts of normalised activations: decaying them
# towards 0 shrinks the activations themselves rather than regularising a filter.
_NORM_TYPES = (
    nn.modules.batchnorm._BatchNorm,
    nn.GroupNorm,
    nn.LayerNorm,
    nn.modules.instancenorm._InstanceNorm,
    nn.LocalResponseNorm,
)


def param_groups(model: nn.Module, weight_decay: float) -> List[Dict[str, Any]]:
    """Split a model's trainable parameters into a decayed and an undecayed group.

    Convolution and linear weights get ``weight_decay``; every bias and every parameter of a
    normalisation layer (BatchNorm, SyncBatchNorm, GroupNorm, LayerNorm, InstanceNorm) gets 0.
    Frozen parameters (``requires_grad=False``) are left out; an empty group is left out too.
    The order is deterministic (``named_modules`` order), so an optimiser state dict saved from
    these groups loads back into groups built the same way.

    Args:
        model: the model to optimise.
        weight_decay: the decay of the first group (non-negative).

    Returns:
        ``[{"params": [...], "weight_decay": weight_decay}, {"params": [...],
        "weight_decay": 0.0}]``, to pass to ``torch.optim.SGD`` and friends.
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"model must be a torch.nn.Module, got {type(model).__name__}")
    if isinstance(weight_decay, bool) or not isinstance(weight_decay, (int, float)):
        raise TypeError(f"weight_decay must be a number, got {type(weight_decay).__name__}")
    if not weight_decay >= 0:
        raise ValueError(f"weight_decay must be non-negative, got {weight_decay}")
    decay: List[nn.Parameter] = []
    no_decay: List[nn.Parameter] = []
    seen = set()
    for module in model.modules():
        is_norm = isinstance(module, _NORM_TYPES)
        for name, param in module.named_parameters(recurse=False):
            if not param.requires_grad or id(param) in seen:
                continue
            seen.add(id(param))
            if is_norm or name == "bias" or param.ndim <= 1:
                no_decay.append(param)
            else:
                decay.append(param)
    groups = [
        {"params": decay, "weight_decay": float(weight_decay)},
        {"params": no_decay, "weight_decay": 0.0},
    ]
    return [g for g in groups if g["params"]]
