"""Process models of the smoother: air speed in the tunnel, accelerations, whitened residuals.

State per frame (SI): ``drag`` d = 7: position p (3) m, velocity v (3) m/s, ``s = log v_T``;
``kinematic`` and ``ballistic`` d = 6: p, v.

- ``drag``: lateral motion is a kinematic prior (white-noise acceleration); vertically,
  quasi-steady drag relative to the local air, ``a_z = g ((u - v_z)|u - v_z| / v_T^2 - 1)``, with
  ``u(z, t)`` from the air-velocity mapping and the (lagged) logged fan setting, plus white-noise
  acceleration for model error; ``log v_T`` is a random walk.
- ``kinematic``: white-noise acceleration on every axis.
- ``ballistic``: constant acceleration ``(0, 0, -g)`` with g estimated, plus white noise.

Between frames t and t+1 (step dt) the acceleration is taken as linear in time, so
``p1 = p0 + dt v0 + dt^2 (a0/3 + a1/6)`` and ``v1 = v0 + dt (a0 + a1)/2``; the errors of both are
whitened per axis by the Cholesky factor of the white-noise-acceleration covariance
``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` (q the spectral density, m^2/s^3).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

G0 = 9.80665  # m/s^2, standard gravity (the drag model's g; the ballistic model estimates it)
MODELS = ("drag", "kinematic", "ballistic")
STATE_DIM = {"drag": 7, "kinematic": 6, "ballistic": 6}

__all__ = ["G0", "MODELS", "STATE_DIM", "air_speed", "acceleration", "process_residual",
           "lagged_fan"]


def air_speed(z: jnp.ndarray, fan: jnp.ndarray, coef: jnp.ndarray, consts: jnp.ndarray
              ) -> jnp.ndarray:
    """Axis air speed u (m/s) at height z (m) for effective fan setting ``fan`` (%).

    ``coef`` (4,) = (fan_gain (m/s)/%, fan_offset m/s, core_factor, core_slope 1/m);
    ``consts`` (3,) = (side at z = 0 (m), 2 tan(theta), z_ref (m)). Same law as
    :meth:`fbtrack.geometry.Tunnel.air_speed`.
    """
    s0, tan2, zref = consts[0], consts[1], consts[2]
    ratio = ((s0 + tan2 * zref) / (s0 + tan2 * z)) ** 2
    return (coef[2] + coef[3] * z) * (coef[0] * fan + coef[1]) * ratio


def acceleration(model: str, x: jnp.ndarray, fan: jnp.ndarray, coef: jnp.ndarray,
                 g: jnp.ndarray, consts: jnp.ndarray) -> jnp.ndarray:
    """Deterministic acceleration (3,) m/s^2 of state ``x`` (d,) under ``model``."""
    zero = jnp.zeros((), x.dtype)
    if model == "drag":
        u = air_speed(x[2], fan, coef, consts)
        rel = u - x[5]
        az = G0 * (rel * jnp.abs(rel) * jnp.exp(-2.0 * x[6]) - 1.0)
        return jnp.stack([zero, zero, az])
    if model == "ballistic":
        return jnp.stack([zero, zero, -g])
    return jnp.zeros(3, x.dtype)


def process_residual(model: str, x0: jnp.ndarray, x1: jnp.ndarray, dt: jnp.ndarray,
                     f0: jnp.ndarray, f1: jnp.ndarray, coef: jnp.ndarray, g: jnp.ndarray,
                     consts: jnp.ndarray, q: jnp.ndarray, qs: jnp.ndarray) -> jnp.ndarray:
    """Whitened process residual between two frames: (6,) for p, v (+1 for log v_T in ``drag``).

    ``q`` (3,) white-noise acceleration spectral densities (x, y, z), m^2/s^3; ``qs`` random-walk
    density of log v_T, 1/s.
    """
    a0 = acceleration(model, x0, f0, coef, g, consts)
    a1 = acceleration(model, x1, f1, coef, g, consts)
    ep = x1[:3] - x0[:3] - dt * x0[3:6] - dt * dt * (a0 / 3.0 + a1 / 6.0)
    ev = x1[3:6] - x0[3:6] - 0.5 * dt * (a0 + a1)
    l11 = jnp.sqrt(dt ** 3 / 3.0)
    l21 = 0.5 * jnp.sqrt(3.0 * dt)
    l22 = 0.5 * jnp.sqrt(dt)
    w1 = ep / l11
    w2 = (ev - l21 * w1) / l22
    sq = jnp.sqrt(q)
    out = [w1 / sq, w2 / sq]
    if model == "drag":
        out.append(((x1[6] - x0[6]) / jnp.sqrt(qs * dt))[None])
    return jnp.concatenate(out)


def lagged_fan(times: np.ndarray, log_times: np.ndarray, log_settings: np.ndarray,
               lag: float) -> np.ndarray:
    """Effective fan setting (%) at ``times`` (T,) s from a step log (times, settings).

    The air follows each logged change with a first-order lag of time constant ``lag`` s; the
    setting before the first entry is taken as the first entry's.
    """
    times = np.asarray(times, float)
    lt = np.asarray(log_times, float)
    ls = np.asarray(log_settings, float)
    out = np.full(times.shape, ls[0])
    steps = np.diff(ls)
    for t_i, df in zip(lt[1:], steps, strict=True):
        if df == 0.0:
            continue
        age = times - t_i
        resp = np.where(age > 0, 1.0 - np.exp(-np.maximum(age, 0.0) / lag) if lag > 0 else 1.0,
                        0.0)
        out = out + df * resp
    return out
