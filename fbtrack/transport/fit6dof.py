"""Fitting a 6-DOF transport model's aerodynamic coefficients to one measured flight (the
centre's path only: the orientation is not measured).

The model is a :class:`~fbtrack.transport.dynamics6dof.RigidBody6DOF` with the cross-flow law
(:class:`~fbtrack.transport.coefficients.CrossFlow`); its mass, size, burning law, inertia law,
air density and air field are known (the sample was weighed and measured, the tunnel's air
fitted). Free, on log scales (all positive):

==============  =====================================================================
``ca0``         axial-force coefficient along the reference axis (a slab's face-on drag)
``cn90``        normal-force coefficient across it (a slab's edge-on drag)
``cm1``         moment amplitude, ``C_m = cm1 sin(2 alpha)`` (turns the face to the wind)
``damping_cd``  strip drag coefficient of the rotational damping
==============  =====================================================================

and, where the burning law is not known (:data:`BURN`, the scales of
:func:`fbtrack.transport.fit.fit_3dof`: ``log t_flame_out``, ``log (t_burnout - t_flame_out)``,
``logit char_fraction``, ``logit (ash_fraction / char_fraction)``; the law rebuilt by
:meth:`~fbtrack.transport.burning.BurnLaw.from_phases` from the sample's known ``m0``), the
burning phases: a tumbling flight's path depends on its mass history as strongly as on its
coefficients (experiments/transport_6dof_twin, fourth pass: the built-in bark phases in place
of the true ones put the true coefficients and state at chi^2 3e6 instead of 63 on 264 pixel
residuals). Any subset of them (``free``; the others held at the model's values), and the
initial state as
nuisance parameters: position ``x0`` (3) m, velocity ``v0`` (3) m/s, the orientation as a
rotation vector ``rv`` (3) rad applied to a reference quaternion (``q0 = q_ref (x) q(rv)``, so
the parameterisation is regular near the start) and the body angular velocity ``om0`` (3)
rad/s: 12 nuisance parameters.

The whitened residuals ``L^-1 (p_model(t_k) - p_k)`` (``L L^T`` the data covariance, as
:func:`fbtrack.transport.fit.fit_3dof`) are minimised with optimistix's Levenberg-Marquardt
(forward-mode derivatives through diffrax, RK4 at a fixed step; in the search the parameters
scaled by the Jacobian's column norms at each solve's start, see :func:`_solve`); the Laplace
covariance is ``(J^T J)^-1`` at the optimum. A tumbling body's path depends strongly on its initial
orientation and spin, and the least-squares surface has many local minima:
:func:`fit_6dof_restarts` runs several given starts and keeps the lowest chi^2;
:func:`fit_6dof_search` needs no knowledge of the orientation (starts uniform over SO(3) times
spin axes, screened on a prefix of the path, the best few carried on to all of it).

The data are the estimator's path (:class:`~fbtrack.transport.fit.FlightData`) or the 2D
detections through the cameras (:class:`PixelData`): the estimator's smoother passes only ~5 %
of a tumbling slab's few-mm lateral flutter (experiments/transport_6dof_twin), the signature
that sets ``cm1``, so a fit to its path sees a calmer flight than the cameras did.

The log evidence of the Laplace approximation (:attr:`Fit6DOF.log_evidence`, with
stated flat priors) lets a 6-DOF fit be compared with a 3-DOF one on the same data.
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
from fbtrack.transport.coefficients import CrossFlow
from fbtrack.transport.dynamics6dof import RigidBody6DOF, quaternion_multiply
from fbtrack.transport.fit import FlightData, _whiten, _whitening, parameters_table
from fbtrack.transport.integrate import enable_x64, simulate

__all__ = ["AERO", "BURN", "FITTABLE", "NUISANCE", "SPIN_AXES", "PixelData", "Fit6DOF",
           "fit_6dof", "fit_6dof_restarts", "fit_6dof_search", "search_starts",
           "uniform_orientations", "aero_values", "with_aero", "burn_values", "with_parameters",
           "model_table_6dof", "parameters_table", "parameters_table_6dof"]

#: The aerodynamic parameters a 6-DOF fit can free, in order.
AERO = ("ca0", "cn90", "cm1", "damping_cd")
#: The burning parameters a 6-DOF fit can free, in order (the 3-DOF fit's, same scales).
BURN = ("t_flame_out", "t_burnout", "char_fraction", "ash_fraction")
#: Every parameter a 6-DOF fit can free.
FITTABLE = AERO + BURN
#: The nuisance parameters (initial state), in order.
NUISANCE = ("x0", "y0", "z0", "vx0", "vy0", "vz0", "rvx", "rvy", "rvz", "omx0", "omy0", "omz0")


def aero_values(model: RigidBody6DOF) -> dict[str, float]:
    """The model's :data:`AERO` values by name (its law must be :class:`CrossFlow`)."""
    _check_model(model)
    a = model.aero
    return {"ca0": float(a.ca0), "cn90": float(a.cn90), "cm1": float(a.cm1),
            "damping_cd": float(model.damping_cd)}


def with_aero(model: RigidBody6DOF, values: dict[str, Any]) -> RigidBody6DOF:
    """``model`` with some :data:`AERO` values replaced (jax-traceable)."""
    out = model
    for name, v in values.items():
        if name == "damping_cd":
            out = eqx.tree_at(lambda m: m.damping_cd, out, v)
        elif name in ("ca0", "cn90", "cm1"):
            out = eqx.tree_at(lambda m, n=name: getattr(m.aero, n), out, v)
        else:
            raise ValueError(f"unknown aerodynamic parameter {name!r} (known: {AERO})")
    return out


