"""Fitting a 3-DOF transport model's drag and burning parameters to one measured flight.

The data are a measured path: positions at times with their covariance (the estimator's
posterior path: per-time 3 x 3 blocks, marginal standard deviations, or one full covariance of
the stacked positions when the time correlation of the smoother is known). The model is a
:class:`~fbtrack.transport.dynamics3dof.PointMass3DOF` in a given air field, its mass ``m0``,
reference area and shrink exponent known (the sample was weighed and measured), and these
parameters free, on unconstrained scales:

==================  ==========================================  ==============================
name                meaning                                     scale fitted
==================  ==========================================  ==============================
``cd``              drag coefficient on ``area0``               ``log cd``
``t_flame_out``     flame-out time, s                           ``log t_f``
``t_burnout``       burnout time, s                             ``log (t_b - t_f)``
``char_fraction``   ``m_char / m0``                             ``logit``
``ash_fraction``    ``m_ash / m0`` (< ``char_fraction``)        ``logit (m_ash / m_char)``
``x0``, ``v0``      initial position (m) and velocity (m/s)     as they are
==================  ==========================================  ==============================

The whitened residuals ``L^-1 (p_model(t_k) - p_k)`` (``L L^T`` the data covariance) are
minimised with optimistix's Levenberg-Marquardt (forward-mode derivatives through diffrax, RK4 at
a fixed step so the objective is smooth); the Laplace covariance is ``(J^T J)^-1`` at the optimum
on the fitted scale, carried to the natural parameters and to ``v_T(t)`` by the delta method.
A burning-law parameter the data do not constrain (e.g. burnout after the flight ends) shows as
a large standard deviation, not as an error.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from fbtrack.errors import InputError
from fbtrack.transport.air import StillAir
from fbtrack.transport.burning import BurnLaw
from fbtrack.transport.dynamics3dof import PointMass3DOF
from fbtrack.transport.integrate import enable_x64, simulate

__all__ = ["FlightData", "TransportFit", "fit_3dof", "PARAMETERS", "parameters_table"]

#: The natural parameters of a fit, in order (then x0 (3) and v0 (3)).
PARAMETERS = ("cd", "t_flame_out", "t_burnout", "char_fraction", "ash_fraction")
_STATE = ("x0", "y0", "z0", "vx0", "vy0", "vz0")


@dataclass(frozen=True)
class FlightData:
    """A measured path: ``times`` (K,) s, ``positions`` (K, 3) m (tunnel frame) and their
    covariance: ``covariance`` (K, 3, 3) per-time blocks, or (3K, 3K) of the stacked
    positions (row ``3k + i`` is coordinate i at time k)."""

    times: np.ndarray
    positions: np.ndarray
    covariance: np.ndarray

    def __post_init__(self) -> None:
        t, p, c = (np.asarray(a, float) for a in (self.times, self.positions, self.covariance))
        k = len(t)
        if t.ndim != 1 or k < 3 or p.shape != (k, 3):
            raise InputError(f"flight data: need times (K,) and positions (K, 3), K >= 3, got "
                             f"{t.shape} and {p.shape}")
        if np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)) or not np.all(np.isfinite(p)):
            raise InputError("flight data: times must increase strictly; all values finite")
        if c.shape not in ((k, 3, 3), (3 * k, 3 * k)):
            raise InputError(f"flight data: covariance must be (K, 3, 3) or (3K, 3K), got "
                             f"{c.shape}")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "covariance", c)

    @classmethod
    def from_sd(cls, times: Any, positions: Any, sd: Any) -> FlightData:
        """Independent errors of standard deviation ``sd`` (K, 3) or (3,) m."""
        t = np.asarray(times, float)
        s = np.broadcast_to(np.asarray(sd, float), (len(t), 3))
        return cls(t, np.asarray(positions, float), np.einsum("ki,ij->kij", s**2, np.eye(3)))

    @classmethod
    def from_trajectory(cls, table: Any, stride: int = 1) -> FlightData:
        """From the estimator's ``trajectory.csv`` table (``fbtrack.io.results.read_trajectory``):
        medians as positions, ``(hi90 - lo90) / 3.29`` as standard deviations, every
        ``stride``-th row. The CSV has marginal intervals only; the smoother's errors are
        correlated in time, so take ``stride`` about their correlation time in frames, or the
        fitted intervals come out too narrow."""
        rows = table.iloc[::stride]
        t = rows["time"].to_numpy(float)
        pos = np.stack([rows[c].to_numpy(float) for c in ("x", "y", "z")], 1)
        sd = np.stack([(rows[f"{c}_hi90"] - rows[f"{c}_lo90"]).to_numpy(float) / 3.29
                       for c in ("x", "y", "z")], 1)
        if not np.all(np.isfinite(sd) & (sd > 0)):
            raise InputError("trajectory table: the x/y/z 90 % intervals are needed (finite, "
                             "non-zero) for the data covariance")
        return cls.from_sd(t, pos, sd)


class TransportFit(eqx.Module):
    """A 3-DOF fit: ``names`` of the parameters; ``values`` (P,) natural units; ``covariance``
    (P, P) Laplace covariance of ``values`` (delta method from the fitted scale); ``sd`` (P,);
    ``model`` the fitted :class:`PointMass3DOF`; ``y0`` (6,) fitted initial state;
    ``chi2`` the sum of squared whitened residuals, ``n_data`` their number; ``theta`` (P,) and
    ``theta_covariance`` (P, P) on the fitted (unconstrained) scale; ``converged``."""

    names: tuple[str, ...] = eqx.field(static=True)
    values: jax.Array
    covariance: jax.Array
    sd: jax.Array
    model: PointMass3DOF
    y0: jax.Array
    chi2: jax.Array
    n_data: int = eqx.field(static=True)
    theta: jax.Array
    theta_covariance: jax.Array
    converged: jax.Array

    def value(self, name: str) -> float:
        """A parameter's fitted value (natural units)."""
        return float(self.values[self.names.index(name)])

    def interval(self, name: str, level: float = 0.90) -> tuple[float, float]:
        """Central Laplace interval of a parameter on its fitted scale, in natural units
        (asymmetric where the scale is a log or logit)."""
        from scipy.stats import norm

        i = self.names.index(name)
        z = float(norm.ppf(0.5 + level / 2))
        half = z * float(jnp.sqrt(self.theta_covariance[i, i]))
        lo, hi = self.theta.at[i].add(-half), self.theta.at[i].add(half)
        return (float(_natural(lo, self._m0())[i]), float(_natural(hi, self._m0())[i]))

    def _m0(self) -> jax.Array:
        return jnp.asarray(self.model.burn.m0)

    def terminal_velocity(self, t: Any) -> tuple[jax.Array, jax.Array]:
        """Fitted still-air ``v_T(t)`` (m/s) at times ``t`` (M,) s and its Laplace standard
        deviation (M,)."""
        t = jnp.asarray(t, dtype=jnp.float64)
        base = self.model

        def vt(theta: jax.Array) -> jax.Array:
            return _model(theta, base).terminal_velocity(t)

        jac = jax.jacfwd(vt)(self.theta)
        var = jnp.einsum("mi,ij,mj->m", jac, self.theta_covariance, jac)
        return vt(self.theta), jnp.sqrt(var)


