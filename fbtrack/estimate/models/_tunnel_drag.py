"""The tunnel-drag family: a burning brand in the tunnel's air (d = 11).

State per frame (SI): position p (3) m, velocity v (3) m/s, ``s = log v_T``, a random
acceleration b (3) m/s^2 and ``r = ds/dt`` 1/s. The acceleration is ``a_det + b``: ``a_det`` is
the final model's drag law relative to the local air (the tunnel's air mapping ``u(z, f(t))``
from the logged fan setting f after the flow lag; its four coefficients are the first globals),
and ``b`` is what the law does not know (lateral forcing, lift, turbulence, drag-law error): per
axis an Ornstein-Uhlenbeck process (the Singer model) ``db = -b / tau dt + sqrt(q) dW`` with
correlation time ``tau`` s and density q (m^2/s^5; stationary sd ``sqrt(q tau / 2)``), plus an
optional white-noise acceleration of density ``qw`` m^2/s^3 (rough forcing). Real forcing is
smooth (correlated over tenths of a second): white-noise acceleration alone states intervals of
v about twice too wide on the twin. ``log v_T`` is a local linear trend: ``ds = r dt + sqrt(q_s)
dW_s``, ``dr = sqrt(q_r) dW_r`` (a burning brand's v_T falls steadily; a plain random walk would
call every such decline improbable and, fitted jointly, bend the air mapping to flatten it).

Between frames the deterministic acceleration is taken as linear in time (``dt^2 (a0/3 +
a1/6)`` on p, ``dt (a0 + a1)/2`` on v); the random part is exact: the Singer transition
``F(dt, tau)`` of (p, v, b) per axis and its error covariance ``q Q_singer + qw Q_white``, whitened
by its inverse Cholesky factor (:func:`fbtrack.estimate.dynamics.drag_whitening`, precomputed per
frame pair and held by the model instance as ``F`` and ``Linv``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from fbtrack.errors import InputError
from fbtrack.estimate.chain import robust_chain
from fbtrack.estimate.dynamics import (
    G0,
    air_speed,
    drag_whitening,
    singer_matrices,
    white_covariance,
)
from fbtrack.estimate.models._base import AbstractProcessModel

__all__ = ["AbstractTunnelDragModel", "LOG_VT", "ACCEL", "RATE", "WHITE_OFF", "AIR_UNITS",
           "air_priors", "air_valid"]

LOG_VT = 6  # index of log v_T in the state
ACCEL = slice(7, 10)  # the random acceleration b
RATE = 10  # index of d(log v_T)/dt
#: White-acceleration densities below this (m^2/s^3) mean "no white part": held, not estimated.
WHITE_OFF = 1e-9
#: Units of the air mapping's coefficients (:data:`~fbtrack.estimate.dynamics.AIR_NAMES`).
AIR_UNITS = ("m/s per %", "m/s", "1", "1/m")


def air_priors(tunnel: Any) -> tuple[np.ndarray, np.ndarray]:
    """The tunnel file's prior (mean (4,), sd (4,)) of the air mapping's coefficients."""
    if tunnel is None:
        raise InputError("a tunnel-drag model needs a tunnel (its air mapping)")
    air = tunnel.air
    mean = np.array([air.fan_gain, air.fan_offset, air.core_factor, air.core_slope])
    sd = np.array([air.fan_gain_sd, air.fan_offset_sd, air.core_factor_sd, air.core_slope_sd])
    return mean, sd


def air_valid(theta: jnp.ndarray) -> jnp.ndarray:
    """A positive fan gain and core factor (the first four globals: the air mapping)."""
    return jnp.asarray(True) & (theta[0] > 0) & (theta[2] > 0)


def _drag_m_step(S: np.ndarray, dt: np.ndarray, tau: float, q0: float, qw0: float
                 ) -> tuple[float, float]:
    """Densities (q, qw) of one axis maximising ``sum_t -1/2 (log det Q_t + tr(Q_t^-1 S_t))``
    with ``Q_t = q Q_singer(dt_t) + qw Q_white(dt_t)``; ``S`` (n, 3, 3) the expected outer
    products of the unwhitened (p, v, b) errors, ``dt`` (n,)."""
    from scipy.optimize import minimize

    key = np.round(dt, 9)
    groups = []
    for h in np.unique(key):
        sel = key == h
        _, Qs = singer_matrices(np.array([h]), np.full(3, tau))
        groups.append((int(sel.sum()), S[sel].mean(0), Qs[0, 0], white_covariance([h])[0]))

    def f(z):
        a, b = np.exp(z)
        out = 0.0
        for n, Sg, Q1, Q2 in groups:
            Q = a * Q1 + b * Q2
            sign, ld = np.linalg.slogdet(Q)
            if sign <= 0:
                return 1e30
            out += n * (ld + np.trace(np.linalg.solve(Q, Sg)))
        return out

    z0 = np.log([max(q0, 1e-8), max(qw0, 1e-10)])
    sol = minimize(f, z0, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6,
                                                          "maxiter": 400})
    a, b = np.exp(np.clip(sol.x, np.log([1e-8, 1e-10]), None))
    return float(a), float(b)


class AbstractTunnelDragModel(AbstractProcessModel):
    """A brand in the tunnel's air with Singer forcing and a log v_T trend (module docstring).

    Final classes define the fields ``q`` (3,) m^2/s^5, ``qw`` (3,) m^2/s^3, ``tau`` (3,) s,
    ``qs`` (T-1, 2) the log v_T walk's densities (1/s, 1/s^3) per pair, ``F``, ``Linv``
    (T-1, 3, 3, 3) the Singer transitions and error whitening per pair and axis, and implement
    :meth:`acceleration` (the drag law), the globals (the air mapping first) and :meth:`valid`."""

    q: eqx.AbstractVar[jnp.ndarray]
    qw: eqx.AbstractVar[jnp.ndarray]
    tau: eqx.AbstractVar[jnp.ndarray]
    qs: eqx.AbstractVar[jnp.ndarray]
    F: eqx.AbstractVar[jnp.ndarray]
    Linv: eqx.AbstractVar[jnp.ndarray]

    state_names: ClassVar[tuple[str, ...]] = ("x", "y", "z", "vx", "vy", "vz", "log_v_T",
                                              "bx", "by", "bz", "log_v_T_rate")
    input_names: ClassVar[tuple[str, ...]] = ("fan",)
    needs_tunnel: ClassVar[bool] = True
    air_mapping: ClassVar[bool] = True
    #: Process-residual rows: the whitened (p, v, b) components, component-major over (x, y, z),
    #: then log v_T and its rate.
    noise_groups: ClassVar[dict[str, tuple[int, ...]]] = {
        "lateral": (0, 1, 3, 4, 6, 7), "vertical": (2, 5, 8), "log_vt": (9, 10)}
    n_accel_rows: ClassVar[int] = 9
    absent: ClassVar[tuple[str, ...]] = ()

    # --- setting up -------------------------------------------------------------------------

    @classmethod
    def check_gravity(cls, down: np.ndarray, stated: Any) -> None:
        if down[2] > -np.cos(np.deg2rad(1.0)):
            given = np.asarray(stated, float).tolist()
            raise InputError(f"the {cls.name} model's air flows along +z, so gravity must be "
                             f"along -z; [estimate] gravity is {given}")

    @classmethod
    def initial(cls, dt, settings, runs, spans, q=None, qs=None):
        qs_arr = np.tile(np.asarray(qs if qs is not None else
                                    [settings.q_log_vt, settings.q_log_vt_rate], float),
                         (len(dt), 1))
        for r, (k, n) in zip(runs, spans, strict=True):
            if r.known_v_T is not None:
                qs_arr[k:k + n - 1] = 1e-10  # a non-burning reference: constant v_T
        lat, ver = settings.accel_sd
        tau = np.full(3, float(settings.accel_time[0]))
        if q is None:  # Singer density from the stationary sd: sd^2 = q tau / 2.
            q = 2.0 * np.array([lat, lat, ver]) ** 2 / tau
        # The white part (if any) starts at a tenth of the smooth part's velocity diffusion.
        qw = np.full(3, 1e-12)
        if settings.accel_white:
            qw = 0.1 * np.asarray(q, float) * tau ** 2
        F, _ = singer_matrices(dt, tau)
        Linv = drag_whitening(dt, tau, q, qw)
        f = jnp.asarray
        return cls(q=f(np.asarray(q, float)), qw=f(qw), tau=f(tau), qs=f(qs_arr), F=f(F),
                   Linv=f(Linv))

    @classmethod
    def first_state_prior(cls, run, mean, w) -> None:
        w[LOG_VT] = 1.0
        w[ACCEL] = 0.5  # 2 m/s^2: any release transient
        w[RATE] = 2.0  # 0.5 /s
        if run.known_v_T is not None:
            vt, sd = run.known_v_T
            mean[LOG_VT] = np.log(vt)
            w[LOG_VT] = vt / sd
            w[RATE] = 1e4

    @classmethod
    def start_states(cls, x, acc, run, tunnel) -> np.ndarray:
        """log v_T from the drag balance of the smoothed path (smoothed over 2 s; the known v_T
        of a reference run), b zero (Gauss-Newton finds it in one step), the rate of log v_T."""
        from scipy.ndimage import uniform_filter1d

        T = len(x)
        u = np.asarray(tunnel.air_speed(x[:, 2], run.fan))
        vt = np.abs(u - x[:, 5]) / np.sqrt(np.clip(1.0 + acc[:, 2] / G0, 0.2, 5.0))
        vt = uniform_filter1d(np.clip(vt, 0.5, 30.0), size=min(T, 61), mode="nearest")
        if run.known_v_T is not None:
            vt[:] = run.known_v_T[0]
        rate = np.gradient(np.log(vt), run.times) if T > 1 else np.zeros(T)
        if run.known_v_T is not None:
            rate[:] = 0.0
        return np.concatenate([x, np.log(vt)[:, None], np.zeros((T, 3)), rate[:, None]], axis=1)

    def start_path(self, run, x, p_tri, sig, pairs, tunnel, theta0, down) -> np.ndarray:
        """Per axis the Singer smoother on the triangulated positions; log v_T from the drag
        balance of that path (the known v_T for a reference run, rate 0), the air mapping at its
        prior; then the vertical axis re-smoothed with that drag acceleration as the
        deterministic part, so that b is only what it does not explain."""
        from scipy.ndimage import uniform_filter1d

        T = len(run.times)
        dt = np.diff(run.times)
        proc_F = np.asarray(self.F)[pairs]
        proc_Linv = np.asarray(self.Linv)[pairs]

        def pieces(a):
            Li, F = proc_Linv[:, a], proc_F[:, a]
            return Li, -np.einsum("tij,tjk->tik", Li, F)

        def det_c(a_det):
            det = np.stack([dt * dt * (a_det[:-1] / 3.0 + a_det[1:] / 6.0),
                            0.5 * dt * (a_det[:-1] + a_det[1:]), np.zeros_like(dt)], axis=1)
            return np.einsum("tij,tj->ti", proc_Linv[:, 2], det)

        for a in range(3):
            P, N = pieces(a)
            s, _ = robust_chain(P, N, np.zeros((T - 1, 3)), p_tri[:, a], sig)
            x[:, a], x[:, 3 + a], x[:, 7 + a] = s[:, 0], s[:, 1], s[:, 2]
        if run.known_v_T is not None:
            vt = np.full(T, float(run.known_v_T[0]))
            rate = np.zeros(T)
        else:
            u = np.asarray(tunnel.air_speed(x[:, 2], run.fan), float)
            # Drag balance of the smoothed path: b_z is (so far) the whole vertical acceleration.
            vt = np.abs(u - x[:, 5]) / np.sqrt(np.clip(1.0 + x[:, 9] / G0, 0.2, 5.0))
            vt = uniform_filter1d(np.clip(vt, 0.5, 30.0), size=min(T, 61), mode="nearest")
            rate = np.gradient(np.log(vt), run.times)
        x[:, LOG_VT], x[:, RATE] = np.log(vt), rate
        P, N = pieces(2)
        for _ in range(2):  # a_det depends on v_z, which the re-smoothing moves a little
            u = np.asarray(tunnel.air_speed(x[:, 2], run.fan), float)
            rel = u - x[:, 5]
            a_det = G0 * (rel * np.abs(rel) / vt ** 2 - 1.0)
            s, _ = robust_chain(P, N, det_c(a_det), p_tri[:, 2], sig)
            x[:, 2], x[:, 5], x[:, 9] = s[:, 0], s[:, 1], s[:, 2]
        return x

    # --- dynamics ---------------------------------------------------------------------------

    def pair_args(self, dt):
        return (dt, self.qs, self.F, self.Linv)

    def pair_residual(self, x0, x1, u0, u1, theta, consts, dt, qs, F, Linv):
        """(11,) = the three whitened components of (p, v, b) for x, y, z (component-major:
        ``[c0_x, c0_y, c0_z, c1_x, ...]``), then log v_T (trapezoid of the rate) and its rate;
        ``qs`` (2,) this pair's log v_T densities, ``F``, ``Linv`` (3, 3, 3) its Singer
        transition and error whitening (densities folded in)."""
        a0 = self.acceleration(x0, u0, theta, consts)
        a1 = self.acceleration(x1, u1, theta, consts)
        s0 = jnp.stack([x0[:3], x0[3:6], x0[ACCEL]], axis=-1)  # (axis, component)
        s1 = jnp.stack([x1[:3], x1[3:6], x1[ACCEL]], axis=-1)
        det = jnp.stack([dt * dt * (a0 / 3.0 + a1 / 6.0), 0.5 * dt * (a0 + a1),
                         jnp.zeros_like(a0)], axis=-1)
        e = s1 - jnp.einsum("aij,aj->ai", F, s0) - det
        w = jnp.einsum("aij,aj->ai", Linv, e)  # (3 axes, 3 components)
        ds = x1[LOG_VT] - x0[LOG_VT] - 0.5 * dt * (x0[RATE] + x1[RATE])
        walk = jnp.stack([ds / jnp.sqrt(qs[0] * dt), (x1[RATE] - x0[RATE]) / jnp.sqrt(qs[1] * dt)])
        return jnp.concatenate([w.T.reshape(-1), walk])

    # --- process noise ----------------------------------------------------------------------

    def with_noise(self, dt: np.ndarray, q: np.ndarray, qw: np.ndarray,
                   tau: np.ndarray | None = None) -> AbstractTunnelDragModel:
        """The model with new random-acceleration densities ``q`` (smooth, m^2/s^5), ``qw``
        (white, m^2/s^3) and optionally correlation times ``tau`` (3,) s: the Singer
        transitions and the whitening are recomputed (numpy, O(T))."""
        tau = np.asarray(self.tau, float) if tau is None else np.asarray(tau, float)
        F, _ = singer_matrices(dt, tau)
        Linv = drag_whitening(dt, tau, q, qw)
        return eqx.tree_at(lambda m: (m.F, m.Linv, m.q, m.qw, m.tau), self,
                           (jnp.asarray(F), jnp.asarray(Linv), jnp.asarray(q, dtype=float),
                            jnp.asarray(qw, dtype=float), jnp.asarray(tau)))

    def em_update(self, r2, W2, w, dt, update_trend):
        """Without a white part (``qw`` below :data:`WHITE_OFF`) the Singer density of each axis
        is a plain scale of its whitened (p, v, b) errors; with one, the expected moments are
        unwhitened per axis and both densities fitted (:func:`_drag_m_step`)."""
        q = np.array(self.q, float)
        qw = np.array(self.qw, float)
        if w.sum() >= 10:
            if np.all(qw < WHITE_OFF):
                for a in range(3):  # a pure scale of the whitened (p, v, b) errors
                    q[a] *= np.mean([np.mean(r2[w, 3 * c + a]) for c in range(3)])
            else:
                L = np.linalg.inv(np.asarray(self.Linv)[w])  # (n, 3 axes, 3, 3)
                tau = np.asarray(self.tau, float)
                for a in range(3):
                    idx = [a, 3 + a, 6 + a]
                    Wa = W2[w][:, idx][:, :, idx]
                    S = np.einsum("nij,njk,nlk->nil", L[:, a], Wa, L[:, a])
                    q[a], qw[a] = _drag_m_step(S, np.asarray(dt)[w], float(tau[a]), q[a], qw[a])
        qs = np.array(self.qs, float)
        if update_trend:
            free = w & (qs[:, 0] > 1e-9)  # reference runs keep their constant v_T
            if free.sum() >= 10:
                qs[free, 0] *= np.mean(r2[free, -2])
                qs[free, 1] *= np.mean(r2[free, -1])
            qs[free] = np.maximum(qs[free], 1e-9)  # a scale EM drives to zero stays representable
        return eqx.tree_at(lambda m: (m.q, m.qs, m.qw), self,
                           (jnp.asarray(q), jnp.asarray(qs), jnp.asarray(qw)))

    def log_normaliser(self, w, dt) -> list[float]:
        # The densities are folded into Linv; the log v_T walk is whitened by sqrt(q_s dt).
        Li = np.asarray(self.Linv)[w]
        return [float(np.sum(np.log(np.abs(np.diagonal(Li, axis1=-2, axis2=-1))))),
                -(0.5 * float(np.sum(np.log(np.asarray(self.qs)[w]
                                            * np.asarray(dt)[w, None]))))]

    def trend_free(self, proc_w) -> np.ndarray:
        return (np.asarray(proc_w) > 0) & (np.asarray(self.qs)[:, 0] > 1e-9)

    def _white_on(self) -> bool:
        return bool(np.any(np.asarray(self.qw) >= WHITE_OFF))

    def pack(self, free, update_trend) -> list[np.ndarray]:
        parts = [np.log(np.asarray(self.q, float))]
        if self._white_on():
            parts.append(np.log(np.asarray(self.qw, float)))
        if update_trend and free.any():
            parts.append(np.log(np.asarray(self.qs, float)[free][0]))
        return parts

    def unpack(self, theta, dt, free, update_trend):
        q = np.exp(theta[0:3])
        k = 3
        if self._white_on():
            m = self.with_noise(dt, q, np.exp(theta[k:k + 3]))
            k += 3
        else:
            m = self.with_noise(dt, q, np.asarray(self.qw))
        qs = np.array(m.qs, float)
        if update_trend and free.any():
            qs[free] = np.exp(theta[k:k + 2])
        return eqx.tree_at(lambda mm: (mm.q, mm.qs), m, (jnp.asarray(q), jnp.asarray(qs)))

    def scale_names(self, free, update_trend) -> list[str]:
        names = [f"q_{a}" for a in "xyz"]
        if self._white_on():
            names += [f"q_white_{a}" for a in "xyz"]
        if update_trend and free.any():
            names += ["q_log_vt", "q_log_vt_rate"]
        return names

    def correlation_times(self, settings) -> tuple[float, ...]:
        return tuple(float(t) for t in settings.accel_time)

    def with_correlation_time(self, dt, tau):
        """The smooth forcing's correlation time set to ``tau`` s, its density rescaled so that
        its velocity diffusion ``q tau^2`` is kept."""
        t0 = np.asarray(self.tau, float)
        q = np.asarray(self.q) * (t0 / tau) ** 2
        return self.with_noise(dt, q, np.asarray(self.qw), np.full(3, float(tau)))

    def noise_summary(self, tau, proc_w) -> dict[str, float]:
        qd = {"q_x": float(self.q[0]), "q_y": float(self.q[1]), "q_z": float(self.q[2]),
              "accel_time": tau}
        for a, n in enumerate("xyz"):
            qd[f"accel_sd_{n}"] = float(np.sqrt(self.q[a] * tau / 2.0))
            qd[f"q_white_{n}"] = float(self.qw[a])
        qs = np.asarray(self.qs)[np.asarray(proc_w) > 0]
        qd["q_log_vt"] = float(np.max(qs[:, 0])) if len(qs) else float("nan")
        qd["q_log_vt_rate"] = float(np.max(qs[:, 1])) if len(qs) else float("nan")
        return qd

    def noise_notes(self, status, values) -> list[str]:
        return []  # the random acceleration is the model's own (what the drag law omits)

    # --- reported quantities ----------------------------------------------------------------

    def derived(self, x, inputs, theta, consts):
        return {"v_T": np.exp(x[..., LOG_VT]),
                "air_speed": np.asarray(air_speed(x[..., 2], inputs[..., 0], theta[:4],
                                                  consts))}

    def laplace_derived(self, x, P, cross, P_glob, phys, glob_sd, inputs, theta, consts):
        """v_T lognormal (from log v_T's sd); the air speed by the delta method with the height
        and the air-mapping coefficients (their posterior correlation with z included)."""
        from scipy.stats import norm

        from fbtrack.estimate.quantities import LEVELS, gaussian_columns

        out: dict[str, np.ndarray] = {}
        sd = np.sqrt(np.clip(P[:, LOG_VT, LOG_VT], 0, None))
        for suffix, p in LEVELS.items():
            out["v_T" + suffix] = np.exp(x[:, LOG_VT] + norm.ppf(p) * sd)
        coef = theta[:4]
        fan = inputs[:, 0]
        u = np.asarray(air_speed(jnp.asarray(x[:, 2]), jnp.asarray(fan), jnp.asarray(coef),
                                 jnp.asarray(consts)))
        dz = np.asarray(jax.vmap(jax.grad(lambda z, f: air_speed(z, f, coef, consts)))(
            jnp.asarray(x[:, 2]), jnp.asarray(fan)))
        dc = np.asarray(jax.vmap(jax.grad(lambda c, z, f: air_speed(z, f, c, consts)),
                                 in_axes=(None, 0, 0))(jnp.asarray(coef), jnp.asarray(x[:, 2]),
                                                       jnp.asarray(fan)))
        dc = dc * glob_sd[None, :4]  # per whitened air global
        var = dz ** 2 * P[:, 2, 2]
        air_idx = slice(phys.start, phys.start + 4)
        Pa = P_glob[air_idx, air_idx]
        ca = cross[:, 2, air_idx]
        var = var + 2 * dz * np.einsum("ti,ti->t", ca, dc) + np.einsum(
            "ti,ij,tj->t", dc, Pa, dc)
        gaussian_columns("air_speed", u, np.sqrt(np.clip(var, 0, None)), out)
        return out

    def widen_derived(self, out, bad, z, z_lo, z_hi, inputs, theta, consts) -> None:
        """v_T and the air speed widened by the range of ``u(z')/u(z)`` over the heights the
        brand may be at (the fitted v_T follows the air speed at the assumed height)."""
        fan = jnp.asarray(inputs[bad, 0])
        coef, c = jnp.asarray(theta[:4]), jnp.asarray(consts)
        u0 = np.asarray(air_speed(jnp.asarray(z), fan, coef, c))
        ulo = np.asarray(air_speed(jnp.asarray(z_lo), fan, coef, c))
        uhi = np.asarray(air_speed(jnp.asarray(z_hi), fan, coef, c))
        rmin = np.minimum(ulo, uhi) / u0
        rmax = np.maximum(ulo, uhi) / u0
        for n in ("v_T", "air_speed"):
            for suffix in ("_lo90", "_lo95"):
                col = out[n + suffix].to_numpy().copy()
                col[bad] = np.minimum(col[bad], col[bad] * rmin)
                out[n + suffix] = col
            for suffix in ("_hi90", "_hi95"):
                col = out[n + suffix].to_numpy().copy()
                col[bad] = np.maximum(col[bad], col[bad] * rmax)
                out[n + suffix] = col