def burn_values(model: RigidBody6DOF) -> dict[str, float]:
    """The model's burning law as :data:`BURN` values by name (times s, mass fractions of m0)."""
    b = model.burn
    m0 = float(b.m0)
    return {"t_flame_out": float(b.t_flame_out), "t_burnout": float(b.t_burnout),
            "char_fraction": float(b.m_char) / m0, "ash_fraction": float(b.m_ash) / m0}


def with_parameters(model: RigidBody6DOF, values: dict[str, Any]) -> RigidBody6DOF:
    """``model`` with some :data:`FITTABLE` values replaced (jax-traceable): the coefficients
    as :func:`with_aero`; where any :data:`BURN` value is given, the burning law rebuilt by
    :meth:`~fbtrack.transport.burning.BurnLaw.from_phases` (the model's ``m0`` and shrink
    exponent, its other phases where not given)."""
    from fbtrack.transport.burning import BurnLaw

    aero = {n: v for n, v in values.items() if n not in BURN}
    out = with_aero(model, aero)
    burn = {n: v for n, v in values.items() if n in BURN}
    if burn:
        b = model.burn
        m0 = jnp.asarray(b.m0)
        full = {"t_flame_out": b.t_flame_out, "t_burnout": b.t_burnout,
                "char_fraction": b.m_char / m0, "ash_fraction": b.m_ash / m0, **burn}
        law = BurnLaw.from_phases(m0, full["char_fraction"] * m0, full["ash_fraction"] * m0,
                                  jnp.asarray(full["t_flame_out"]),
                                  jnp.asarray(full["t_burnout"]),
                                  jnp.asarray(b.shrink_exponent))
        out = eqx.tree_at(lambda m: m.burn, out, law)
    return out


def _logit(x: Any) -> Any:
    return np.log(x / (1.0 - x))


def _to_scale(free: tuple[str, ...], values: dict[str, float]) -> np.ndarray:
    """The fitted scale (F,) of natural values (module docstring; log for the coefficients)."""
    out = []
    for n in free:
        v = values[n]
        if n == "t_flame_out":
            out.append(np.log(v))
        elif n == "t_burnout":
            out.append(np.log(v - values["t_flame_out"]))
        elif n == "char_fraction":
            out.append(_logit(v))
        elif n == "ash_fraction":
            out.append(_logit(v / values["char_fraction"]))
        else:
            out.append(np.log(v))
    return np.asarray(out, float)


def _natural(theta: Any, free: tuple[str, ...], fixed: Any, xp: Any = jnp) -> dict[str, Any]:
    """Natural values by name of the fitted scale ``theta`` (F,) of ``free``; ``fixed``
    (len(FITTABLE),) the model's values of every :data:`FITTABLE` (for the phases a free one
    is measured from: t_burnout after t_flame_out, ash as a fraction of char). ``xp``: numpy or
    jax.numpy."""
    th = {n: theta[i] for i, n in enumerate(free)}
    fx = {n: fixed[i] for i, n in enumerate(FITTABLE)}

    def sig(z: Any) -> Any:
        return 1.0 / (1.0 + xp.exp(-z))

    out = {n: xp.exp(th[n]) for n in free if n in AERO}
    t_f = xp.exp(th["t_flame_out"]) if "t_flame_out" in th else fx["t_flame_out"]
    char = sig(th["char_fraction"]) if "char_fraction" in th else fx["char_fraction"]
    for n in free:
        if n == "t_flame_out":
            out[n] = t_f
        elif n == "t_burnout":
            out[n] = t_f + xp.exp(th[n])
        elif n == "char_fraction":
            out[n] = char
        elif n == "ash_fraction":
            out[n] = char * sig(th[n])
    if any(n in BURN for n in free):   # the phases held fixed follow a moved one
        for n in BURN:
            out.setdefault(n, fx[n] if n != "t_burnout" else xp.maximum(fx[n], t_f + 1e-3))
        out["ash_fraction"] = xp.minimum(out["ash_fraction"], 0.999 * out["char_fraction"])
    return out


def _natural_np(theta: np.ndarray, free: tuple[str, ...], fixed: np.ndarray) -> np.ndarray:
    """:func:`_natural` (numpy) as an array (F,) in ``free``'s order."""
    nat = _natural(np.asarray(theta, float), free, np.asarray(fixed, float), xp=np)
    return np.array([float(nat[n]) for n in free])


def _check_model(model: Any) -> None:
    if not isinstance(model, RigidBody6DOF) or not isinstance(model.aero, CrossFlow):
        raise InputError("a 6-DOF fit needs a RigidBody6DOF with the cross-flow coefficient "
                         "law (coefficients = 'crossflow')")


class _Problem(eqx.Module):
    base: RigidBody6DOF
    air: Any
    q_ref: jax.Array
    t: jax.Array
    observed: jax.Array
    whitening: jax.Array
    mask: jax.Array
    row_times: jax.Array
    prior_weight: jax.Array
    prior_mean: jax.Array
    fixed: jax.Array
    t_stop: jax.Array
    free: tuple[str, ...] = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    steps: int = eqx.field(static=True)
    pixels: Any = None


class _Pixels(eqx.Module):
    """Per detection (N,): the index of its save time, its camera's K (N, 3, 3) px and pose
    R (N, 3, 3), t (N, 3) m (``p_cam = R p + t``)."""

    time_index: jax.Array
    K: jax.Array
    R: jax.Array
    t: jax.Array

    def project(self, positions: jax.Array) -> jax.Array:
        """Undistorted pixels (N, 2) of the model's positions (T, 3) at the detections."""
        pc = jnp.einsum("nij,nj->ni", self.R, positions[self.time_index]) + self.t
        xy = pc[:, :2] / pc[:, 2:3]
        return jnp.einsum("nij,nj->ni", self.K[:, :2, :2], xy) + self.K[:, :2, 2]


