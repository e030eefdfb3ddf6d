"""Building blocks of the process models: the tunnel's air speed, the Singer (Ornstein-Uhlenbeck)
random acceleration's exact discretisation, white-noise acceleration, the fan log's lag.

The process models themselves (state layout, globals, acceleration, residual, noise) are objects:
:mod:`fbtrack.estimate.models` (one final class per model). These functions are what they share:

- :func:`air_speed`: the axis air speed ``u(z, f)`` of the tunnel's air mapping (coefficients
  :data:`AIR_NAMES`), the same law as :meth:`fbtrack.geometry.Tunnel.air_speed`;
- :func:`singer_matrices`: the exact transition ``F(dt, tau)`` of (p, v, b) per axis for
  ``db = -b / tau dt + sqrt(q) dW`` and its unit-density error covariance; :func:`white_covariance`
  the error covariance ``[[dt^3/3, dt^2/2], [dt^2/2, dt]]`` of white-noise acceleration;
  :func:`drag_whitening` the inverse Cholesky factor of their sum ``q Q_singer + qw Q_white``
  (smooth plus rough forcing), precomputed per frame pair;
- :func:`lagged_fan`: the effective fan setting after the tunnel's first-order flow lag.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

G0 = 9.80665  # m/s^2, standard gravity (the tunnel models' g; ballistic models estimate it)
#: The air mapping's coefficients, in the order of every ``coef`` (4,) array.
AIR_NAMES = ("fan_gain", "fan_offset", "core_factor", "core_slope")

__all__ = ["G0", "AIR_NAMES", "air_speed", "singer_matrices", "white_covariance",
           "drag_whitening", "lagged_fan"]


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


def singer_matrices(dt: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of the Singer model per frame pair and axis (numpy).

    ``dt`` (n,) s, ``tau`` (3,) s (per axis). Returns ``F`` (n, 3, 3, 3) the transition of
    (p, v, b) and ``Q`` (n, 3, 3, 3) the unit-density error covariance
    ``int_0^dt f(s) f(s)^T ds`` with ``f(s)`` the response of (p, v, b) to an impulse in b,
    ``f(s) = (tau^2 (e^-x - 1 + x), tau (1 - e^-x), e^-x)``, ``x = s / tau`` (Gauss-Legendre
    quadrature, exact to rounding for these smooth integrands).
    """
    dt = np.asarray(dt, float)
    tau = np.asarray(tau, float)
    n = len(dt)
    F = np.zeros((n, 3, 3, 3))
    Q = np.zeros((n, 3, 3, 3))
    nodes, weights = np.polynomial.legendre.leggauss(24)
    uniq, inv = np.unique(np.round(dt, 12), return_inverse=True)
    for a in range(3):
        ta = tau[a]
        for k, h in enumerate(uniq):
            x = h / ta
            Fa = np.array([[1.0, h, ta * ta * (np.expm1(-x) + x)],
                           [0.0, 1.0, -ta * np.expm1(-x)],
                           [0.0, 0.0, np.exp(-x)]])
            s = 0.5 * h * (nodes + 1.0)
            xs = s / ta
            f = np.stack([ta * ta * (np.expm1(-xs) + xs), -ta * np.expm1(-xs), np.exp(-xs)])
            sel = inv == k
            F[sel, a] = Fa
            Q[sel, a] = 0.5 * h * np.einsum("k,ik,jk->ij", weights, f, f)
    return F, Q


def white_covariance(dt: np.ndarray) -> np.ndarray:
    """Covariance (n, 3, 3) of the (p, v, b) error from white-noise acceleration of unit density
    over steps ``dt`` (n,) s (nothing in b)."""
    dt = np.asarray(dt, float)
    Q = np.zeros((len(dt), 3, 3))
    Q[:, 0, 0] = dt ** 3 / 3.0
    Q[:, 0, 1] = Q[:, 1, 0] = dt ** 2 / 2.0
    Q[:, 1, 1] = dt
    return Q


def drag_whitening(dt: np.ndarray, tau: np.ndarray, q: np.ndarray, qw: np.ndarray
                   ) -> np.ndarray:
    """Inverse Cholesky factors (n, 3, 3, 3) of the drag model's (p, v, b) error covariance per
    pair and axis: ``q_a Q_singer(dt, tau_a) + qw_a Q_white(dt)`` (smooth forcing of density
    ``q`` m^2/s^5 plus rough forcing, white acceleration of density ``qw`` m^2/s^3)."""
    _, Qs = singer_matrices(dt, tau)
    Qw = white_covariance(dt)
    cov = (np.asarray(q, float)[None, :, None, None] * Qs
           + np.asarray(qw, float)[None, :, None, None] * Qw[:, None])
    L = np.linalg.cholesky(cov)
    return np.linalg.inv(L)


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
