"""``ballistic``: free flight under gravity, g estimated (a dropped or thrown non-burning object
in still air, drag negligible).

Acceleration ``g d`` along the stated unit vector d (``[estimate] gravity``, default the frame's
-z) plus white-noise acceleration. One global, g (m/s^2, prior ``FitSettings.g_prior``); v_T and
the air speed are NaN by design. A process noise the data determine is a force the model lacks
(drag, lift): the fit says that g is then an effective value (use ``still_air_drag``).
"""

from __future__ import annotations

from typing import ClassVar, final

import jax.numpy as jnp
import numpy as np

from fbtrack.estimate.models import register
from fbtrack.estimate.models._base import absent_columns, absent_derived
from fbtrack.estimate.models._white_noise import AbstractWhiteNoiseModel

__all__ = ["Ballistic"]


@register
@final
class Ballistic(AbstractWhiteNoiseModel):
    """Gravity ``g`` along the stated direction plus white-noise acceleration ``q`` (3,)."""

    q: jnp.ndarray

    name: ClassVar[str] = "ballistic"
    description: ClassVar[str] = "free flight under gravity, g estimated (drag negligible)"
    global_names: ClassVar[tuple[str, ...]] = ("g",)
    global_units: ClassVar[tuple[str, ...]] = ("m/s^2",)
    absent: ClassVar[tuple[str, ...]] = ("v_T", "air_speed")
    q_setting: ClassVar[str] = "q_ballistic"
    unexplained: ClassVar[str | None] = (
        "drag or lift; g is then an effective value, biased by that force, and its interval may "
        "miss the true g")

    @classmethod
    def global_priors(cls, tunnel, settings):
        g_mean, g_sd = settings.g_prior
        return np.array([float(g_mean)]), np.array([float(g_sd)])

    def acceleration(self, x, u, theta, consts):
        return theta[0] * consts[3:6]  # g along the unit vector of gravity

    def start_acceleration(self, theta0, down):
        return float(theta0[0]) * np.asarray(down, float)

    def valid(self, theta):
        return theta[0] > 0

    def derived(self, x, inputs, theta, consts):
        return absent_derived(x)

    def laplace_derived(self, x, P, cross, P_glob, phys, glob_sd, inputs, theta, consts):
        return absent_columns(len(x))

    def widen_derived(self, out, bad, z, z_lo, z_hi, inputs, theta, consts) -> None:
        return None