@dataclass(frozen=True)
class PixelData:
    """A flight as its 2D detections, to fit the model through the cameras instead of to the
    estimator's smoothed path: ``times`` (K,) s the distinct detection times (the model's save
    times); per detection (N,): ``time_index`` into ``times``, ``camera_index`` into the
    cameras, ``uv`` (N, 2) undistorted pixels (pinhole with the camera's K), ``sd`` (N,) px
    isotropic or (N, 2) px per image axis (u, v);
    per camera (C,): ``K`` (C, 3, 3) px, ``R`` (C, 3, 3) and ``t`` (C, 3) m with
    ``p_cam = R p_tunnel + t``; ``cameras`` their names."""

    times: np.ndarray
    time_index: np.ndarray
    camera_index: np.ndarray
    uv: np.ndarray
    sd: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    cameras: tuple[str, ...] = ()

    @property
    def positions(self) -> np.ndarray:
        """Not measured: a starting position and velocity come from ``start_path`` (K, 3)."""
        if self.start_path is None:
            raise InputError("pixel data: give start_path (the estimator's path) for the "
                             "starts' position and velocity")
        return self.start_path

    start_path: np.ndarray | None = None

    @classmethod
    def from_detections(cls, detections: Any, calibration: Any, *, sd_px: float = 1.0,
                        t_min: float = 0.0, path: Any = None, gate_px: float = 10.0,
                        stride: int = 1, stated_sd: bool = False) -> PixelData:
        """From a detections table (``camera, time, u, v``; undistorted pixels, NaN where
        nothing was detected; rows marked ``occluded`` or ``repeated`` are left out) and a
        :class:`fbtrack.io.calibration.Calibration`: the rows at ``time >= t_min`` on every
        ``stride``-th distinct time, isotropic ``sd_px``. ``stated_sd``: each detection's sd
        (N, 2) is the detector's own ``u_sd, v_sd`` px where the table states them (finite),
        with ``pull_sd`` (the flame's unlearnt pull along the flow, image v in the side views)
        added to ``v_sd`` in quadrature where given, ``sd_px`` where not. ``path``: the
        estimator's trajectory table (``time, x, y, z``): detections more than ``gate_px``
        from its projection are dropped as gross errors (an ember, a ghost), and it gives the
        starts' position and velocity (:attr:`positions`)."""
        ok = (np.isfinite(detections["u"]) & np.isfinite(detections["v"])
              & (detections["time"] >= t_min))
        for col in ("occluded", "repeated"):
            if col in detections.columns:
                ok &= ~detections[col].fillna(False).astype(bool)
        det = detections[ok]
        names = tuple(n for n in calibration.names if n in set(det["camera"]))
        if not names:
            raise InputError("pixel data: no detection of a calibrated camera")
        times = np.unique(det["time"].to_numpy(float))[::stride]
        det = det[np.isin(det["time"].to_numpy(float), times)]
        cams = [calibration.cameras[n] for n in names]
        K = np.stack([c.K for c in cams])
        R = np.stack([c.R_cam_tunnel for c in cams])
        t = np.stack([c.t_cam_tunnel for c in cams])
        ci = np.array([names.index(c) for c in det["camera"]])
        ti = np.searchsorted(times, det["time"].to_numpy(float))
        uv = det[["u", "v"]].to_numpy(float)
        sd = np.full((len(uv), 2) if stated_sd else len(uv), float(sd_px))
        if stated_sd and {"u_sd", "v_sd"} <= set(det.columns):
            stated = det[["u_sd", "v_sd"]].to_numpy(float, copy=True)
            if "pull_sd" in det.columns:
                pull = np.nan_to_num(det["pull_sd"].to_numpy(float), nan=0.0)
                stated[:, 1] = np.hypot(stated[:, 1], pull)
            sd = np.where(np.isfinite(stated) & (stated > 0), stated, sd)
        start = None
        if path is not None:
            start = np.stack([np.interp(times, path["time"], path[c]) for c in "xyz"], 1)
            pc = np.einsum("nij,nj->ni", R[ci], start[ti]) + t[ci]
            pred = np.einsum("nij,nj->ni", K[ci][:, :2, :2], pc[:, :2] / pc[:, 2:3])
            pred += K[ci][:, :2, 2]
            keep = np.linalg.norm(uv - pred, axis=1) <= gate_px
            ci, ti, uv, sd = ci[keep], ti[keep], uv[keep], sd[keep]
        return cls(times=times, time_index=ti, camera_index=ci, uv=uv, sd=sd, K=K, R=R, t=t,
                   cameras=names, start_path=start)

    def project(self, positions: Any) -> np.ndarray:
        """Undistorted pixels (N, 2) of positions (K, 3) m at :attr:`times`, each seen by its
        detection's camera (the fit's pinhole projection)."""
        p = np.asarray(positions, float)[self.time_index]
        ci = self.camera_index
        pc = np.einsum("nij,nj->ni", self.R[ci], p) + self.t[ci]
        return (np.einsum("nij,nj->ni", self.K[ci][:, :2, :2], pc[:, :2] / pc[:, 2:3])
                + self.K[ci][:, :2, 2])

    def sd_uv(self) -> np.ndarray:
        """The detections' sd per image axis (N, 2) px."""
        return np.broadcast_to(np.asarray(self.sd, float).reshape(len(self.uv), -1),
                               self.uv.shape)

    def whitened_residuals(self, positions: Any) -> np.ndarray:
        """``(projection - uv) / sd`` (N, 2) of positions (K, 3) m at :attr:`times`."""
        return (self.project(positions) - self.uv) / self.sd_uv()


