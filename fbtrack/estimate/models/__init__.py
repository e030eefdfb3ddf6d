"""The estimator's motion models, one final class per module, found by name.

Every model is an :class:`AbstractProcessModel` (equinox's abstract/final pattern, as optimistix's
solvers): it owns its state layout and names, its physical globals and their priors, its
acceleration and whitened process residual, its process-noise scales (their EM update, probes
and emcee groups), its starting states, what it reports beside the path (v_T, air speed) and what
it needs (a tunnel, a fan log). The registry (:mod:`._registry`) maps the name used by ``fbtrack fit
--model`` and ``[estimate] model`` to the class.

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

from fbtrack.estimate.models._base import AbstractProcessModel
from fbtrack.estimate.models._registry import (
    DEFAULT_MODEL,
    get_model,
    model_names,
    register,
    registry,
)
from fbtrack.estimate.models._tunnel_drag import AbstractTunnelDragModel
from fbtrack.estimate.models._white_noise import AbstractWhiteNoiseModel

__all__ = ["AbstractProcessModel", "AbstractWhiteNoiseModel", "AbstractTunnelDragModel",
           "register", "model_names", "get_model", "registry", "DEFAULT_MODEL"]


def _discover() -> None:
    """Import every model module here (not starting with ``_``): each registers its class."""
    for info in pkgutil.iter_modules(__path__):
        if not info.name.startswith("_"):
            importlib.import_module(f"{__name__}.{info.name}")


_discover()
