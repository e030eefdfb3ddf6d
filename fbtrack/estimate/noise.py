"""Noise scales at the maximum of the Laplace marginal likelihood, by accelerated EM.

For a residual group whose whitening scale is ``sqrt(theta)`` (pixel variance of a camera, the
white-noise acceleration density of an axis, the densities of log v_T's trend), the EM update
is ``theta_new = theta_old * mean(E[r^2])`` with ``E[r^2] = r_MAP^2 + (J P J^T)_ii`` (r the
currently whitened residuals, J their Jacobian in the states involved, P the posterior covariance
of those states, jointly with the globals). With ``accel_white`` the drag model's random
acceleration per axis has two densities (smooth Singer forcing and white forcing) in one 3 x 3
covariance; their
M-step maximises the expected Gaussian log density of the unwhitened errors (two parameters per
axis, Nelder-Mead); without it (the default, ``qw`` negligible) the Singer density is a plain
scale. The fixed point is where the gradient of the Laplace log
marginal likelihood in ``log theta``, ``(sum E[r^2] - n) / 2``, vanishes. Plain EM crawls where
groups trade off (the log v_T walk against the vertical acceleration, both explain a slow
vertical drift), so :func:`estimate_noise` accelerates it with SQUAREM (Varadhan & Roland 2008)
in ``log theta``, each extrapolation accepted only if it raises the marginal likelihood
(:func:`log_marginal`). Gross outliers (beyond twice the Huber threshold) are left out of the
pixel update."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from fbtrack._jax import enable_x64
from fbtrack.estimate.camera_jax import pixels_from_camera_frame
from fbtrack.estimate.laplace import Laplace, Marginals, laplace
from fbtrack.estimate.model import (
    Problem,
    ar1_masks,
    camera_poses,
    outlier_density,
    physical_globals,
    seen_points,
    whitened_reprojection,
)
from fbtrack.estimate.models._tunnel_drag import WHITE_OFF

__all__ = ["em_update", "log_marginal", "estimate_noise", "NoiseFit", "WHITE_OFF",
           "check_noise_scales", "NoiseCheck"]


@jax.jit
def _expected_squares(y, pb: Problem, P, P_next, cross, P_glob):
    traj, glob = y["traj"], y["glob"]

    # Pixels: E|e|^2 per (frame, camera); e depends on the frame's position and the globals,
    # whose posterior errors are strongly correlated (a camera shift moves the path with it).
    def e_frame(p, gl, r):
        R, t, _ = camera_poses(gl, pb)
        pc = jnp.einsum("cij,j->ci", R[r], p) + t[r]
        return pixels_from_camera_frame(pc, pb.K[r], pb.dist[r]) / pb.sigma[r][:, None]

    e = whitened_reprojection(traj, glob, pb)  # (T, C, 2)
    Jp, Jg = jax.vmap(jax.jacfwd(e_frame, argnums=(0, 1)), in_axes=(0, None, 0))(
        seen_points(traj, pb), glob, pb.run)  # (T, C, 2, 3), (T, C, 2, G)
    if pb.cam_w is not None:  # the single-view cut: as the model's linearisation
        Jg = Jg * pb.cam_w[:, None, None, None]
    Jx = jnp.concatenate([Jp, Jg], axis=-1)
    T = traj.shape[0]
    # The seen point p (+ o with a centre offset): its covariance and cross-covariance.
    A = jnp.zeros((3, traj.shape[1]), traj.dtype).at[:, :3].set(jnp.eye(3))
    if pb.n_off:
        A = A.at[:, pb.off].set(jnp.eye(3))
    Ps = jnp.einsum("ia,tab,jb->tij", A, P, A)
    Cs = jnp.einsum("ia,tag->tig", A, cross)
    top = jnp.concatenate([Ps, Cs], axis=2)
    bot = jnp.concatenate([jnp.swapaxes(Cs, 1, 2),
                           jnp.broadcast_to(P_glob, (T,) + P_glob.shape)], axis=2)
    Pj = jnp.concatenate([top, bot], axis=1)
    tr_obs = jnp.einsum("tcki,tij,tckj->tc", Jx, Pj, Jx)
    e2 = jnp.sum(e * e, axis=-1) + tr_obs

    def proc(x0, x1, gl, u0, u1, *pair):
        return pb.process.pair_residual(x0, x1, u0, u1, physical_globals(gl, pb), pb.consts,
                                        *pair)

    pair = pb.process.pair_args(pb.dt)
    args = (traj[:-1], traj[1:], glob, pb.inputs[:-1], pb.inputs[1:], *pair)
    ax = (0, 0, None, 0, 0) + (0,) * len(pair)
    r = jax.vmap(proc, in_axes=ax)(*args)
    J0, J1, J2 = jax.vmap(jax.jacfwd(proc, argnums=(0, 1, 2)), in_axes=ax)(*args)
    J = jnp.concatenate([J0, J1, J2], axis=2)
    G = P_glob.shape[0]
    row0 = jnp.concatenate([P[:-1], P_next, cross[:-1]], axis=2)
    row1 = jnp.concatenate([jnp.swapaxes(P_next, 1, 2), P[1:], cross[1:]], axis=2)
    row2 = jnp.concatenate([jnp.swapaxes(cross[:-1], 1, 2), jnp.swapaxes(cross[1:], 1, 2),
                            jnp.broadcast_to(P_glob, (T - 1, G, G))], axis=2)
    Pj = jnp.concatenate([row0, row1, row2], axis=1)  # (T-1, 2d+G, 2d+G)
    # Full second moments E[w w^T] of the model's random-acceleration rows per pair (the
    # tunnel-drag models' 9 Singer components, the white-noise models' 6).
    na = pb.process.n_accel_rows
    Ja = J[:, :na]
    W2 = r[:, :na, None] * r[:, None, :na] + jnp.einsum("tki,tij,tlj->tkl", Ja, Pj, Ja)
    r2 = r * r + jnp.einsum("tki,tij,tkj->tk", J, Pj, J)
    return e, e2, r2, W2


@jax.jit
def _expected_cross(y, pb: Problem, P_next, cross, P_glob):
    """``E[e_t+1 . e_t]`` (T-1, C): the posterior expectation of the product of a camera's
    whitened pixel errors at neighbouring frames (summed over u and v), the AR(1) M-step's
    cross moment: the MAP product plus ``tr(J_t+1 Cov([s_t+1, g], [s_t, g]) J_t^T)``."""
    traj, glob = y["traj"], y["glob"]

    def e_frame(p, gl, r):
        R, t, _ = camera_poses(gl, pb)
        pc = jnp.einsum("cij,j->ci", R[r], p) + t[r]
        return pixels_from_camera_frame(pc, pb.K[r], pb.dist[r]) / pb.sigma[r][:, None]

    e = whitened_reprojection(traj, glob, pb)
    Jp, Jg = jax.vmap(jax.jacfwd(e_frame, argnums=(0, 1)), in_axes=(0, None, 0))(
        seen_points(traj, pb), glob, pb.run)
    if pb.cam_w is not None:
        Jg = Jg * pb.cam_w[:, None, None, None]
    Jx = jnp.concatenate([Jp, Jg], axis=-1)  # (T, C, 2, 3 + G)
    A = jnp.zeros((3, traj.shape[1]), traj.dtype).at[:, :3].set(jnp.eye(3))
    if pb.n_off:
        A = A.at[:, pb.off].set(jnp.eye(3))
    T = traj.shape[0]
    # Cov([s_t+1, g], [s_t, g]) with Cov(x_t+1, x_t) = P_next[t]^T.
    ss = jnp.einsum("ia,tba,jb->tij", A, P_next, A)
    sg = jnp.einsum("ia,tag->tig", A, cross[1:])
    gs = jnp.swapaxes(jnp.einsum("ia,tag->tig", A, cross[:-1]), 1, 2)
    top = jnp.concatenate([ss, sg], axis=2)
    bot = jnp.concatenate([gs, jnp.broadcast_to(P_glob, (T - 1,) + P_glob.shape)], axis=2)
    M = jnp.concatenate([top, bot], axis=1)
    tr = jnp.einsum("tcki,tij,tckj->tc", Jx[1:], M, Jx[:-1])
    return jnp.sum(e[1:] * e[:-1], axis=-1) + tr


#: Range of the AR(1) coefficient of the pixel errors the M-step searches (a grid of 0.005):
#: above 0.95 the errors would be a slow walk the process model should explain instead.
RHO_RANGE = (-0.5, 0.95)


def ar1_m_step(F: float, n_first: int, S00: float, S11: float, S01: float, n_pairs: int,
               rho_fixed: float | None = None) -> tuple[float, float]:
    """Stationary AR(1) variance (px^2) and coefficient maximising the expected complete-data
    log likelihood of a camera's pixel errors, from the expected moments over its chains'
    first detections (``F`` = sum E|e|^2 over ``n_first`` detections) and over its continued
    pairs (``S00``, ``S11``, ``S01`` = sums of E|e_t|^2, E|e_t+1|^2, E[e_t+1 . e_t] over
    ``n_pairs`` pairs), each detection two coordinates. For a coefficient rho the variance is
    ``(F + (S11 - 2 rho S01 + rho^2 S00) / (1 - rho^2)) / N`` (N = 2 (n_first + n_pairs)),
    and rho minimises ``N log var + 2 n_pairs log(1 - rho^2)`` (on a grid), unless
    ``rho_fixed`` is given (then only the variance)."""
    N = 2.0 * (n_first + n_pairs)
    rho = (np.arange(RHO_RANGE[0], RHO_RANGE[1] + 1e-9, 0.005) if rho_fixed is None
           else np.array([rho_fixed], float))
    var = (F + (S11 - 2.0 * rho * S01 + rho * rho * S00) / (1.0 - rho * rho)) / N
    obj = N * np.log(np.maximum(var, 1e-300)) + 2.0 * n_pairs * np.log(1.0 - rho * rho)
    i = int(np.argmin(obj))
    return float(var[i]), float(rho[i])


def _ar1_update(y: dict, pb: Problem, m: Marginals, e: np.ndarray, e2: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """New (sigma (R, C) px, rho (R, C)) of AR(1) pixel errors: :func:`ar1_m_step` per run and
    camera over the inliers (within twice the robust threshold); a detection after an outlier
    counts as a chain's first. Fewer than :data:`MIN_PIXEL_TERMS` detections (pairs) keep the
    sigma (the coefficient)."""
    ec = np.asarray(_expected_cross(y, pb, m.P_next, m.cross, m.P_glob))
    first, cont = (np.asarray(a) > 0 for a in ar1_masks(pb))
    mask = np.asarray(pb.mask) > 0
    run = np.asarray(pb.run)
    k = float(pb.huber_k)
    inl = mask & (np.sum(e * e, axis=-1) <= (2 * k) ** 2)
    pair = cont & inl[1:] & inl[:-1]
    start = inl & first
    start[1:] |= inl[1:] & cont & ~inl[:-1]
    sigma = np.array(pb.sigma, float)
    rho = np.array(pb.obs_rho, float)
    for r in range(sigma.shape[0]):
        for c in range(sigma.shape[1]):
            s0 = start[:, c] & (run == r)
            p0 = pair[:, c] & (run[1:] == r)
            n_f, n_p = int(s0.sum()), int(p0.sum())
            if n_f + n_p < MIN_PIXEL_TERMS:
                continue
            s2 = sigma[r, c] ** 2  # the moments are in units of the current sigma
            F = s2 * float(np.sum(e2[s0, c]))
            S00 = s2 * float(np.sum(e2[:-1][p0, c]))
            S11 = s2 * float(np.sum(e2[1:][p0, c]))
            S01 = s2 * float(np.sum(ec[p0, c]))
            # Too few pairs for a coefficient: the sigma only, at the coefficient held.
            fixed = float(rho[r, c]) if n_p < MIN_PIXEL_TERMS else None
            var, rho[r, c] = ar1_m_step(F, n_f, S00, S11, S01, n_p, fixed)
            sigma[r, c] = np.sqrt(var)
    return sigma, rho


#: Beta(1, OUTLIER_PRIOR_B) prior on a camera's gross-error rate (prior mean 1/20): the
#: mixture's M-step is its posterior mode, so a camera with few detections keeps a small rate.
OUTLIER_PRIOR_B = 19.0
#: The gross-error rate is kept within these bounds (an EM step cannot push it to 0 or 1).
OUTLIER_BOUNDS = (1e-4, 0.9)


def outlier_responsibility(e2: np.ndarray, c: np.ndarray, k: float) -> np.ndarray:
    """Responsibility of the body for each detection, ``f / (f + c)`` with ``f = (1 + s /
    k^2)^(-k^2 / 2)`` the mixture's Cauchy core at the expected squared whitened error ``e2``
    and ``c`` its density ratio (:func:`~fbtrack.estimate.model.outlier_density`; same shape)."""
    log_f = -0.5 * k * k * np.log1p(np.maximum(e2, 0.0) / (k * k))
    return 0.5 * (1.0 - np.tanh(0.5 * (np.log(np.maximum(c, 1e-300)) - log_f)))


def _mixture_update(pb: Problem, e2: np.ndarray) -> tuple[np.ndarray, None, np.ndarray]:
    """New (sigma (R, C) px, None, pi (R, C)) of the gross-error mixture: each detection's
    responsibility r (:func:`outlier_responsibility`), then per run and camera the sigma as the
    white model's M-step (over the detections within twice the robust threshold) weighted by r,
    ``sigma^2 = sum r E|e|^2 / (2 sum r)``, and the rate as the posterior mode under its Beta
    prior, ``(n - sum r) / (n + B - 1)``; a camera with fewer than :data:`MIN_PIXEL_TERMS`
    detections keeps both. On clean detections r is 1 within 2k and this is the white
    model's step."""
    mask = np.asarray(pb.mask) > 0
    run = np.asarray(pb.run)
    k = float(pb.huber_k)
    sigma = np.array(pb.sigma, float)
    pi = np.array(pb.out_pi, float)
    c = np.asarray(outlier_density(pb))[run]  # (T, C)
    w = outlier_responsibility(e2, c, k)
    core = e2 <= (2 * k) ** 2
    for r in range(sigma.shape[0]):
        for cam in range(sigma.shape[1]):
            sel = mask[:, cam] & (run == r)
            n = int(sel.sum())
            if n < MIN_PIXEL_TERMS:
                continue
            ws = w[sel, cam]
            inl = sel & core[:, cam]
            wi = w[inl, cam]
            if wi.sum() >= MIN_PIXEL_TERMS:
                sigma[r, cam] *= np.sqrt(np.sum(wi * e2[inl, cam]) / (2.0 * wi.sum()))
            pi[r, cam] = np.clip((n - ws.sum()) / (n + OUTLIER_PRIOR_B - 1.0), *OUTLIER_BOUNDS)
    return sigma, None, pi


