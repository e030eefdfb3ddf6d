"""3-DOF transport: a burning point mass with quasi-steady drag on its velocity relative to the air.

State ``y = (x, v)`` (6,): position (m) and velocity (m/s) in the tunnel frame (origin at the
centre of the screen, z up along the flow; docs/conventions.md). With the air velocity
``u = air(t, x)`` and ``w = u - v``:

    dx/dt = v
    dv/dt = g + rho C_d A(t) / (2 m(t)) |w| w

``m(t)`` is the burning law of the twin (:class:`~fbtrack.transport.burning.BurnLaw`) and
``A(t) = A0 (m(t)/m0)^(2e)`` the drag area's shrinking reference area. The lost mass leaves with
the body's velocity (no thrust). In still air the body falls at
``v_T(t) = sqrt(2 m g / (rho C_d A))`` (physics.md 2.1, 4.2). The twin's own vertical model uses
``|u_z - v_z|`` in the vertical drag and ``|w|`` in the lateral one; here one drag law acts on
the full relative velocity, which is the same at hover.

An air field is any callable ``air(t, x) -> u`` with ``t`` a scalar (s), ``x`` (3,) tunnel-frame
position (m) and ``u`` (3,) air velocity (m/s), jax-traceable (an equinox Module is a pytree,
so its parameters can be differentiated and vmapped too); the fields live in
:mod:`fbtrack.transport.air` (:class:`~fbtrack.transport.air.StillAir`,
:class:`~fbtrack.transport.air.UniformAir`, ...; ``UniformAir`` is re-exported here for old
imports).
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from fbtrack.physics import GRAVITY
from fbtrack.transport.air import UniformAir
from fbtrack.transport.burning import BurnLaw, as_leaf
from fbtrack.transport.coefficients import _safe_norm

__all__ = ["UniformAir", "PointMass3DOF", "initial_state_3dof", "gravity_vector",
           "mean_projected_area"]


def gravity_vector(g: float = GRAVITY, direction: Any = (0.0, 0.0, -1.0)) -> Any:
    """Gravity (3,) m/s^2: ``g`` (m/s^2) along the unit ``direction`` (default -z, down)."""
    d = np.asarray(direction, dtype=float)
    if d.shape != (3,) or not np.linalg.norm(d) > 0:
        raise ValueError(f"gravity direction must be a non-zero 3-vector, got {direction!r}")
    return as_leaf(g * d / np.linalg.norm(d))


def mean_projected_area(dims: Any) -> Any:
    """Orientation-averaged projected area ``S/4`` (m^2) of a box with sides ``dims`` (3,) m
    (Cauchy's formula; the twin's drag area, :func:`fbtrack.synth.burning.mean_projected_area`)."""
    L, W, D = dims[0], dims[1], dims[2]
    return 0.5 * (L * W + L * D + W * D)


class PointMass3DOF(eqx.Module):
    """A burning point mass with quasi-steady drag (module docstring).

    Attributes
    ----------
    burn:
        Mass and size against time (:class:`~fbtrack.transport.burning.BurnLaw`).
    cd:
        Drag coefficient on ``area0``.
    area0:
        Reference area at insertion, m^2 (the twin: ``S/4`` of the box, see
        :func:`mean_projected_area`; a sphere: ``pi d^2 / 4``).
    rho:
        Air density, kg/m^3.
    gravity:
        (3,) m/s^2 (:func:`gravity_vector`; default ``GRAVITY`` along -z).
    """

    burn: BurnLaw
    cd: Any = eqx.field(converter=as_leaf)
    area0: Any = eqx.field(converter=as_leaf)
    rho: Any = eqx.field(converter=as_leaf)
    gravity: Any = eqx.field(converter=as_leaf, default=(0.0, 0.0, -GRAVITY))

    #: Number of state components.
    n_state = 6
    kind = "3dof"

    @classmethod
    def from_twin_flight(cls, flight: Any) -> PointMass3DOF:
        """The 3-DOF model of a twin :class:`~fbtrack.synth.physics.Flight`: its burning
        schedule, its air density, and the drag coefficient on ``S/4`` of its initial box that
        gives its stored initial terminal velocity (so a ``v_T0`` override is honoured; the
        twin's optional tumble modulation of v_T is not represented)."""
        if flight.burn is None:
            raise ValueError("this flight has no burning schedule (a given path): nothing to "
                             "take the burning law from")
        burn = BurnLaw.from_schedule(flight.burn)
        area0 = float(mean_projected_area(tuple(flight.burn.dims0)))
        cd = 2.0 * GRAVITY * flight.burn.m0 / (flight.rho_air * area0 * flight.v_T[0] ** 2)
        return cls(burn=burn, cd=cd, area0=area0, rho=flight.rho_air)

    def drag_area(self, t: Any) -> jax.Array:
        """C_d A(t) (m^2) at time ``t`` (s)."""
        return self.cd * self.area0 * self.burn.scale(t) ** 2

    def terminal_velocity(self, t: Any) -> jax.Array:
        """Still-air terminal velocity ``sqrt(2 m |g| / (rho C_d A))`` (m/s) at ``t`` (s)."""
        g = jnp.linalg.norm(jnp.asarray(self.gravity))
        return jnp.sqrt(2.0 * g * self.burn.mass(t) / (self.rho * self.drag_area(t)))

    def vector_field(self, t: Any, y: jax.Array, air: Any) -> jax.Array:
        """dy/dt (6,) at time ``t`` (s), state ``y`` (6,), air field ``air(t, x)``."""
        x, v = y[:3], y[3:6]
        w = air(t, x) - v
        k = self.rho * self.drag_area(t) / (2.0 * self.burn.mass(t))
        return jnp.concatenate([v, self.gravity + k * _safe_norm(w) * w])


def initial_state_3dof(position: Any, velocity: Any = (0.0, 0.0, 0.0)) -> jax.Array:
    """State (6,) from a position (3,) m and a velocity (3,) m/s, tunnel frame."""
    return jnp.concatenate([jnp.asarray(position, float), jnp.asarray(velocity, float)])
