"""Process models of the smoother: air speed in the tunnel, accelerations, whitened residuals.

State per frame (SI): ``drag`` d = 11: position p (3) m, velocity v (3) m/s, ``s = log v_T``,
random acceleration b (3) m/s^2, ``r = ds/dt`` 1/s; ``kinematic`` and ``ballistic`` d = 6: p, v.

- ``drag``: the acceleration is ``a_det + b``. ``a_det`` is quasi-steady drag relative to the
  local air, vertical only, ``a_z = g ((u - v_z)|u - v_z| / v_T^2 - 1)``, with ``u(z, t)`` from
  the air-velocity mapping and the (lagged) logged fan setting. ``b`` is what the model does not
  know (lateral forcing, lift, turbulence, drag-model error): per axis an Ornstein-Uhlenbeck
  process (the Singer model) ``db = -b / tau dt + sqrt(q) dW`` with correlation time ``tau`` s
  and density q (m^2/s^5; stationary sd ``sqrt(q tau / 2)``). Real forcing is smooth (it is
  correlated over tenths of a second), and white-noise acceleration would treat it as rough:
  it states intervals of v about twice too wide on the twin. ``log v_T`` is a local linear
  trend: ``ds = r dt + sqrt(q_s) dW_s``, ``dr = sqrt(q_r) dW_r``. A burning brand's v_T falls
  steadily (the twin's: ~6 -> ~3.5 m/s in 20 s); a plain random walk would call every such
  decline improbable and, fitted jointly, bend the air mapping to flatten it (a biased v_T
  level), while the trend state makes a steady decline free and only penalises changes of rate.
- ``kinematic``: white-noise acceleration on every axis.
- ``ballistic``: constant acceleration ``g d`` with g estimated along the stated unit vector d
  (``FitSettings.gravity``, default the frame's -z), plus white noise.

Between frames t and t+1 (step dt) the deterministic acceleration is taken as linear in time,
so it adds ``dt^2 (a0/3 + a1/6)`` to p and ``dt (a0 + a1)/2`` to v. The random part is exact:
white-noise acceleration gives the error covariance ``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` per
axis; the Singer model gives the exact transition ``F(dt, tau)`` of (p, v, b) and its 3 x 3
covariance ``q Q(dt, tau)`` (:func:`singer_matrices`), to which the drag model adds white-noise
acceleration of density ``qw`` (rough forcing: bounces, gusts) on v: both are estimated, so the
data say how smooth the forcing is. Every error is whitened by the Cholesky factor of its
covariance (:func:`drag_whitening`, precomputed per frame pair).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

G0 = 9.80665  # m/s^2, standard gravity (the drag model's g; the ballistic model estimates it)
MODELS = ("drag", "kinematic", "ballistic")
STATE_DIM = {"drag": 11, "kinematic": 6, "ballistic": 6}
LOG_VT = 6  # index of log v_T in the drag state
ACCEL = slice(7, 10)  # the random acceleration b in the drag state
RATE = 10  # index of d(log v_T)/dt in the drag state

__all__ = ["G0", "MODELS", "STATE_DIM", "LOG_VT", "ACCEL", "RATE", "air_speed", "acceleration",
           "process_residual", "singer_matrices", "white_covariance", "drag_whitening",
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
    """Deterministic acceleration (3,) m/s^2 of state ``x`` (d,) under ``model``; ``consts``
    (6,) = the tunnel shape of :func:`air_speed` (3,), then the unit vector of gravity (3,)."""
    zero = jnp.zeros((), x.dtype)
    if model == "drag":
        u = air_speed(x[2], fan, coef, consts)
        rel = u - x[5]
        az = G0 * (rel * jnp.abs(rel) * jnp.exp(-2.0 * x[6]) - 1.0)
        return jnp.stack([zero, zero, az])
    if model == "ballistic":  # g along the unit vector consts[3:6] (default the frame's -z)
        return g * consts[3:6]
    return jnp.zeros(3, x.dtype)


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


def process_residual(model: str, x0: jnp.ndarray, x1: jnp.ndarray, dt: jnp.ndarray,
                     f0: jnp.ndarray, f1: jnp.ndarray, coef: jnp.ndarray, g: jnp.ndarray,
                     consts: jnp.ndarray, q: jnp.ndarray, qs: jnp.ndarray,
                     F: jnp.ndarray | None = None, Linv: jnp.ndarray | None = None
                     ) -> jnp.ndarray:
    """Whitened process residual between two frames.

    ``drag``: (11,) = the three whitened components of (p, v, b) for x, y, z (component-major:
    ``[c0_x, c0_y, c0_z, c1_x, ...]``), then log v_T (trapezoid of the rate) and its rate;
    ``F`` (3, 3, 3) is this pair's Singer transition (:func:`singer_matrices`), ``Linv``
    (3, 3, 3) the whitening of its error with the densities folded in (:func:`drag_whitening`;
    ``q`` is unused), and ``qs`` (2,) the densities of log v_T (1/s) and of its rate (1/s^3).
    ``kinematic``/``ballistic``: (6,) for p then v, ``q`` (3,) white-noise acceleration
    densities (x, y, z), m^2/s^3.
    """
    a0 = acceleration(model, x0, f0, coef, g, consts)
    a1 = acceleration(model, x1, f1, coef, g, consts)
    sq = jnp.sqrt(q)
    if model == "drag":
        s0 = jnp.stack([x0[:3], x0[3:6], x0[ACCEL]], axis=-1)  # (axis, component)
        s1 = jnp.stack([x1[:3], x1[3:6], x1[ACCEL]], axis=-1)
        det = jnp.stack([dt * dt * (a0 / 3.0 + a1 / 6.0), 0.5 * dt * (a0 + a1),
                         jnp.zeros_like(a0)], axis=-1)
        e = s1 - jnp.einsum("aij,aj->ai", F, s0) - det
        w = jnp.einsum("aij,aj->ai", Linv, e)  # (3 axes, 3 components)
        ds = x1[LOG_VT] - x0[LOG_VT] - 0.5 * dt * (x0[RATE] + x1[RATE])
        walk = jnp.stack([ds / jnp.sqrt(qs[0] * dt), (x1[RATE] - x0[RATE]) / jnp.sqrt(qs[1] * dt)])
        return jnp.concatenate([w.T.reshape(-1), walk])
    ep = x1[:3] - x0[:3] - dt * x0[3:6] - dt * dt * (a0 / 3.0 + a1 / 6.0)
    ev = x1[3:6] - x0[3:6] - 0.5 * dt * (a0 + a1)
    l11 = jnp.sqrt(dt ** 3 / 3.0)
    l21 = 0.5 * jnp.sqrt(3.0 * dt)
    l22 = 0.5 * jnp.sqrt(dt)
    w1 = ep / l11
    w2 = (ev - l21 * w1) / l22
    return jnp.concatenate([w1 / sq, w2 / sq])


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