def _rotvec_quaternion(rv: jax.Array) -> jax.Array:
    """Unit quaternion (4,) of a rotation vector (3,) with finite derivatives at rv = 0 (the
    fit's start: ``sqrt`` of the squared angle has an infinite slope there)."""
    n2 = jnp.sum(rv * rv)
    small = n2 < 1e-12
    angle = jnp.sqrt(jnp.where(small, 1.0, n2))
    w = jnp.where(small, 1.0 - n2 / 8.0, jnp.cos(0.5 * angle))
    k = jnp.where(small, 0.5 - n2 / 48.0, jnp.sin(0.5 * angle) / angle)
    return jnp.concatenate([w[None], k * rv])


def _split(theta: jax.Array, pb: _Problem) -> tuple[RigidBody6DOF, jax.Array]:
    nf = len(pb.free)
    model = with_parameters(pb.base, _natural(theta[:nf], pb.free, pb.fixed))
    s = theta[nf:]
    q = quaternion_multiply(pb.q_ref, _rotvec_quaternion(s[6:9]))
    return model, jnp.concatenate([s[0:6], q, s[9:12]])


def _residuals(theta: jax.Array, pb: _Problem) -> jax.Array:
    model, y0 = _split(theta, pb)
    # Integrate only to t_stop (a prefix stage's end: the save times after it clamped to it,
    # their residuals masked), so a short prefix costs its share of the flight, not all of it.
    res = simulate(model, y0, jnp.minimum(pb.t, pb.t_stop), pb.air, solver="rk4", dt=pb.dt,
                   max_steps=pb.steps, adjoint="forward")
    if pb.pixels is None:
        # The mask (3K,) keeps the whitened residuals of a prefix of the path (a screening stage
        # of fit_6dof_search); the whitening is lower triangular: the kept ones are the prefix's.
        r = pb.mask * _whiten(pb.whitening, res.position - pb.observed)
    else:   # detections (N, 2) px: whitening (N, 2) is 1 / sd
        uv = pb.pixels.project(res.position)
        r = pb.mask * ((uv - pb.observed) * pb.whitening).reshape(-1)
    # A weak Gaussian pull of the parameters (P,) to prior_mean: zero weight except in
    # fit_6dof_search's early prefixes, where a few points cannot hold the coefficients.
    r = jnp.concatenate([r, pb.prior_weight * (theta - pb.prior_mean)])
    # A start that tumbles out of range can overflow: a large finite residual, not a NaN.
    return jnp.where(jnp.isfinite(r), r, 1e6)


def _laplace(theta: jax.Array, pb: _Problem) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(Laplace covariance (J^T J)^-1 (P, P), chi^2, log det J^T J) at ``theta``."""
    jac = jax.jacfwd(_residuals)(theta, pb)
    r = _residuals(theta, pb)
    h = jac.T @ jac
    return jnp.linalg.pinv(h, hermitian=True), jnp.sum(r * r), jnp.linalg.slogdet(h)[1]


def _scaled_residuals(u: jax.Array, args: tuple[_Problem, jax.Array]) -> jax.Array:
    """:func:`_residuals` of ``theta = u * scale`` (``args = (problem, scale (P,))``)."""
    pb, scale = args
    return _residuals(u * scale, pb)


def _jacobi_scale(theta: jax.Array, pb: _Problem) -> jax.Array:
    """(P,) ``1 / |J_j|``, the whitened residuals' Jacobian column norms at ``theta`` (floored
    at 1e-6 of the largest; 1 where none is finite and positive)."""
    col = jnp.linalg.norm(jax.jacfwd(_residuals)(theta, pb), axis=0)
    col = jnp.where(jnp.isfinite(col), col, 0.0)
    floor = jnp.maximum(col, 1e-6 * jnp.max(col))
    return jnp.where(floor > 0.0, 1.0 / jnp.where(floor > 0.0, floor, 1.0), 1.0)


@eqx.filter_jit
def _solve(theta0: jax.Array, pb: _Problem, rtol: float, atol: float, max_steps: int,
           scaled: bool = False):
    """LM from ``theta0``, and the Laplace approximation where it ended: one compilation for
    both (the Jacobian at the end costs about one LM step; compiling it apart cost more).

    ``scaled``: LM runs on ``u = theta / s``, ``s`` the inverse Jacobian column norms at
    ``theta0`` (Marquardt's scaling, frozen at the start: every column of unit norm). Why:
    optimistix's LM damps with ``lambda I``, and the parameters' whitened sensitivities span
    23 (a body rate, per rad/s) to 7600 (log ca0) on the rendered twin's 5 s pixel fit; to
    hold the stiff directions lambda rose to ~1e6, where the soft ones (the body rates,
    damping_cd, cm1) moved ~1e-3 of their Gauss-Newton step per step: the whole-path fit
    crawled (chi^2 -0.02 per 25 steps, 400 steps not converged). Scaled, the same starts
    converge in 170-200 steps (experiments/transport_6dof_twin, fifth pass). It is not
    better everywhere: test_fit6dof.py's 2 s path from a near start converges in 82 steps
    unscaled, 393 scaled (same optimum), so :func:`fit_6dof_search` scales and
    :func:`fit_6dof` does not, by default. The convergence test (optimistix's Cauchy test on
    ``u`` and the residuals) is unchanged by the scaling in its relative part."""
    scale = _jacobi_scale(theta0, pb) if scaled else jnp.ones_like(theta0)
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    sol = optx.least_squares(_scaled_residuals, solver, theta0 / scale, args=(pb, scale),
                             max_steps=max_steps, throw=False)
    theta = sol.value * scale
    cov, chi2, logdet = _laplace(theta, pb)
    return (theta, sol.result == optx.RESULTS.successful, sol.stats["num_steps"], chi2,
            cov, logdet)


class Fit6DOF(eqx.Module):
    """A 6-DOF fit. ``names``: the free aerodynamic parameters then :data:`NUISANCE`;
    ``values`` (P,) natural units (coefficients; m, m/s, rad, rad/s); ``theta`` (P,) the fitted
    scale (log for the coefficients) and ``theta_covariance`` (P, P) its Laplace covariance;
    ``covariance`` (P, P) and ``sd`` (P,) of ``values`` (delta method); ``model`` the fitted
    :class:`RigidBody6DOF`; ``y0`` (13,) the fitted initial state at ``t0`` (s); ``chi2``,
    ``n_data``; ``log_det_information`` (log det J^T J on the fitted scale); ``converged``;
    ``num_steps`` of the chosen start; ``starts_chi2`` every start's chi^2 (those carried to
    the whole data: every start of :func:`fit_6dof_restarts`, the kept ones of
    :func:`fit_6dof_search`) and ``starts_coefficients`` where each ended (the ``free``
    coefficients, natural units, same order); ``n_starts`` the starts tried."""

    names: tuple[str, ...] = eqx.field(static=True)
    free: tuple[str, ...] = eqx.field(static=True)
    values: jax.Array
    theta: jax.Array
    theta_covariance: jax.Array
    covariance: jax.Array
    sd: jax.Array
    model: RigidBody6DOF
    y0: jax.Array
    t0: jax.Array
    chi2: jax.Array
    n_data: int = eqx.field(static=True)
    log_det_information: jax.Array
    converged: jax.Array
    num_steps: jax.Array
    starts_chi2: tuple[float, ...] = eqx.field(static=True, default=())
    starts_coefficients: tuple[tuple[float, ...], ...] = eqx.field(static=True, default=())
    n_starts: int = eqx.field(static=True, default=0)
    fixed: tuple[float, ...] = eqx.field(static=True, default=())

    def value(self, name: str) -> float:
        """A parameter's fitted value (natural units)."""
        return float(self.values[self.names.index(name)])

    def interval(self, name: str, level: float = 0.90) -> tuple[float, float]:
        """Central Laplace interval at ``level``: on the log scale for a coefficient
        (asymmetric in natural units), as it is for a nuisance parameter."""
        from scipy.stats import norm

        i = self.names.index(name)
        half = float(norm.ppf(0.5 + level / 2)) * float(np.sqrt(self.theta_covariance[i, i]))
        th = float(self.theta[i])
        if name in self.free:   # the end points of its own scale's interval, mapped
            nf = len(self.free)
            ends = []
            for d in (-half, half):
                t = np.array(self.theta[:nf], float)
                t[i] += d
                ends.append(float(_natural_np(t, self.free, self._fixed())[i]))
            return min(ends), max(ends)
        return th - half, th + half

    def _fixed(self) -> np.ndarray:
        return (np.asarray(self.fixed, float) if self.fixed else
                np.array([float(self.values[self.names.index(n)]) if n in self.free else 1.0
                          for n in FITTABLE]))

    def log_evidence(self, prior_widths: Any) -> float:
        """Laplace log marginal likelihood of the data (up to the data's own normalising
        constant, which is the same for every model fitted to the same data):
        ``-chi2/2 + P/2 log(2 pi) - 1/2 log det(J^T J) - sum log(prior width)``, with flat
        priors of the given widths (P,) on the fitted scale (log for the coefficients)."""
        w = np.broadcast_to(np.asarray(prior_widths, float), (len(self.names),))
        p = len(self.names)
        return float(-0.5 * self.chi2 + 0.5 * p * np.log(2 * np.pi)
                     - 0.5 * self.log_det_information - np.sum(np.log(w)))


