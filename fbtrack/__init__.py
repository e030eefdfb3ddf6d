"""fbtrack: 3D trajectories, velocities, terminal velocity and combustion phases of burning
firebrands in a vertical wind tunnel, from three synchronised videos, with honest uncertainty.

Frame and units: SI inside (m, s, rad); the tunnel frame has its origin at the centre of the
screen at the base of the working section, z up along the flow, x to the right as the front camera
sees it, y away from the front camera (docs/conventions.md).
"""

from fbtrack.errors import EstimationError, FbtrackError, InputError
from fbtrack.models import Rig, Sample, load_rig, load_sample, load_samples, load_tunnel

__version__ = "0.1.0"

__all__ = [
    "EstimationError",
    "FbtrackError",
    "InputError",
    "Rig",
    "Sample",
    "load_rig",
    "load_sample",
    "load_samples",
    "load_tunnel",
]
