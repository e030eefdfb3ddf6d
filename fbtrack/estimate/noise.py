"""Noise scales by expectation-maximisation on the Gauss-Newton (Laplace) posterior.

For a residual group whose whitening scale is ``sqrt(theta)`` (pixel variance of a camera, the
white-noise acceleration density of an axis, the random-walk density of log v_T), the EM update is
``theta_new = theta_old * mean(E[r^2])`` with ``E[r^2] = r_MAP^2 + (J P J^T)_ii`` (r the currently
whitened residuals, J their Jacobian in the states involved, P the posterior covariance of those
states, jointly with the globals). EM moves slowly where components trade off (the log v_T random
walk against the vertical model error), so by default the log v_T density keeps its setting and
only the pixel sigmas and acceleration densities are updated. Gross outliers (beyond twice the
Huber threshold) are left out of the pixel update."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fbtrack.estimate.camera_jax import pixels_from_camera_frame
from fbtrack.estimate.dynamics import process_residual
from fbtrack.estimate.laplace import Marginals
from fbtrack.estimate.model import (
    Problem,
    camera_poses,
    physical_globals,
    whitened_reprojection,
)

jax.config.update("jax_enable_x64", True)

__all__ = ["em_update"]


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
        traj[:, :3], glob, pb.run)  # (T, C, 2, 3), (T, C, 2, G)
    Jx = jnp.concatenate([Jp, Jg], axis=-1)
    T = traj.shape[0]
    top = jnp.concatenate([P[:, :3, :3], cross[:, :3, :]], axis=2)
    bot = jnp.concatenate([jnp.swapaxes(cross[:, :3, :], 1, 2),
                           jnp.broadcast_to(P_glob, (T,) + P_glob.shape)], axis=2)
    Pj = jnp.concatenate([top, bot], axis=1)
    tr_obs = jnp.einsum("tcki,tij,tckj->tc", Jx, Pj, Jx)
    e2 = jnp.sum(e * e, axis=-1) + tr_obs

    def proc(x0, x1, gl, dt, f0, f1, qs):
        coef, g = physical_globals(gl, pb)
        return process_residual(pb.model, x0, x1, dt, f0, f1, coef, g, pb.consts, pb.q, qs)

    args = (traj[:-1], traj[1:], glob, pb.dt, pb.fan[:-1], pb.fan[1:], pb.qs)
    ax = (0, 0, None, 0, 0, 0, 0)
    r = jax.vmap(proc, in_axes=ax)(*args)
    J0, J1, J2 = jax.vmap(jax.jacfwd(proc, argnums=(0, 1, 2)), in_axes=ax)(*args)
    J = jnp.concatenate([J0, J1, J2], axis=2)
    G = P_glob.shape[0]
    row0 = jnp.concatenate([P[:-1], P_next, cross[:-1]], axis=2)
    row1 = jnp.concatenate([jnp.swapaxes(P_next, 1, 2), P[1:], cross[1:]], axis=2)
    row2 = jnp.concatenate([jnp.swapaxes(cross[:-1], 1, 2), jnp.swapaxes(cross[1:], 1, 2),
                            jnp.broadcast_to(P_glob, (T - 1, G, G))], axis=2)
    Pj = jnp.concatenate([row0, row1, row2], axis=1)  # (T-1, 2d+G, 2d+G)
    r2 = r * r + jnp.einsum("tki,tij,tkj->tk", J, Pj, J)
    return e, e2, r2


def em_update(y: dict, pb: Problem, m: Marginals, update_pixels: bool = True,
              update_log_vt: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One EM step: new (sigma (R, C) px, q (3,), qs (T-1,)) for ``pb`` at the MAP ``y``."""
    e, e2, r2 = _expected_squares(y, pb, m.P, m.P_next, m.cross, m.P_glob)
    e, e2, r2 = np.asarray(e), np.asarray(e2), np.asarray(r2)
    mask = np.asarray(pb.mask) > 0
    run = np.asarray(pb.run)
    k = float(pb.huber_k)
    sigma = np.array(pb.sigma, float)
    if update_pixels:
        inlier = mask & (np.sum(e * e, axis=-1) <= (2 * k) ** 2)
        for r in range(sigma.shape[0]):
            for c in range(sigma.shape[1]):
                sel = inlier[:, c] & (run == r)
                if sel.sum() >= 10:
                    # Truncating at 2k sigma drops ~1 % of a Gaussian's variance (ignored).
                    sigma[r, c] *= np.sqrt(np.mean(e2[sel, c]) / 2.0)
    w = np.asarray(pb.proc_w) > 0
    q = np.array(pb.q, float)
    for a in range(3):
        if w.sum() >= 10:
            q[a] *= 0.5 * (np.mean(r2[w, a]) + np.mean(r2[w, 3 + a]))
    qs = np.array(pb.qs, float)
    if update_log_vt and r2.shape[1] == 7:
        free = w & (qs > 1e-9)  # reference runs keep their constant v_T
        if free.sum() >= 10:
            qs[free] *= np.mean(r2[free, 6])
    return sigma, q, qs
