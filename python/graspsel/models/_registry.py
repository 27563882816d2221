"""The one registry of model builders: `register_model`, `create` and `list_models`."""

from __future__ import annotations

import inspect
from typing import Any, Callable, Dict, List, TypeVar

from torch import nn

Builder = TypeVar("Builder", bound=Callable[..., nn.Module])

_BUILDERS: Dict[str, Callable[..., nn.Module]] = {}


def register_model(fn: Builder | None = None, *, name: str | None = None) -> Any:
    """Register a keyword-only builder under ``name`` (default: the function's name).

    Usable bare (``@register_model``) or with a name (``@register_model(name="x")``).

    Args:
        fn: the builder; left out when the decorator is called with arguments.
        name: the registry name; a second builder under the same name is an error, because a
            silently replaced builder would make checkpoints load into the wrong model.
    """

    def decorate(builder: Builder) -> Builder:
        key = name or builder.__name__
        if key in _BUILDERS:
            raise ValueError(f"a model named {key!r} is already registered")
        _BUILDERS[key] = builder
        return builder

    return decorate(fn) if fn is not None else decorate


def create(name: str, **kwargs: Any) -> nn.Module:
    """Build the registered model ``name`` with the builder's keyword arguments.

    The model remembers how it was built: ``model.registry_name`` is ``name`` and
    ``model.registry_kwargs`` every builder argument **with its defaults filled in** (less
    ``weights_path``: the weights end up in the state dict). A checkpoint saved from these
    rebuilds the same model even if a builder's default changes later (the default backbone
    did once, from ResNet-101 to ResNet-18).

    Args:
        name: a name from :func:`list_models`.
        **kwargs: passed to the builder, e.g. ``backbone="resnet18", num_classes=4``.
    """
    try:
        builder = _BUILDERS[name]
    except KeyError:
        known = ", ".join(list_models()) or "(none)"
        raise ValueError(f"unknown model {name!r}; known models: {known}") from None
    try:
        bound = inspect.signature(builder).bind(**kwargs)
    except TypeError as exc:
        raise TypeError(f"model {name!r}: {exc}") from None
    bound.apply_defaults()
    model = builder(**kwargs)
    model.registry_name = name
    recorded: Dict[str, Any] = {}
    for key, value in bound.arguments.items():
        if bound.signature.parameters[key].kind is inspect.Parameter.VAR_KEYWORD:
            recorded.update(value)  # a builder taking **kwargs: what was passed through it
        else:
            recorded[key] = value
    recorded.pop("weights_path", None)
    model.registry_name = name
    model.registry_kwargs = recorded
    return model


def list_models() -> List[str]:
    """Names of the registered models, sorted."""
    return sorted(_BUILDERS)
