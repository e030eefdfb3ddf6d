"""Principal moments of inertia and strip-theory rotational damping of simple bodies.

Body frame: x along the length L, y along the width W, z along the thickness D (the twin's
convention, :class:`fbtrack.synth.physics.Flight`); the principal axes are the body axes. For a
cylinder the axis is body x, its diameter ``dims[1]`` (``dims[2]`` must equal it); for a sphere
the diameter is ``dims[0]``.

Inertia (uniform density; physics.md 3.1):

* slab (box L x W x D): ``I = m/12 (W^2 + D^2, L^2 + D^2, L^2 + W^2)``;
* cylinder: ``I_axial = m D^2 / 8``, ``I_transverse = m (3 D^2/4 + L^2) / 12``;
* sphere: ``I = m d^2 / 10``.

Rotational damping: strip theory (physics.md 3.1: ``M = -(1/64) rho C_D90 D L^4 |w| w`` for a
rod about a transverse axis), applied to each body axis j of a box: the two arms along the other
axes k, l sweep through the air at ``omega r``, each strip of width ``d_j`` with drag ``C``, so
``M_j = -k_j |omega_j| omega_j`` with ``k_j = rho C d_j (d_k^4 + d_l^4) / 64`` (N m s^2). A
cylinder's spin about its own axis and a sphere's rotation meet no pressure drag: k = 0 there
(skin friction is neglected).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

__all__ = ["SHAPES", "principal_inertia", "damping_coefficients"]

#: The body shapes known to the inertia and damping laws.
SHAPES = ("slab", "cylinder", "sphere")


def principal_inertia(shape: str, dims: Any, mass: Any) -> jax.Array:
    """Principal moments (3,) (kg m^2) about body x, y, z of a ``shape`` of sides ``dims``
    (3,) m and ``mass`` (kg), uniform density."""
    L, W, D = dims[0], dims[1], dims[2]
    if shape == "slab":
        return mass / 12.0 * jnp.stack([W * W + D * D, L * L + D * D, L * L + W * W])
    if shape == "cylinder":
        axial = mass * W * W / 8.0
        transverse = mass * (0.75 * W * W + L * L) / 12.0
        return jnp.stack([axial, transverse, transverse])
    if shape == "sphere":
        return jnp.full((3,), mass * L * L / 10.0)
    raise ValueError(f"unknown shape {shape!r} (known: {SHAPES})")


def damping_coefficients(shape: str, dims: Any, rho: Any, cd_rot: Any) -> jax.Array:
    """Strip-theory damping coefficients k (3,) (N m s^2) about body x, y, z, for air density
    ``rho`` (kg/m^3) and strip drag coefficient ``cd_rot``: the damping moment is
    ``-k * |omega| * omega`` per body axis (module docstring)."""
    d = jnp.asarray(dims)
    if shape == "sphere":
        return jnp.zeros(3)
    fourth = d**4
    k = rho * cd_rot / 64.0 * jnp.stack([
        d[0] * (fourth[1] + fourth[2]),
        d[1] * (fourth[0] + fourth[2]),
        d[2] * (fourth[0] + fourth[1]),
    ])
    if shape == "cylinder":
        k = k.at[0].set(0.0)
    elif shape != "slab":
        raise ValueError(f"unknown shape {shape!r} (known: {SHAPES})")
    return k