def fit_6dof(data: FlightData, model: RigidBody6DOF, air: Any = None, *, y0: Any,
             free: tuple[str, ...] = AERO, guess: dict[str, float] | None = None,
             dt: float = 0.004, rtol: float = 1e-8, atol: float = 1e-8,
             max_steps: int = 200, scaled: bool = False) -> Fit6DOF:
    """Fit the free aerodynamic coefficients and the initial state (module docstring) of
    ``model`` to ``data`` from one start.

    Parameters
    ----------
    data:
        The measured path (:class:`~fbtrack.transport.fit.FlightData`); the fit starts at
        ``data.times[0]``.
    model:
        A :class:`RigidBody6DOF` with the cross-flow law: everything but the ``free``
        coefficients is held; those are the start unless ``guess`` gives them.
    air:
        Air field ``air(t, x)`` (default still air).
    y0:
        The starting initial state (13,) at ``data.times[0]`` (its quaternion is the
        reference ``q_ref`` of the fitted rotation vector).
    free:
        The coefficients to fit (a subset of :data:`AERO`).
    dt:
        RK4 step (s); take it below a tenth of the fastest rotation period.
    rtol, atol, max_steps:
        Levenberg-Marquardt tolerances and step limit.
    scaled:
        LM on the parameters scaled by the Jacobian's column norms at the start (:func:`_solve`).
    """
    return fit_6dof_restarts(data, model, air, starts=[y0], free=free, guesses=[guess or {}],
                             dt=dt, rtol=rtol, atol=atol, max_steps=max_steps, scaled=scaled)


def fit_6dof_restarts(data: FlightData, model: RigidBody6DOF, air: Any = None, *,
                      starts: list[Any], free: tuple[str, ...] = AERO,
                      guesses: list[dict[str, float]] | None = None, dt: float = 0.004,
                      rtol: float = 1e-8, atol: float = 1e-8,
                      max_steps: int = 200, scaled: bool = False) -> Fit6DOF:
    """:func:`fit_6dof` from several starts, keeping the lowest chi^2.

    ``starts``: initial states (13,) at ``data.times[0]``, one per start; ``guesses``: the
    coefficient starts (by name), one per start or one for all (default the model's). Every
    start shares one compilation (the reference quaternion is an argument, not a constant);
    the Laplace covariance is computed for the chosen start only.
    """
    enable_x64()
    free = _check_free(model, free)
    thetas, problems = _starts(data, model, air, starts, guesses, free, dt)
    return _finish(list(zip(thetas, problems, strict=True)), free, rtol, atol, max_steps,
                   len(thetas), scaled=scaled)