def em_update(y: dict, pb: Problem, m: Marginals, update_pixels: bool = True,
              update_log_vt: bool = False
              ) -> tuple[np.ndarray, object, np.ndarray | None, np.ndarray | None]:
    """One EM step: new (sigma (R, C) px, process model, rho (R, C) or None, pi (R, C) or
    None) for ``pb`` at the MAP ``y``; the process model updates its own scales
    (:meth:`~fbtrack.estimate.models.AbstractProcessModel.em_update`); with AR(1) pixel
    errors (``pb.obs_rho``) the sigmas and coefficients come from :func:`_ar1_update`, with the
    gross-error mixture (``pb.out_pi``) the sigmas and rates from :func:`_mixture_update`."""
    enable_x64()
    e, e2, r2, W2 = _expected_squares(y, pb, m.P, m.P_next, m.cross, m.P_glob)
    e, e2, r2, W2 = np.asarray(e), np.asarray(e2), np.asarray(r2), np.asarray(W2)
    mask = np.asarray(pb.mask) > 0
    run = np.asarray(pb.run)
    k = float(pb.huber_k)
    sigma = np.array(pb.sigma, float)
    w = np.asarray(pb.proc_w) > 0
    process = pb.process.em_update(r2, W2, w, np.asarray(pb.dt), update_log_vt)
    rho = None if pb.obs_rho is None else np.asarray(pb.obs_rho, float)
    pi = None if pb.out_pi is None else np.asarray(pb.out_pi, float)
    if not update_pixels:
        return sigma, process, rho, pi
    if rho is not None:
        sigma, rho = _ar1_update(y, pb, m, e, e2)
    elif pi is not None:
        sigma, _, pi = _mixture_update(pb, e2)
    else:
        inlier = mask & (np.sum(e * e, axis=-1) <= (2 * k) ** 2)
        for r in range(sigma.shape[0]):
            for c in range(sigma.shape[1]):
                sel = inlier[:, c] & (run == r)
                if sel.sum() >= 10:
                    # Truncating at 2k sigma drops ~1 % of a Gaussian's variance (ignored).
                    sigma[r, c] *= np.sqrt(np.mean(e2[sel, c]) / 2.0)
    return sigma, process, rho, pi