def _natural(theta: jax.Array, m0: jax.Array) -> jax.Array:
    """Natural parameters (P,) from the fitted scale (m0 unused; kept for a mass-scaled form)."""
    cd = jnp.exp(theta[0])
    t_f = jnp.exp(theta[1])
    t_b = t_f + jnp.exp(theta[2])
    char = jax.nn.sigmoid(theta[3])
    ash = char * jax.nn.sigmoid(theta[4])
    return jnp.concatenate([jnp.stack([cd, t_f, t_b, char, ash]), theta[5:]])


def _model(theta: jax.Array, base: PointMass3DOF) -> PointMass3DOF:
    nat = _natural(theta, base.burn.m0)
    m0 = jnp.asarray(base.burn.m0)
    burn = BurnLaw.from_phases(m0, nat[3] * m0, nat[4] * m0, nat[1], nat[2],
                               jnp.asarray(base.burn.shrink_exponent))
    return PointMass3DOF(burn=burn, cd=nat[0], area0=base.area0, rho=base.rho,
                         gravity=base.gravity)


def _theta0(guess: dict[str, float], y0: np.ndarray) -> np.ndarray:
    char = guess["char_fraction"]
    ratio = guess["ash_fraction"] / char
    return np.concatenate([[np.log(guess["cd"]), np.log(guess["t_flame_out"]),
                            np.log(guess["t_burnout"] - guess["t_flame_out"]),
                            np.log(char / (1 - char)), np.log(ratio / (1 - ratio))], y0])


