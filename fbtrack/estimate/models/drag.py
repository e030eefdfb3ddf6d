"""``drag``: a burning brand hovering in the tunnel's air (the default).

Vertical quasi-steady drag relative to the local air, ``a_z = g ((u - v_z)|u - v_z| / v_T^2 -
1)``, with ``u(z, t) = k(z) (gain f(t) + offset) (s(z_ref)/s(z))^2`` from the logged fan setting
f after the tunnel's flow lag; everything else (lateral forcing, lift, turbulence) is the Singer
random acceleration b of the tunnel-drag family (:mod:`._tunnel_drag`). Globals: the air
mapping's four coefficients, with the tunnel file's priors. Needs a tunnel and a fan log, and
gravity along -z (the air flows along +z).
"""

from __future__ import annotations

from typing import ClassVar, final

import jax.numpy as jnp

from fbtrack.estimate.dynamics import AIR_NAMES, G0, air_speed
from fbtrack.estimate.models import register
from fbtrack.estimate.models._tunnel_drag import (
    AIR_UNITS,
    LOG_VT,
    AbstractTunnelDragModel,
    air_priors,
    air_valid,
)

__all__ = ["Drag"]


@register
@final
class Drag(AbstractTunnelDragModel):
    """Vertical drag in the tunnel's air plus Singer forcing and a log v_T trend."""

    q: jnp.ndarray
    qw: jnp.ndarray
    tau: jnp.ndarray
    qs: jnp.ndarray
    F: jnp.ndarray
    Linv: jnp.ndarray

    name: ClassVar[str] = "drag"
    description: ClassVar[str] = ("a firebrand in the tunnel's air: vertical drag, v_T(t) "
                                  "estimated (needs a tunnel and a fan log)")
    global_names: ClassVar[tuple[str, ...]] = AIR_NAMES
    global_units: ClassVar[tuple[str, ...]] = AIR_UNITS

    @classmethod
    def global_priors(cls, tunnel, settings):
        return air_priors(tunnel)

    def acceleration(self, x, u, theta, consts):
        zero = jnp.zeros((), x.dtype)
        rel = air_speed(x[2], u[0], theta[:4], consts) - x[5]
        az = G0 * (rel * jnp.abs(rel) * jnp.exp(-2.0 * x[LOG_VT]) - 1.0)
        return jnp.stack([zero, zero, az])

    def valid(self, theta):
        return air_valid(theta)