def log_marginal(pb: Problem, lap: Laplace) -> float:
    """Laplace log marginal likelihood of the noise scales (up to a constant that does not depend
    on them): ``-cost - 1/2 log det H - sum log(whitening scales)`` at the MAP of ``lap``."""
    enable_x64()
    cost = 0.5 * sum(float(jnp.sum(v * v)) for v in jax.tree_util.tree_leaves(lap.residuals))
    w = np.asarray(pb.proc_w) > 0
    n_obs = np.asarray(pb.mask) > 0
    run = np.asarray(pb.run)
    log_sig = np.log(np.asarray(pb.sigma))[run]  # (T, C)
    norm = -2.0 * float(np.sum(log_sig[n_obs]))
    if pb.obs_rho is not None:
        # An innovation's whitening scale is sigma sqrt(1 - rho^2), per coordinate.
        cont = np.asarray(ar1_masks(pb)[1]) > 0
        rho = np.asarray(pb.obs_rho)[run[1:]]
        norm -= float(np.sum(np.log1p(-rho[cont] ** 2)))
    if pb.out_pi is not None:
        # The mixture's normaliser per detection: log((1 - pi) (1 + c)) on top of -2 log sigma
        # (an outlier's term, -log(pi / A), then does not depend on sigma), and the rates'
        # Beta(1, B) prior.
        pi = np.asarray(pb.out_pi, float)
        c = np.asarray(outlier_density(pb))
        per = (np.log1p(-pi) + np.log1p(c))[run]
        norm += float(np.sum(per[n_obs]))
        norm += (OUTLIER_PRIOR_B - 1.0) * float(np.sum(np.log1p(-pi)))
    for term in pb.process.log_normaliser(w, np.asarray(pb.dt)):
        norm += term
    return -cost - 0.5 * float(lap.marg.logdet) + norm