def _whitening(cov: np.ndarray, k: int) -> jax.Array:
    """(K, 3, 3) inverse Cholesky factors of per-time blocks, or the (3K, 3K) lower Cholesky
    factor of a full covariance (told apart by shape in :func:`_whiten`)."""
    if cov.shape == (k, 3, 3):
        return jnp.asarray(np.linalg.inv(np.linalg.cholesky(cov)))
    return jnp.asarray(np.linalg.cholesky(cov))


def _whiten(w: jax.Array, r: jax.Array) -> jax.Array:
    """Whitened residuals (3K,) of residuals (K, 3)."""
    if w.ndim == 3:
        return jnp.einsum("kij,kj->ki", w, r).reshape(-1)
    return jax.scipy.linalg.solve_triangular(w, r.reshape(-1), lower=True)


class _Problem(eqx.Module):
    """What the residuals need besides the parameters (a module-level function of these, so
    that optimistix and jax.jacfwd compile it once for all fits of one shape)."""

    base: PointMass3DOF
    air: Any
    t: jax.Array
    observed: jax.Array
    whitening: jax.Array
    dt: float = eqx.field(static=True)
    steps: int = eqx.field(static=True)


def _residuals(theta: jax.Array, pb: _Problem) -> jax.Array:
    res = simulate(_model(theta, pb.base), theta[5:], pb.t, pb.air, solver="rk4", dt=pb.dt,
                   max_steps=pb.steps, adjoint="forward")
    return _whiten(pb.whitening, res.position - pb.observed)


@eqx.filter_jit
def _laplace(theta: jax.Array, pb: _Problem) -> tuple[jax.Array, jax.Array]:
    jac = jax.jacfwd(_residuals)(theta, pb)
    r = _residuals(theta, pb)
    return jnp.linalg.inv(jac.T @ jac), jnp.sum(r * r)