def _finish(current: list, free: tuple[str, ...], rtol: float, atol: float, max_steps: int,
            n_starts: int, chunk: int | None = None, scaled: bool = False) -> Fit6DOF:
    """Fit every (theta, problem) of ``current`` to the whole data; the lowest chi^2 is the
    fit, each start's chi^2 and coefficients recorded on it. ``chunk``: run LM in pieces of
    that many steps (:func:`_solve_chunked`)."""
    best = None
    chis, coefs = [], []
    nf = len(free)
    for theta0, pb in current:
        out = (_solve(theta0, pb, rtol, atol, max_steps, scaled) if chunk is None
               else _solve_chunked(theta0, pb, rtol, atol, max_steps, chunk, scaled))
        chis.append(float(out[3]))
        coefs.append(tuple(float(c) for c in
                           _natural_np(np.asarray(out[0])[:nf], free, np.asarray(pb.fixed))))
        if best is None or chis[-1] < float(best[0][3]):
            best = (out, pb)
    assert best is not None
    return _result(*best, free, tuple(chis), tuple(coefs), n_starts)


def _solve_chunked(theta: jax.Array, pb: _Problem, rtol: float, atol: float, max_steps: int,
                   chunk: int, scaled: bool = False) -> tuple:
    """:func:`_solve` run in pieces of ``chunk`` LM steps (each from where the last ended,
    the damping and the parameters' scaling started afresh there) until it converges or
    ``max_steps`` are spent (rounded up to whole pieces). Why: the step limit is static under
    jit, so the screening's short fits and a whole-path fit with another limit compiled twice
    (~10 s of CPU each); in pieces of the screening's length they share one compilation.
    ``num_steps`` is the total."""
    total = 0
    while True:
        out = _solve(theta, pb, rtol, atol, chunk, scaled)
        total += int(out[2])
        theta = out[0]
        if bool(out[1]) or total >= max_steps or int(out[2]) == 0:
            return (*out[:2], np.asarray(total), *out[3:])


#: The spin starts of :func:`fit_6dof_search`, body rad/s per unit ``spin``: none, about the
#: body's x axis and about its y axis (for a slab about its normal z: the two tumbling axes; with
#: orientations over all of SO(3), a body's symmetries cover the opposite senses).
SPIN_AXES = ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))


def uniform_orientations(n: int, seed: int = 0) -> np.ndarray:
    """``n`` unit quaternions (n, 4), scalar first (>= 0), drawn uniformly over SO(3)
    (Shoemake's method, seeded)."""
    if n < 1:
        raise ValueError(f"need at least one orientation, got {n}")
    u1, u2, u3 = np.random.default_rng([seed, 6107]).random((3, n))
    a, b = np.sqrt(1.0 - u1), np.sqrt(u1)
    q = np.stack([a * np.sin(2 * np.pi * u2), a * np.cos(2 * np.pi * u2),
                  b * np.sin(2 * np.pi * u3), b * np.cos(2 * np.pi * u3)], 1)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def search_starts(data: FlightData, n_orientations: int = 24, spin: float = 6.0,
                  spin_axes: tuple[tuple[float, float, float], ...] = SPIN_AXES,
                  seed: int = 0) -> list[np.ndarray]:
    """Initial states (13,) that know nothing of the orientation: the data's first position
    and finite-difference velocity, each of :func:`uniform_orientations` (``n_orientations``)
    with each body rate ``spin * axis`` (rad/s) of ``spin_axes``: ``n_orientations *
    len(spin_axes)`` starts."""
    p = data.positions
    v = (p[1] - p[0]) / (data.times[1] - data.times[0])
    return [np.concatenate([p[0], v, q, spin * np.asarray(ax, float)])
            for q in uniform_orientations(n_orientations, seed) for ax in spin_axes]