class NoiseFit(NamedTuple):
    """Result of :func:`estimate_noise`: the problem with the estimated scales, the MAP there
    (a :class:`~fbtrack.estimate.map.MapResult`), EM steps taken, whether the scales converged,
    the log marginal likelihood history and the total MAP solver steps."""

    pb: Problem
    res: object
    em_steps: int
    converged: bool
    history: list
    map_steps: int


def _pack(pb: Problem, free: np.ndarray, update_log_vt: bool) -> np.ndarray:
    """Log pixel sigmas, then the process model's log scales (its ``pack``), then (AR(1)
    pixel errors) the coefficients as ``arctanh(rho)``, then (the gross-error mixture) the
    rates as ``logit(pi)``."""
    parts = [np.log(np.asarray(pb.sigma, float)).ravel()]
    parts += pb.process.pack(free, update_log_vt)
    if pb.obs_rho is not None:
        parts.append(np.arctanh(np.asarray(pb.obs_rho, float)).ravel())
    if pb.out_pi is not None:
        pi = np.asarray(pb.out_pi, float).ravel()
        parts.append(np.log(pi) - np.log1p(-pi))
    return np.concatenate(parts)


def _unpack(pb: Problem, theta: np.ndarray, free: np.ndarray, update_log_vt: bool) -> Problem:
    ns = pb.sigma.size
    sigma = np.exp(theta[:ns]).reshape(pb.sigma.shape)
    if pb.out_pi is not None:
        pi = np.clip(1.0 / (1.0 + np.exp(-theta[-ns:])), *OUTLIER_BOUNDS)
        theta = theta[:-ns]
        pb = eqx.tree_at(lambda p: p.out_pi, pb, jnp.asarray(pi.reshape(pb.sigma.shape)))
    if pb.obs_rho is not None:
        rho = np.tanh(theta[-ns:]).reshape(pb.sigma.shape)
        theta = theta[:-ns]
        pb = eqx.tree_at(lambda p: p.obs_rho, pb, jnp.asarray(rho))
    process = pb.process.unpack(theta[ns:], np.asarray(pb.dt), free, update_log_vt)
    return eqx.tree_at(lambda p: (p.sigma, p.process), pb, (jnp.asarray(sigma), process))


