"""fbtrack: 3D trajectories, velocities, terminal velocity and combustion phases of burning
firebrands in a vertical wind tunnel, from three synchronised videos, with honest uncertainty.

Frame and units: SI inside (m, s, rad); the tunnel frame has its origin at the centre of the
screen at the base of the working section, z up along the flow, x to the right as the front camera
sees it, y away from the front camera (docs/conventions.md).

In a notebook: ``fbtrack.Experiment.load("path/to/experiment.toml")`` (:mod:`fbtrack.api`).
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version
from typing import TYPE_CHECKING, Any

from fbtrack.errors import EstimationError, FbtrackError, InputError

try:  # the one version is pyproject's, read from the installed metadata
    __version__ = _version("fbtrack")
except PackageNotFoundError:  # a source tree on sys.path that was never installed
    __version__ = "0+unknown"

# Public names -> the module that defines them, imported on first use: `import fbtrack` stays
# light (no numpy, pandas or jax; jax's x64 switch is left alone) until a name is asked for.
_LAZY = {
    "Campaign": "fbtrack.campaign",
    "Experiment": "fbtrack.api",
    "Rig": "fbtrack.models",
    "Sample": "fbtrack.models",
    "load_rig": "fbtrack.models",
    "load_sample": "fbtrack.models",
    "load_samples": "fbtrack.models",
    "load_tunnel": "fbtrack.models",
}

if TYPE_CHECKING:
    from fbtrack.api import Experiment
    from fbtrack.campaign import Campaign
    from fbtrack.models import Rig, Sample, load_rig, load_sample, load_samples, load_tunnel


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
        globals()[name] = value  # later look-ups skip this hook
        return value
    raise AttributeError(f"module 'fbtrack' has no attribute {name!r}")


def __dir__() -> list[str]:  # what a notebook's tab completion offers
    return sorted(__all__)


__all__ = ["Campaign", "EstimationError", "Experiment", "FbtrackError", "InputError", "Rig",
           "Sample", "__version__", "load_rig", "load_sample", "load_samples", "load_tunnel"]