def fit_3dof(data: FlightData, model: PointMass3DOF, air: Any = None, *,
             guess: dict[str, float] | None = None, y0: Any = None, dt: float = 0.005,
             rtol: float = 1e-8, atol: float = 1e-8, max_steps: int = 200) -> TransportFit:
    """Fit drag and burning parameters (module docstring) of ``model`` to ``data``.

    Parameters
    ----------
    data:
        The measured path (:class:`FlightData`); the fit starts at ``data.times[0]``.
    model:
        The 3-DOF model: its ``burn.m0``, ``burn.shrink_exponent``, ``area0``, ``rho`` and
        ``gravity`` are kept; its C_d and phase parameters are the starting guess unless
        ``guess`` gives them.
    air:
        Air field ``air(t, x)`` (default still air).
    guess:
        Starting values by name (:data:`PARAMETERS`).
    y0:
        Starting initial state (6,); default the first position and a finite-difference
        velocity of the data.
    dt:
        RK4 step of the model (s).
    rtol, atol, max_steps:
        Levenberg-Marquardt tolerances and step limit.
    """
    enable_x64()
    air = air if air is not None else StillAir()
    t = jnp.asarray(data.times)
    k = len(data.times)
    b = model.burn
    start = {"cd": float(model.cd), "t_flame_out": float(b.t_flame_out),
             "t_burnout": float(b.t_burnout), "char_fraction": float(b.m_char / b.m0),
             "ash_fraction": float(b.m_ash / b.m0)}
    start.update(guess or {})
    unknown = set(start) - set(PARAMETERS)
    if unknown:
        raise ValueError(f"unknown parameter(s) in guess: {sorted(unknown)} (known: "
                         f"{PARAMETERS})")
    if not 0 < start["ash_fraction"] < start["char_fraction"] < 1:
        raise ValueError("guess: need 0 < ash_fraction < char_fraction < 1")
    if not 0 < start["t_flame_out"] < start["t_burnout"]:
        raise ValueError("guess: need 0 < t_flame_out < t_burnout (s); for a flight that does "
                         "not burn out, guess a burnout after its end")
    if y0 is None:
        p = data.positions
        v = (p[1] - p[0]) / (data.times[1] - data.times[0])
        y0 = np.concatenate([p[0], v])
    theta0 = jnp.asarray(_theta0(start, np.asarray(y0, float)))
    steps = int(np.ceil((data.times[-1] - data.times[0]) / dt * (1 + 1e-9))) + 2
    pb = _Problem(base=model, air=air, t=t, observed=jnp.asarray(data.positions),
                  whitening=_whitening(data.covariance, k), dt=float(dt), steps=steps)
    # theta (P,) -> whitened residuals, no aux.
    solver: optx.LevenbergMarquardt[jax.Array, jax.Array, None] = optx.LevenbergMarquardt(
        rtol=rtol, atol=atol)
    sol: optx.Solution[jax.Array, None] = optx.least_squares(
        _residuals, solver, theta0, args=pb, max_steps=max_steps, throw=False)
    theta = sol.value
    cov_theta, chi2 = _laplace(theta, pb)
    m0 = jnp.asarray(model.burn.m0)
    nat_jac = jax.jacfwd(lambda th: _natural(th, m0))(theta)
    cov = nat_jac @ cov_theta @ nat_jac.T
    values = _natural(theta, m0)
    return TransportFit(names=PARAMETERS + _STATE, values=values, covariance=cov,
                        sd=jnp.sqrt(jnp.diag(cov)), model=_model(theta, model), y0=theta[5:],
                        chi2=chi2, n_data=3 * k, theta=theta,
                        theta_covariance=cov_theta,
                        converged=jnp.asarray(sol.result == optx.RESULTS.successful))


def parameters_table(fit: Any, level: float = 0.90) -> Any:
    """One row per fitted parameter of a 3-DOF (:class:`TransportFit`) or 6-DOF
    (:class:`fbtrack.transport.fit6dof.Fit6DOF`) fit: ``name, value, sd, lo, hi, level``
    (natural units; ``lo``/``hi`` the fit's central Laplace interval at ``level`` on its fitted
    scale, ``fit.interval``: asymmetric where the scale is a log or logit, symmetric for the
    initial state); then the fit's ``chi2``, ``n_data`` and ``converged`` as rows of their own
    (value only). The table ``fbtrack compare --model 3dof|6dof`` writes."""
    import pandas as pd

    rows = []
    for i, name in enumerate(fit.names):
        lo, hi = fit.interval(name, level)
        rows.append({"name": name, "value": float(fit.values[i]), "sd": float(fit.sd[i]),
                     "lo": lo, "hi": hi, "level": level})
    rows += [{"name": "chi2", "value": float(fit.chi2)},
             {"name": "n_data", "value": float(fit.n_data)},
             {"name": "converged", "value": float(bool(fit.converged))}]
    return pd.DataFrame(rows)