def estimate_noise(pb: Problem, y: dict, solve: Callable, max_em: int = 30,
                   update_log_vt: bool = True, tol: float = 0.01,
                   progress: Callable[[str], None] | None = None) -> NoiseFit:
    """Pixel sigmas, acceleration densities and (``update_log_vt``, a model with a log v_T
    trend) the log v_T densities at the maximum of the Laplace marginal likelihood.

    ``solve(pb, y0) -> MapResult`` re-solves the MAP for new scales (warm-started). SQUAREM
    cycles of two EM steps plus an extrapolation, until no scale changes by more than ``tol``
    (relative) in an EM step or ``max_em`` EM steps are spent. Returns the problem at the final
    scales and its MAP.
    """
    enable_x64()
    free = pb.process.trend_free(pb.proc_w)
    history: list[float] = []
    steps = [0, 0]  # EM steps, MAP solver steps

    def em(theta, y0):
        p = _unpack(pb, theta, free, update_log_vt)
        r = solve(p, y0)
        steps[0] += 1
        steps[1] += r.steps
        lap = laplace(r.y, p)
        lml = log_marginal(p, lap)
        sigma, process, rho, pi = em_update(r.y, p, lap.marg, update_log_vt=update_log_vt)
        new = eqx.tree_at(lambda pp: (pp.sigma, pp.process), p, (jnp.asarray(sigma), process))
        if rho is not None:
            new = eqx.tree_at(lambda pp: pp.obs_rho, new, jnp.asarray(rho))
        if pi is not None:
            new = eqx.tree_at(lambda pp: pp.out_pi, new, jnp.asarray(pi))
        return _pack(new, free, update_log_vt), r, lml

    theta0 = _pack(pb, free, update_log_vt)
    converged = False
    while steps[0] + 2 <= max_em:
        theta1, r0, l0 = em(theta0, y)
        history.append(l0)
        y = r0.y
        if np.max(np.abs(theta1 - theta0)) < tol:
            theta0, converged = theta1, True
            break
        theta2, r1, l1 = em(theta1, y)
        y = r1.y
        rr = theta1 - theta0
        vv = theta2 - theta1 - rr
        nv = float(np.linalg.norm(vv))
        alpha = -float(np.linalg.norm(rr)) / nv if nv > 0 else -1.0
        alpha = min(alpha, -1.0)
        theta_x = theta0 - 2.0 * alpha * rr + alpha * alpha * vv
        # Keep extrapolations in a sane range (a factor e^3 per cycle at most).
        theta_x = theta1 + np.clip(theta_x - theta1, -3.0, 3.0)
        if steps[0] + 1 > max_em:
            theta0 = theta2
            break
        theta3, rx, lx = em(theta_x, y)
        if np.isfinite(lx) and lx >= l1:
            theta0, y = theta3, rx.y
        else:
            theta0 = theta2
        if progress is not None:
            progress(f"noise EM: {steps[0]} steps, log marginal likelihood {max(l1, lx):.1f}")
        if np.max(np.abs(theta2 - theta1)) < tol:
            converged = True
            break
    pb_out = _unpack(pb, theta0, free, update_log_vt)
    res = solve(pb_out, y)
    steps[1] += res.steps
    return NoiseFit(pb_out, res, steps[0], converged, history, steps[1])


