"""``kinematic``: no physics, white-noise acceleration on every axis (any object, any rig).

No globals; v_T and the air speed are NaN by design. What a tracker without a motion model
would smooth with, and the model to use when nothing is known about the forces.
"""

from __future__ import annotations

from typing import ClassVar, final

import jax.numpy as jnp
import numpy as np

from fbtrack.estimate.models import register
from fbtrack.estimate.models._base import absent_columns, absent_derived
from fbtrack.estimate.models._white_noise import AbstractWhiteNoiseModel

__all__ = ["Kinematic"]


@register
@final
class Kinematic(AbstractWhiteNoiseModel):
    """White-noise acceleration of density ``q`` (3,) m^2/s^3 per axis, nothing else."""

    q: jnp.ndarray

    name: ClassVar[str] = "kinematic"
    description: ClassVar[str] = "white-noise acceleration, no physics (any object, any rig)"
    global_names: ClassVar[tuple[str, ...]] = ()
    global_units: ClassVar[tuple[str, ...]] = ()
    absent: ClassVar[tuple[str, ...]] = ("v_T", "air_speed")
    q_setting: ClassVar[str] = "q_kinematic"
    unexplained: ClassVar[str | None] = None  # its random acceleration is the whole model

    @classmethod
    def global_priors(cls, tunnel, settings):
        return np.zeros(0), np.zeros(0)

    def acceleration(self, x, u, theta, consts):
        return jnp.zeros(3, x.dtype)

    def start_acceleration(self, theta0, down):
        return np.zeros(3)

    def valid(self, theta):
        return jnp.asarray(True)

    def derived(self, x, inputs, theta, consts):
        return absent_derived(x)

    def laplace_derived(self, x, P, cross, P_glob, phys, glob_sd, inputs, theta, consts):
        return absent_columns(len(x))

    def widen_derived(self, out, bad, z, z_lo, z_hi, inputs, theta, consts) -> None:
        return None
