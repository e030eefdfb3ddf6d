"""``drag_lateral_lift``: a brand in the tunnel's air with a 3-D relative-velocity drag law: drag on
the full relative air velocity (the lateral air included) and a lift of the tumbling body.

The air in the diverging working section: the axis speed ``u(z, f)`` of the air mapping and,
by continuity (an axisymmetric flow slowing as the section widens), a lateral velocity
``u_lat = -(r / 2) du/dz`` outwards from the axis (r = (x, y)). The relative air velocity is
``w = (u_lat - v_xy, u - v_z)`` and the acceleration

    a = (g / v_T^2) |w| (w + c_L P_w h) - g e_z + b,

``h = (v_x, v_y, 0)`` the body's glide across the flow and ``P_w h = h - (h.w^) w^`` its
component perpendicular to w: the lift of a tumbling (autorotating) plate lies perpendicular to
the relative wind, in the plane of the wind and the direction the body glides; the body's
orientation is not observed, so its size is one coefficient ``c_L`` (global ``lift``, prior
N(0, 0.5)): the lift per unit of cross-flow drag on the body's own lateral motion (``c_L`` > 0:
the body glides on along its lateral motion, less lateral damping; 1 cancels it; < 0: more).
The lift is referred to the body's glide, not to the lateral air, so it cannot cancel the air
field. ``b`` and the log v_T trend are the tunnel-drag family's (:mod:`._tunnel_drag`): what
the law still lacks (the lift's sign changing as the body tumbles, turbulence).

With ``c_L = 0`` and no lateral motion this is :mod:`.drag`'s vertical law; beside it the
lateral drag ``-(g / v_T^2) |w| v_xy`` is now physics, not forcing. Compared with ``drag`` by the
Laplace marginal likelihood on twin runs in ``experiments/model_selection``.
"""

from __future__ import annotations

from typing import ClassVar, final

import jax.numpy as jnp
import numpy as np

from fbtrack.estimate.dynamics import AIR_NAMES, G0
from fbtrack.estimate.models import register
from fbtrack.estimate.models._tunnel_drag import (
    AIR_UNITS,
    LOG_VT,
    AbstractTunnelDragModel,
    air_priors,
    air_valid,
)

__all__ = ["DragLateralLift"]

#: Prior (mean, sd) of the lift coefficient c_L (lift / cross-flow drag, 1).
LIFT_PRIOR = (0.0, 0.5)
#: Relative speed (m/s) below which |w| is smoothed (differentiable where the body moves with
#: the air).
_EPS = 1e-6


def air_velocity(p: jnp.ndarray, fan: jnp.ndarray, coef: jnp.ndarray, consts: jnp.ndarray
                 ) -> jnp.ndarray:
    """The air velocity (3,) m/s at position ``p`` (3,): the air mapping's axis speed ``u(z, f)``
    (:func:`fbtrack.estimate.dynamics.air_speed`, the same law) along z and the lateral inflow
    or outflow ``-(r / 2) du/dz`` that continuity asks of it as the section widens."""
    s0, tan2, zref = consts[0], consts[1], consts[2]
    side = s0 + tan2 * p[2]
    ratio = ((s0 + tan2 * zref) / side) ** 2
    drive = coef[0] * fan + coef[1]
    u = (coef[2] + coef[3] * p[2]) * drive * ratio
    dudz = coef[3] * drive * ratio - u * 2.0 * tan2 / side
    return jnp.stack([-0.5 * p[0] * dudz, -0.5 * p[1] * dudz, u])


@register
@final
class DragLateralLift(AbstractTunnelDragModel):
    """3-D relative-velocity drag with the lateral air and a lift term (module docstring),
    Singer forcing and a log v_T trend."""

    q: jnp.ndarray
    qw: jnp.ndarray
    tau: jnp.ndarray
    qs: jnp.ndarray
    F: jnp.ndarray
    Linv: jnp.ndarray

    name: ClassVar[str] = "drag_lateral_lift"
    description: ClassVar[str] = ("a firebrand in the tunnel's air: 3-D drag on the relative "
                                  "air velocity (lateral air included) and a lift, v_T(t) and "
                                  "c_L estimated (needs a tunnel and a fan log)")
    global_names: ClassVar[tuple[str, ...]] = AIR_NAMES + ("lift",)
    global_units: ClassVar[tuple[str, ...]] = AIR_UNITS + ("1",)

    @classmethod
    def global_priors(cls, tunnel, settings):
        mean, sd = air_priors(tunnel)
        return np.append(mean, LIFT_PRIOR[0]), np.append(sd, LIFT_PRIOR[1])

    def acceleration(self, x, u, theta, consts):
        w = air_velocity(x[:3], u[0], theta[:4], consts) - x[3:6]
        wm = jnp.sqrt(jnp.sum(w * w) + _EPS * _EPS)
        h = x[3:6] * jnp.array([1.0, 1.0, 0.0], w.dtype)  # the glide across the flow
        w_hat = w / wm
        perp = h - jnp.sum(h * w_hat) * w_hat
        rate = G0 * jnp.exp(-2.0 * x[LOG_VT]) * wm
        return rate * (w + theta[4] * perp) - jnp.array([0.0, 0.0, G0], w.dtype)

    def valid(self, theta):
        return air_valid(theta)