#: A probe of a process-noise scale moves it by this factor up and down (in log: log 10).
PROBE_STEP = float(np.log(10.0))
#: Log marginal likelihood a probe must gain to say EM stopped short (nats).
PROBE_GAIN = 0.5
#: A scale is determined on one side when a probe there loses at least this (nats): the
#: half-width of a 95 % profile-likelihood interval (chi^2_1 0.95 / 2).
DETERMINED_DROP = 1.92
#: An assumed (undetermined) scale is set to the largest value whose marginal likelihood is
#: within this of the best (nats): the upper end of its 95 % profile-likelihood interval.
#: Measured both ways: the 68 % end (0.5) gave thrown balls' g 90 % coverage 0.96 (0.98 with
#: 1.92; experiments/any_rig_coverage) but the twin's v_z 0.82 (0.73 on one run, 0.93 with
#: 1.92; tests/estimate/test_fit.py): where the model is not the world, the likelihood's best
#: scale under-covers. So the wide end: conservative, never silently narrow.
ASSUMED_DROP = 1.92
#: Fewest inlier detections of a camera for its pixel sigma to be estimated (as em_update).
MIN_PIXEL_TERMS = 10


class NoiseCheck(NamedTuple):
    """Result of :func:`check_noise_scales`: the problem at the checked scales, its MAP,
    ``status`` per scale name (``"estimated"``, ``"estimated (bounded on one side)"`` or
    ``"assumed"``), ``values`` per scale name (px for pixel sigmas, the density otherwise),
    ``converged`` (EM converged and no probe found a higher marginal likelihood), the log
    marginal likelihood there, notes for the fit summary, the MAP solver steps spent, and
    ``log_marginal_best``: the highest log marginal likelihood met (EM's scales or a probe's),
    before assumed scales are moved to the wide end of their intervals: the type-II maximum
    likelihood evidence, what models are compared by."""

    pb: Problem
    res: object
    status: dict
    values: dict
    converged: bool
    log_marginal: float
    notes: list
    map_steps: int
    log_marginal_best: float = float("nan")


def _process_groups(pb: Problem, update_log_vt: bool, free: np.ndarray
                    ) -> list[tuple[str, list[int]]]:
    """Names and positions in the packed log-scale vector (:func:`_pack`) of the process-noise
    scales a probe checks one at a time."""
    ns = int(pb.sigma.size)
    return [(name, [ns + k]) for k, name in enumerate(pb.process.scale_names(free,
                                                                            update_log_vt))]