def fit_6dof_search(data: FlightData, model: RigidBody6DOF, air: Any = None, *,
                    starts: list[Any] | None = None, n_orientations: int = 24,
                    spin: float = 6.0, seed: int = 0, free: tuple[str, ...] = AERO,
                    guess: dict[str, float] | None = None,
                    guesses: list[dict[str, float]] | None = None,
                    screen: float | tuple[float, ...] = 0.35,
                    screen_steps: int = 40, keep: int = 3, screen_prior: float = 0.3,
                    dt: float = 0.004,
                    rtol: float = 1e-8, atol: float = 1e-8,
                    max_steps: int = 200, scaled: bool = True) -> Fit6DOF:
    """A 6-DOF fit whose starts do not know the orientation: screened on a prefix of the path,
    the best few carried on to all of it, the lowest chi^2 kept.

    1. Every start (default :func:`search_starts`: ``n_orientations`` orientations uniform over
       SO(3) times the :data:`SPIN_AXES` spins of ``spin`` rad/s, the coefficients at
       ``guess`` or the model's) is fitted for at most ``screen_steps`` Levenberg-Marquardt
       steps to the first ``screen`` fraction of the flight's duration (a tumbling path's
       dependence on the initial attitude is nearly linear early, chaotic later: a wrong start
       that matches the whole path is rare, one that matches its beginning is not).
    2. The ``keep`` starts with the lowest prefix chi^2 are carried on: through the further
       prefixes where ``screen`` is an increasing tuple of fractions (a growing horizon: over a
       long flight a tumbling path is chaotic enough in the initial state that even a start
       near the truth ends in a wrong valley when fitted to all of it at once), then fitted
       to the whole path from where they ended, up to ``max_steps`` steps; the lowest
       whole-path chi^2 is the fit, with its Laplace covariance.

    ``guesses``: several coefficient starts (by name, each over ``guess``): every start is
    tried from each, and the ``keep`` best *of each guess* are carried on (a start's prefix
    chi^2 ranks attitudes, not valleys of the coefficients: on the rendered twin, started at
    the built-in slab's weak moment and damping only, the search ended at cm1 0.13,
    damping_cd 1.8, chi^2 109 where the truth has 63; experiments/transport_6dof_twin, fourth
    pass).

    In the prefix stages the coefficients are pulled to their start by a Gaussian of sd
    ``screen_prior`` on the log scale (0: none; a short prefix cannot hold them: left free they
    run off, e.g. damping_cd to 0.05); the whole-path fit and its Laplace covariance have no
    pull. ``scaled`` (default on here): every LM solve on the parameters scaled by the
    Jacobian's column norms at its start (:func:`_solve`; unscaled, the rendered twin's
    whole-path fits stalled short of their minima, and the search ended at chi^2 109 where
    scaled it ends at 56 on 264 with the truth's coefficients).

    Both stages share one compilation (the prefix is a mask on the whitened residuals; the
    whole-path fit runs in pieces of ``screen_steps`` LM steps, each from where the last
    ended, up to ``max_steps``). ``starts_chi2`` of the result: the whole-path chi^2 of the
    kept starts, in the order kept (lowest prefix chi^2 first); ``starts_coefficients`` where
    each ended; ``n_starts`` the starts screened.
    """
    enable_x64()
    free = _check_free(model, free)
    screens = tuple(np.atleast_1d(np.asarray(screen, float)))
    if not screens or any(not 0.0 < f <= 1.0 for f in screens) or np.any(np.diff(screens) <= 0):
        raise ValueError(f"screen must be increasing fractions of the flight in (0, 1], got "
                         f"{screen}")
    if keep < 1:
        raise ValueError(f"keep must be >= 1, got {keep}")
    if starts is None:
        starts = search_starts(data, n_orientations, spin, seed=seed)
    sets = [dict(guess or {}) | dict(g) for g in (guesses or [{}])]
    group = np.repeat(np.arange(len(sets)), len(starts))
    thetas, problems = _starts(data, model, air, list(starts) * len(sets),
                               [g for g in sets for _ in starts], free, dt)
    t = data.times
    row_t = np.asarray(problems[0].row_times)
    nf = len(free)
    pull = jnp.asarray(np.concatenate([np.full(nf, 1.0 / screen_prior if screen_prior > 0
                                               else 0.0), np.zeros(len(NUISANCE))]))
    current = list(zip(thetas, problems, strict=True))
    for stage, frac in enumerate(screens):
        t_end = t[0] + frac * (t[-1] - t[0])
        prefix = jnp.asarray((row_t <= t_end).astype(float))
        # The integration stops at the last save time in the prefix (1: the whole flight).
        t_stop = jnp.asarray(float(t[t <= t_end + 1e-12][-1]) if frac < 1 else float(t[-1]))
        screened = []
        for theta0, pb in current:
            short = eqx.tree_at(lambda p: (p.mask, p.prior_weight, p.t_stop), pb,
                                (prefix, pull, t_stop))
            theta, _, _, chi2, _, _ = _solve(theta0, short, rtol, atol, screen_steps, scaled)
            screened.append((float(chi2) if np.isfinite(float(chi2)) else np.inf, theta, pb))
        # The first stage ranks every start (per coefficient guess); later ones carry the
        # kept ones on.
        order = np.argsort([c for c, _, _ in screened], kind="stable")
        if stage == 0:
            order = np.concatenate([[i for i in order if group[i] == g][:keep]
                                    for g in range(len(sets))]).astype(int)
        current = [screened[i][1:] for i in order]
    return _finish(current, free, rtol, atol, max_steps, len(thetas), scaled=scaled,
                   chunk=screen_steps if screen_steps < max_steps else None)


def _check_free(model: Any, free: tuple[str, ...]) -> tuple[str, ...]:
    _check_model(model)
    free = tuple(free)
    bad = [n for n in free if n not in FITTABLE]
    if bad or not free or len(set(free)) != len(free):
        raise ValueError(f"free must be distinct names from {FITTABLE}, got {free}")
    # The fitted scales measure t_burnout from t_flame_out and ash from char: keep that order.
    return tuple(n for n in FITTABLE if n in free)


