"""The process models' registry: each final model class by the name used by ``fbtrack fit
--model`` and ``[estimate] model`` (:func:`register` decorates it; :mod:`fbtrack.estimate.models`
imports every model module, so each is registered on import)."""

from __future__ import annotations

from typing import Any

from fbtrack.errors import InputError
from fbtrack.estimate.models._base import AbstractProcessModel

__all__ = ["DEFAULT_MODEL", "get_model", "model_names", "register", "registry"]

#: The model of ``fbtrack fit`` when none is named: a firebrand in the tunnel.
DEFAULT_MODEL = "drag"

_REGISTRY: dict[str, type[AbstractProcessModel]] = {}


def register(cls: type[AbstractProcessModel]) -> type[AbstractProcessModel]:
    """Class decorator: make a final model selectable by its ``name``."""
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise ValueError(f"two process models are named {cls.name!r}")
    _REGISTRY[cls.name] = cls
    return cls


def registry() -> dict[str, type[AbstractProcessModel]]:
    """Name -> class of every registered model (a copy)."""
    return dict(_REGISTRY)


def model_names() -> tuple[str, ...]:
    """The registered models' names, the default first."""
    return tuple(sorted(_REGISTRY, key=lambda n: (n != DEFAULT_MODEL, n)))


def get_model(model: Any) -> type[AbstractProcessModel]:
    """The model class of ``model``: a registered name, a model class or an instance. An
    unknown name is an InputError naming the known ones."""
    if isinstance(model, AbstractProcessModel):
        return type(model)
    if isinstance(model, type) and issubclass(model, AbstractProcessModel):
        return model
    try:
        return _REGISTRY[model]
    except (KeyError, TypeError):
        raise InputError(f"unknown model {model!r}; the known models are "
                         f"{', '.join(model_names())}") from None