def check_noise_scales(nf: NoiseFit, solve: Callable, camera_names: list[str],
                       update_log_vt: bool = True, max_em: int = 30,
                       progress: Callable[[str], None] | None = None) -> NoiseCheck:
    """Check the EM's noise scales against the Laplace marginal likelihood itself, and say which
    the data determine.

    EM converges slowly where a scale is weakly informed (a smooth path: the posterior of the
    process noise is nearly its prior, each EM step moves it by a percent, and a relative-change
    test then stops it where it started). So each process-noise scale is probed a factor 10 up
    and down (the other scales held): a probe that gains more than :data:`PROBE_GAIN` nats means
    EM stopped short, and the scale walks on in that direction while the likelihood rises (then
    EM again from there, so the other scales follow: the pixel sigmas had soaked up what the
    process noise should explain; at most three rounds). Then a
    scale is *estimated* if moving it a factor 10 either way loses at least
    :data:`DETERMINED_DROP` nats, *bounded on one side* if one way only, and otherwise *assumed*:
    the data cannot determine it, and it is set to the largest value within
    :data:`ASSUMED_DROP` nats of the best (at most 1000x up): the wide end of what the data
    allow, never the narrowest. A camera's pixel sigma with fewer than :data:`MIN_PIXEL_TERMS`
    detections is assumed (EM does not update it): it is set to the largest estimated
    sigma (or kept, if none is estimated).

    ``camera_names`` (R * C,) labels of the pixel sigmas in ``pb.sigma``'s order.
    """
    enable_x64()
    pb = nf.pb
    free = pb.process.trend_free(pb.proc_w)
    groups = _process_groups(pb, update_log_vt, free)
    steps = [0]
    notes: list[str] = []
    status: dict[str, str] = {}

    def evaluate(theta, y0):
        p = _unpack(pb, theta, free, update_log_vt)
        r = solve(p, y0)
        steps[0] += r.steps
        return log_marginal(p, laplace(r.y, p)), r

    theta = _pack(pb, free, update_log_vt)
    y = nf.res.y
    # Pixel sigmas that EM could not update.
    mask = np.asarray(pb.mask) > 0
    run = np.asarray(pb.run)
    R, C = np.asarray(pb.sigma).shape
    counts = np.array([[int(np.sum(mask[run == r, c])) for c in range(C)] for r in range(R)])
    held = (counts < MIN_PIXEL_TERMS).ravel()
    sig = np.exp(theta[:R * C])
    if held.any():
        fill = float(np.max(sig[~held])) if (~held).any() else None
        for i in np.flatnonzero(held):
            if fill is not None and fill > sig[i]:
                theta[i] = np.log(fill)
            notes.append(f"pixel sigma of camera {camera_names[i]} assumed at "
                         f"{np.exp(theta[i]):.3g} px: {counts.ravel()[i]} detections "
                         f"(< {MIN_PIXEL_TERMS}) cannot estimate it")
    for i, n in enumerate(camera_names):
        status[f"pixel_sigma_{n}"] = "assumed" if held[i] else "estimated"
    if pb.obs_rho is not None:
        cont = np.asarray(ar1_masks(pb)[1]) > 0
        pairs = np.array([[int(np.sum(cont[run[1:] == r, c])) for c in range(C)]
                          for r in range(R)]).ravel()
        for i, n in enumerate(camera_names):
            if pairs[i] < MIN_PIXEL_TERMS:
                status[f"pixel_rho_{n}"] = "assumed"
                notes.append(f"AR(1) coefficient of camera {n}'s pixel errors assumed at "
                             f"{float(np.asarray(pb.obs_rho).ravel()[i]):.3g}: {pairs[i]} "
                             f"consecutive detections (< {MIN_PIXEL_TERMS}) cannot estimate it")
            else:
                status[f"pixel_rho_{n}"] = "estimated"

    if pb.out_pi is not None:
        pis = np.asarray(pb.out_pi, float).ravel()
        for i, n in enumerate(camera_names):
            status[f"outlier_rate_{n}"] = "assumed" if held[i] else "estimated"
            if held[i]:
                notes.append(f"gross-error rate of camera {n} assumed at {pis[i]:.3g}: "
                             f"{counts.ravel()[i]} detections (< {MIN_PIXEL_TERMS}) cannot "
                             "estimate it")

    lml, res = evaluate(theta, y)
    converged = bool(nf.converged)

    def probe(theta, res, idx):
        out = {}
        for sgn in (1.0, -1.0):
            th = theta.copy()
            th[idx] += sgn * PROBE_STEP
            out[sgn] = (*evaluate(th, res.y), th)
        return out

    for _ in range(3):  # rounds: probe every scale; after a walk, EM again, then probe again
        probes = {}
        walked = False
        for name, idx in groups:
            pr = probe(theta, res, idx)
            best_sgn = max(pr, key=lambda sg: pr[sg][0])
            if pr[best_sgn][0] > lml + PROBE_GAIN:
                walked = True
                notes.append(f"noise EM had stopped short on {name}: the marginal likelihood "
                             f"is {pr[best_sgn][0] - lml:.1f} nats higher at x"
                             f"{np.exp(best_sgn * PROBE_STEP):g}; moved on")
                lml, res, theta = pr[best_sgn]
                for _ in range(6):
                    th = theta.copy()
                    th[idx] += best_sgn * PROBE_STEP
                    l2, r2 = evaluate(th, res.y)
                    if not l2 > lml + PROBE_GAIN:
                        break
                    lml, res, theta = l2, r2, th
            else:
                probes[name] = pr
        if not walked:
            break
        converged = False
        # The other scales (pixel sigmas above all) follow the moved ones: EM from there.
        nf2 = estimate_noise(_unpack(pb, theta, free, update_log_vt), res.y, solve, max_em,
                             update_log_vt=update_log_vt, tol=0.01)
        steps[0] += nf2.map_steps
        theta = _pack(nf2.pb, free, update_log_vt)
        lml, res = evaluate(theta, nf2.res.y)
    else:
        probes = {name: probe(theta, res, idx) for name, idx in groups}
    if not walked:
        converged = converged or all(
            max(p[0] for p in pr.values()) <= lml + PROBE_GAIN for pr in probes.values())
    lml_best = max([lml] + [v[0] for pr in probes.values() for v in pr.values()])
    for name, idx in groups:
        pr = probes[name]
        flat_up = pr[1.0][0] > lml - DETERMINED_DROP
        flat_dn = pr[-1.0][0] > lml - DETERMINED_DROP
        if flat_up and flat_dn:
            status[name] = "assumed"
            base = float(np.exp(theta[idx[0]]))
            # The largest value within ASSUMED_DROP of the best, up to x1000, on a grid of
            # factors sqrt(10) (the likelihood is flat below: no smaller value is wrong).
            up = theta
            for k in range(1, 7):
                th = theta.copy()
                th[idx] += 0.5 * k * PROBE_STEP
                lk = pr[1.0][0] if k == 2 else evaluate(th, res.y)[0]
                if not lk > lml - ASSUMED_DROP:
                    break
                up = th
            theta = up
            notes.append(f"{name} is not determined by the data (the marginal likelihood "
                         f"changes < {DETERMINED_DROP} nats over x10 either way from "
                         f"{base:.3g}): assumed at {float(np.exp(theta[idx[0]])):.3g}, the "
                         "largest value within its 95 % profile-likelihood interval, so "
                         "intervals are not too narrow")
        elif flat_up or flat_dn:
            status[name] = "estimated (bounded on one side)"
        else:
            status[name] = "estimated"
    if any(v == "assumed" for k, v in status.items() if k in dict(groups)):
        lml, res = evaluate(theta, res.y)
    if progress is not None:
        progress("noise scales: " + ", ".join(f"{k} {v}" for k, v in status.items()))
    pb_out = _unpack(pb, theta, free, update_log_vt)
    return NoiseCheck(pb_out, res, status, _values(pb_out, theta, camera_names, groups),
                      converged, lml, notes, steps[0], float(lml_best))


def _values(pb: Problem, theta: np.ndarray, camera_names: list[str],
            groups: list[tuple[str, list[int]]]) -> dict[str, float]:
    """Scale values by name: pixel sigmas (px) and the probed process densities."""
    out = {f"pixel_sigma_{n}": float(np.exp(theta[i])) for i, n in enumerate(camera_names)}
    if pb.obs_rho is not None:
        rho = np.asarray(pb.obs_rho, float).ravel()
        out.update({f"pixel_rho_{n}": float(rho[i]) for i, n in enumerate(camera_names)})
    if pb.out_pi is not None:
        pi = np.asarray(pb.out_pi, float).ravel()
        out.update({f"outlier_rate_{n}": float(pi[i]) for i, n in enumerate(camera_names)})
    for name, idx in groups:
        out[name] = float(np.exp(theta[idx[0]]))
    return out
