"""6-DOF transport: a burning rigid body with angle-of-attack force and moment coefficients.

State ``y = (x, v, q, omega)`` (13,):

* ``x`` (3,) m, ``v`` (3,) m/s: centroid position and velocity in the tunnel frame;
* ``q`` (4,): unit quaternion, **scalar first** ``(w, x, y, z)``, rotating body to tunnel
  (``p_tunnel = R(q) p_body``; column i of ``R`` is body axis i in the tunnel frame), the twin's
  convention (:func:`fbtrack.synth.physics.quaternion_matrix`);
* ``omega`` (3,) rad/s: angular velocity in **body** axes.

Body axes: x along the length L, y along the width W, z along the thickness D (a slab's normal).
Equations (physics.md 3.1), with ``w = air(t, x) - v`` and ``w_b = R^T w``:

    dx/dt = v
    m dv/dt = m g + R F_b(w_b)                       (F_b: :mod:`~fbtrack.transport.coefficients`)
    dq/dt = 1/2 q (x) (0, omega)
    I domega/dt = M_b(w_b) - k |omega| omega - omega x (I omega)     (per body axis for k)

``F_b = 1/2 rho A_ref(t) f(w_b)``, ``M_b = 1/2 rho A_ref(t) L_ref(t) m(w_b)`` from the coefficient
law; ``I`` (principal, body axes) and the strip-theory damping ``k`` from
:mod:`~fbtrack.transport.inertia` with the current size ``dims0 (m/m0)^e`` and mass ``m(t)``;
``A_ref`` scales as ``(m/m0)^(2e)`` and ``L_ref`` as ``(m/m0)^e``. Lost mass leaves with the local
velocity of the body, so it carries its own momentum and angular momentum away: no thrust and
no ``dI/dt omega`` term. Air vorticity is neglected (damping acts on ``omega``, not on
``omega - curl(u)/2``). The quaternion is integrated as it is and normalised wherever it is
used (its norm drifts at the integrator's error level).
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from fbtrack.physics import GRAVITY
from fbtrack.transport.burning import BurnLaw, as_leaf
from fbtrack.transport.coefficients import AbstractCoefficients
from fbtrack.transport.inertia import SHAPES, damping_coefficients, principal_inertia

__all__ = ["RigidBody6DOF", "initial_state_6dof", "quaternion_multiply", "quaternion_matrix",
           "quaternion_from_rotvec", "energy", "angular_momentum"]


# The twin's numpy quaternions (fbtrack.synth.physics) are the same formulas on purpose, not a
# copy to merge: these are traced, differentiated and integrated inside diffrax, while the twin
# stays free of JAX (its prefix products update numpy arrays in place). One convention, pinned
# by tests/transport/test_quaternions.py, which checks the two agree.
def quaternion_multiply(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product ``a (x) b`` of quaternions (..., 4), scalar first."""
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quaternion_matrix(q: jax.Array) -> jax.Array:
    """Rotation matrices (..., 3, 3) (body -> tunnel) of quaternions (..., 4), scalar first,
    normalised here (so a slightly drifted integrated quaternion is still a rotation)."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def quaternion_from_rotvec(rv: Any) -> jax.Array:
    """Unit quaternion (4,), scalar first, of a rotation vector ``rv`` (3,) (axis x angle, rad)."""
    rv = jnp.asarray(rv, float)
    angle = jnp.sqrt(jnp.sum(rv * rv))
    small = angle < 1e-8
    safe = jnp.where(small, 1.0, angle)
    k = jnp.where(small, 0.5 - angle**2 / 48.0, jnp.sin(0.5 * safe) / safe)
    return jnp.concatenate([jnp.cos(0.5 * angle)[None], k * rv])


class RigidBody6DOF(eqx.Module):
    """A burning rigid body (module docstring).

    Attributes
    ----------
    burn:
        Mass and size against time (:class:`~fbtrack.transport.burning.BurnLaw`).
    dims0:
        (3,) m initial sides (L, W, D) along body (x, y, z); a cylinder's diameter is
        ``dims0[1] == dims0[2]``, a sphere's ``dims0[0]``.
    aero:
        Force and moment coefficient law (:mod:`~fbtrack.transport.coefficients`).
    area_ref0, length_ref0:
        Reference area (m^2) and length (m) of the coefficients at insertion.
    rho:
        Air density, kg/m^3 (0 switches every aerodynamic force, moment and damping off).
    damping_cd:
        Strip drag coefficient of the rotational damping (:mod:`~fbtrack.transport.inertia`).
    gravity:
        (3,) m/s^2.
    shape:
        ``"slab"``, ``"cylinder"`` or ``"sphere"`` (inertia and damping laws; static).
    axis:
        Body axis (0 x, 1 y, 2 z) of the coefficients' reference axis ``e_a`` (static): a rod's
        or cylinder's axis (x), a plate's normal (z).
    """

    burn: BurnLaw
    dims0: Any = eqx.field(converter=as_leaf)
    aero: AbstractCoefficients
    area_ref0: Any = eqx.field(converter=as_leaf)
    length_ref0: Any = eqx.field(converter=as_leaf)
    rho: Any = eqx.field(converter=as_leaf)
    damping_cd: Any = eqx.field(converter=as_leaf, default=1.2)
    gravity: Any = eqx.field(converter=as_leaf, default=(0.0, 0.0, -GRAVITY))
    shape: str = eqx.field(static=True, default="slab")
    axis: int = eqx.field(static=True, default=2)

    n_state = 13
    kind = "6dof"

    def __check_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"shape must be one of {SHAPES}, got {self.shape!r}")
        if self.axis not in (0, 1, 2):
            raise ValueError(f"axis must be 0, 1 or 2 (body x, y, z), got {self.axis!r}")

    def dims(self, t: Any) -> jax.Array:
        """Current sides (3,) m at time ``t`` (s)."""
        return jnp.asarray(self.dims0) * self.burn.scale(t)

    def inertia(self, t: Any) -> jax.Array:
        """Principal moments (3,) kg m^2 at time ``t`` (s)."""
        return principal_inertia(self.shape, self.dims(t), self.burn.mass(t))

    def vector_field(self, t: Any, y: jax.Array, air: Any) -> jax.Array:
        """dy/dt (13,) at time ``t`` (s), state ``y`` (13,), air field ``air(t, x)``."""
        x, v, q, om = y[:3], y[3:6], y[6:10], y[10:13]
        m = self.burn.mass(t)
        s = self.burn.scale(t)
        dims = jnp.asarray(self.dims0) * s
        R = quaternion_matrix(q)
        w_b = R.T @ (air(t, x) - v)
        f, mom = self.aero.force_moment(w_b, self.axis)
        half_rho_a = 0.5 * self.rho * self.area_ref0 * s * s
        F_b = half_rho_a * f
        M_b = half_rho_a * self.length_ref0 * s * mom
        inertia = principal_inertia(self.shape, dims, m)
        k = damping_coefficients(self.shape, dims, self.rho, self.damping_cd)
        M = M_b - k * jnp.abs(om) * om - jnp.cross(om, inertia * om)
        q_dot = 0.5 * quaternion_multiply(q, jnp.concatenate([jnp.zeros(1), om]))
        return jnp.concatenate([v, self.gravity + (R @ F_b) / m, q_dot, M / inertia])


def initial_state_6dof(position: Any, velocity: Any = (0.0, 0.0, 0.0),
                       quaternion: Any = (1.0, 0.0, 0.0, 0.0),
                       omega: Any = (0.0, 0.0, 0.0)) -> jax.Array:
    """State (13,) from position (3,) m, velocity (3,) m/s (tunnel frame), a quaternion (4,)
    (scalar first, body -> tunnel; normalised here) and body angular velocity (3,) rad/s."""
    q = jnp.asarray(quaternion, float)
    return jnp.concatenate([jnp.asarray(position, float), jnp.asarray(velocity, float),
                            q / jnp.linalg.norm(q), jnp.asarray(omega, float)])


def energy(model: RigidBody6DOF, t: Any, y: jax.Array) -> jax.Array:
    """Kinetic plus potential energy (J), ``1/2 m |v|^2 + 1/2 omega . I omega - m g . x``, of a
    state ``y`` (13,) at time ``t`` (s), or of states (T, 13) at times (T,)."""
    if jnp.ndim(t) > 0:
        return jax.vmap(lambda tt, yy: energy(model, tt, yy))(jnp.asarray(t), y)
    m = model.burn.mass(t)
    x, v, om = y[:3], y[3:6], y[10:13]
    return (0.5 * m * jnp.sum(v * v) + 0.5 * jnp.sum(model.inertia(t) * om * om)
            - m * jnp.sum(jnp.asarray(model.gravity) * x))


def angular_momentum(model: RigidBody6DOF, t: Any, y: jax.Array) -> jax.Array:
    """Spin angular momentum about the centroid in the tunnel frame, ``R(q) I omega`` (3,)
    kg m^2/s, of a state ``y`` (13,) at time ``t`` (s), or (T, 3) of states (T, 13) at (T,)."""
    if jnp.ndim(t) > 0:
        return jax.vmap(lambda tt, yy: angular_momentum(model, tt, yy))(jnp.asarray(t), y)
    return quaternion_matrix(y[6:10]) @ (model.inertia(t) * y[10:13])