def _starts(data: FlightData, model: RigidBody6DOF, air: Any, starts: list[Any],
            guesses: list[dict[str, float]] | None, free: tuple[str, ...],
            dt: float) -> tuple[list[jax.Array], list[_Problem]]:
    """Checked (theta0 (P,), problem) per start: the problem differs only in ``q_ref``."""
    if not starts:
        raise ValueError("need at least one start")
    guesses = guesses or [{}]
    if len(guesses) == 1:
        guesses = guesses * len(starts)
    if len(guesses) != len(starts):
        raise ValueError(f"{len(guesses)} guesses for {len(starts)} starts")
    air = air if air is not None else StillAir()
    k = len(data.times)
    steps = int(np.ceil((data.times[-1] - data.times[0]) / dt * (1 + 1e-9))) + 2
    base = aero_values(model) | burn_values(model)
    fixed = jnp.asarray([base[n] for n in FITTABLE])
    if isinstance(data, PixelData):
        obs = {"observed": jnp.asarray(data.uv), "whitening": jnp.asarray(1.0 / data.sd_uv()),
               "mask": jnp.ones(data.uv.size),
               "row_times": jnp.asarray(np.repeat(data.times[data.time_index], 2)),
               "pixels": _Pixels(time_index=jnp.asarray(data.time_index),
                                 K=jnp.asarray(data.K[data.camera_index]),
                                 R=jnp.asarray(data.R[data.camera_index]),
                                 t=jnp.asarray(data.t[data.camera_index]))}
    else:
        obs = {"observed": jnp.asarray(data.positions),
               "whitening": _whitening(data.covariance, k), "mask": jnp.ones(3 * k),
               "row_times": jnp.asarray(np.repeat(data.times, 3))}
    n_par = len(free) + len(NUISANCE)
    common = {"base": model, "air": air, "t": jnp.asarray(data.times), **obs,
              "prior_weight": jnp.zeros(n_par), "free": free, "dt": float(dt), "steps": steps,
              "fixed": fixed, "t_stop": jnp.asarray(float(data.times[-1]))}
    thetas, problems = [], []
    for y_start, guess in zip(starts, guesses, strict=True):
        y_start = np.asarray(y_start, float)
        if y_start.shape != (13,):
            raise ValueError(f"a start must be a 6-DOF state (13,), got {y_start.shape}")
        unknown = set(guess) - set(FITTABLE)
        if unknown:
            raise ValueError(f"unknown parameter(s) in guess: {sorted(unknown)}")
        start = {**base, **guess}
        if any(start[n] <= 0 for n in free):
            raise ValueError(f"guess: the free parameters must be > 0, got {start}")
        if any(n in BURN for n in free) and not (
                0 < start["ash_fraction"] < start["char_fraction"] < 1
                and 0 < start["t_flame_out"] < start["t_burnout"]):
            raise ValueError("guess: a free burning law needs 0 < ash_fraction < char_fraction "
                             f"< 1 and 0 < t_flame_out < t_burnout (s), got {start}")
        q_ref = y_start[6:10] / np.linalg.norm(y_start[6:10])
        theta0 = jnp.asarray(np.concatenate([_to_scale(free, start), y_start[0:6],
                                             np.zeros(3), y_start[10:13]]))
        problems.append(_Problem(q_ref=jnp.asarray(q_ref), prior_mean=theta0, **common))
        thetas.append(theta0)
    return thetas, problems


def _result(out: tuple, pb: _Problem, free: tuple[str, ...], chis: tuple[float, ...],
            coefs: tuple[tuple[float, ...], ...] = (), n_starts: int = 0) -> Fit6DOF:
    """The :class:`Fit6DOF` of a :func:`_solve` output (numpy for the small algebra: each
    eager jax operation would compile on its own)."""
    theta, ok, n_steps, chi2, cov_theta, logdet = out
    th, cov_th = np.asarray(theta), np.asarray(cov_theta)
    nf = len(free)
    fixed = np.asarray(pb.fixed, float)
    nat = _natural_np(th[:nf], free, fixed)
    # Delta method: the natural values' Jacobian on the fitted scale (central differences).
    jac = np.eye(len(th))
    for j in range(nf):
        e = np.zeros(nf)
        e[j] = 1e-6
        jac[:nf, j] = (_natural_np(th[:nf] + e, free, fixed)
                       - _natural_np(th[:nf] - e, free, fixed)) / 2e-6
    values = np.concatenate([nat, th[nf:]])
    cov = jac @ cov_th @ jac.T
    model = with_parameters(pb.base, dict(zip(free, nat, strict=True)))
    q = np.asarray(pb.q_ref)
    rv = th[nf + 6:nf + 9]
    angle = float(np.linalg.norm(rv))
    dq = (np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * rv / angle]) if angle > 0
          else np.array([1.0, 0.0, 0.0, 0.0]))
    qw, qv, dw, dv = q[0], q[1:], dq[0], dq[1:]
    q0 = np.concatenate([[qw * dw - qv @ dv], qw * dv + dw * qv + np.cross(qv, dv)])
    y0 = np.concatenate([th[nf:nf + 6], q0, th[nf + 9:nf + 12]])
    return Fit6DOF(names=free + NUISANCE, free=free, values=values, theta=th,
                   theta_covariance=cov_th, covariance=cov,
                   sd=np.sqrt(np.clip(np.diag(cov), 0.0, None)), model=model, y0=y0,
                   t0=np.asarray(pb.t[0]), chi2=np.asarray(chi2), n_data=int(pb.observed.size),
                   log_det_information=np.asarray(logdet), converged=np.asarray(ok),
                   num_steps=np.asarray(n_steps), starts_chi2=chis,
                   starts_coefficients=coefs, n_starts=n_starts,
                   fixed=tuple(float(v) for v in fixed))


def model_table_6dof(fit: Fit6DOF, times: Any, air: Any, dt: float = 0.004) -> Any:
    """The fitted 6-DOF flight at ``times`` (T,) s (>= ``fit.t0``) as a model table: ``time,
    x, y, z, vx, vy, vz, speed`` (m, m/s) and ``tilt_deg`` (angle of the reference axis from
    the vertical), as :func:`fbtrack.analysis.model_comparison.read_model_trajectory` returns
    a file."""
    import pandas as pd

    from fbtrack.transport.dynamics6dof import quaternion_matrix

    enable_x64()
    t = np.asarray(times, float)
    res = simulate(fit.model, fit.y0, t, air, solver="rk4", dt=dt, t0=float(fit.t0))
    p, v = np.asarray(res.position), np.asarray(res.velocity)
    axis = np.asarray(quaternion_matrix(res.quaternion))[:, :, fit.model.axis]
    return pd.DataFrame({"time": t, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "vx": v[:, 0],
                         "vy": v[:, 1], "vz": v[:, 2], "speed": np.linalg.norm(v, axis=1),
                         "tilt_deg": np.degrees(np.arccos(np.clip(np.abs(axis[:, 2]), 0, 1)))})


#: The parameters table of a 6-DOF fit: :func:`fbtrack.transport.fit.parameters_table`, the
#: one function for both models (kept under this name for existing callers).
parameters_table_6dof = parameters_table
