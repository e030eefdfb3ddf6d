"""The estimator's motion models, one final class per module, found by name.

Every model is an :class:`AbstractProcessModel` (equinox's abstract/final pattern, as optimistix's
solvers): it owns its state layout and names, its physical globals and their priors, its
acceleration and whitened process residual, its process-noise scales (their EM update, probes
and emcee groups), its starting states, what it reports beside the path (v_T, air speed) and what
it needs (a tunnel, a fan log). The registry below maps the name used by ``fbtrack fit --model``
and ``[estimate] model`` to the class.

**Adding a model is one file**: a module here (not starting with ``_``) defining a final subclass
of one of the families (:class:`AbstractWhiteNoiseModel`: position and velocity with white-noise
acceleration; :class:`AbstractTunnelDragModel`: a brand in the tunnel's air with Singer forcing
and a log v_T trend) or of :class:`AbstractProcessModel` itself, decorated with
:func:`register`. The package imports every such module, so the model is then selectable
everywhere (CLI choices, the experiment file, campaigns, MCMC, the report).
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import Any

from fbtrack.errors import InputError
from fbtrack.estimate.models._base import AbstractProcessModel
from fbtrack.estimate.models._tunnel_drag import AbstractTunnelDragModel
from fbtrack.estimate.models._white_noise import AbstractWhiteNoiseModel

__all__ = ["AbstractProcessModel", "AbstractWhiteNoiseModel", "AbstractTunnelDragModel",
           "register", "model_names", "get_model", "registry", "DEFAULT_MODEL"]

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


def _discover() -> None:
    for info in pkgutil.iter_modules(__path__):
        if not info.name.startswith("_"):
            importlib.import_module(f"{__name__}.{info.name}")


_discover()
