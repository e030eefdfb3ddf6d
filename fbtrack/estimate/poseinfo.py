"""How well can flights pin the cameras? The Fisher information of the camera poses.

A bundle adjustment with every frame's 3D position free (no dynamics): each frame seen by two or
more cameras gives the cameras' 6-parameter pose refinements (the estimator's convention,
``R = Exp(d_omega) R0``, ``t = t0 + d_t``) the information of its detections with the point
eliminated by a Schur complement; frames seen by one camera give none. Adding the calibration's
pose priors gives the posterior covariance of the refinements that the flights can reach. It
ignores what the dynamics add (a lower bound on information; on the twin's 20 s runs it matches
the estimator's Laplace posterior of the loose camera's centre to ~5 %), and costs milliseconds,
so it answers *before* a campaign how many runs, how long, and how well the other cameras must be
calibrated for a camera to come back within a given tolerance.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from fbtrack._jax import enable_x64
from fbtrack.estimate.camera_jax import hat, project, so3_exp
from fbtrack.geometry.camera import Camera

__all__ = ["pose_posterior", "centre_covariance", "line_of_sight_frame"]


def _pixels(delta, p, K, dist, R0, t0):
    return project(p, K, dist, so3_exp(delta[:3]) @ R0, t0 + delta[3:])


_JAC_POSE = jax.jit(jax.vmap(jax.jacfwd(_pixels, 0), (None, 0, None, None, None, None)))
_JAC_POINT = jax.jit(jax.vmap(jax.jacfwd(_pixels, 1), (None, 0, None, None, None, None)))


def pose_posterior(cameras: dict[str, Camera], pose_cov: dict[str, np.ndarray],
                   paths: Sequence[np.ndarray], seen: Sequence[np.ndarray],
                   sigma_px: float | dict[str, float] = 1.0) -> np.ndarray:
    """Posterior covariance (6C, 6C) of the cameras' pose refinements (d_omega rad, d_t m per
    camera, in the order of ``cameras``) from flights with free per-frame positions.

    ``paths``: per run the positions (T_r, 3) m in the tunnel frame (the truth, or a fitted
    path: the information is evaluated there); ``seen``: per run (T_r, C) bool, which camera
    detects each frame; ``pose_cov``: the calibration's prior (6, 6) per camera; ``sigma_px``:
    detection noise, px (one value or per camera).
    """
    enable_x64()
    names = list(cameras)
    C = len(names)
    sig = np.array([sigma_px[n] if isinstance(sigma_px, dict) else sigma_px for n in names],
                   float)
    H = np.zeros((6 * C, 6 * C))
    for pts, vis in zip(paths, seen, strict=True):
        pts = np.asarray(pts, float)
        vis = np.asarray(vis, bool)
        ok = vis.sum(axis=1) >= 2  # a single view leaves the point free: no information
        if not ok.any():
            continue
        pts, vis = pts[ok], vis[ok]
        T = len(pts)
        A = np.zeros((T, C, 2, 6))
        B = np.zeros((T, C, 2, 3))
        for c, n in enumerate(names):
            cam = cameras[n]
            args = (jnp.zeros(6), jnp.asarray(pts), jnp.asarray(cam.K, float),
                    jnp.asarray(cam.dist, float), jnp.asarray(cam.R_cam_tunnel, float),
                    jnp.asarray(cam.t_cam_tunnel, float))
            w = vis[:, c, None, None] / sig[c]
            A[:, c] = np.asarray(_JAC_POSE(*args)) * w
            B[:, c] = np.asarray(_JAC_POINT(*args)) * w
        Hpp = np.einsum("tcki,tckj->tij", B, B)                       # (T, 3, 3)
        Hcp = np.einsum("tcki,tckj->tcij", A, B).reshape(T, 6 * C, 3)  # (T, 6C, 3)
        for c in range(C):
            H[6 * c:6 * c + 6, 6 * c:6 * c + 6] += np.einsum("tki,tkj->ij", A[:, c], A[:, c])
        H -= np.einsum("tai,tij,tbj->ab", Hcp, np.linalg.inv(Hpp), Hcp)
    prior = np.zeros_like(H)
    for c, n in enumerate(names):
        prior[6 * c:6 * c + 6, 6 * c:6 * c + 6] = np.linalg.inv(pose_cov[n])
    P = np.linalg.inv(H + prior)
    return 0.5 * (P + P.T)


def centre_covariance(camera: Camera, pose_cov: np.ndarray) -> np.ndarray:
    """Covariance (3, 3) m^2 of a camera's centre in the tunnel frame from the covariance (6, 6)
    of its pose refinement (d_omega, d_t) about ``camera``: ``d_c = -R^T [t]_x d_omega - R^T
    d_t`` (the inverse of :func:`fbtrack.estimate.simulate.pose_covariance`)."""
    enable_x64()
    R = np.asarray(camera.R_cam_tunnel, float)
    t = np.asarray(camera.t_cam_tunnel, float)
    J = np.hstack([-R.T @ np.asarray(hat(jnp.asarray(t))), -R.T])
    return J @ np.asarray(pose_cov, float) @ J.T


def line_of_sight_frame(camera: Camera, target: np.ndarray) -> np.ndarray:
    """Rows (3, 3): the unit line of sight from ``camera``'s centre to ``target`` (3,), then the
    horizontal direction across it and the third (mostly vertical) across it. For the top camera,
    whose line of sight is vertical, the second row is the tunnel x axis made orthogonal."""
    a = np.asarray(target, float) - camera.centre
    a /= np.linalg.norm(a)
    ref = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    b = np.cross(ref, a)
    b /= np.linalg.norm(b)
    return np.stack([a, b, np.cross(a, b)])
