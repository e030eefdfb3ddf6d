"""The pinhole + OpenCV-distortion camera in JAX (the twin of :mod:`fbtrack.geometry.camera`).

Every function is pure ``jnp`` (float64, differentiable, vmappable) and agrees with
``cv2.projectPoints`` to 1e-9 px. Pose refinements follow the calibration-file convention
(:mod:`fbtrack.io.calibration`): ``R = Exp(d_omega) @ R0`` with ``d_omega`` (3,) rad in the camera
frame, ``t = t0 + d_t`` (3,) m.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["hat", "so3_exp", "refine_pose", "project", "pixels_from_camera_frame",
           "project_cameras"]


def hat(w: jnp.ndarray) -> jnp.ndarray:
    """Skew matrix (3, 3) of a 3-vector ``w`` (``hat(w) @ v == cross(w, v)``)."""
    z = jnp.zeros((), w.dtype)
    return jnp.array([[z, -w[2], w[1]], [w[2], z, -w[0]], [-w[1], w[0], z]])


def so3_exp(w: jnp.ndarray) -> jnp.ndarray:
    """Rotation matrix (3, 3) of a rotation vector ``w`` (3,) rad (Rodrigues).

    Uses Taylor series below 1e-6 rad so that values and derivatives stay finite at 0.
    """
    theta2 = w @ w
    small = theta2 < 1e-12
    safe2 = jnp.where(small, 1.0, theta2)  # double-where keeps gradients finite at w = 0
    theta = jnp.sqrt(safe2)
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / safe2)
    k = hat(w)
    return jnp.eye(3, dtype=w.dtype) + a * k + b * (k @ k)


def refine_pose(R0: jnp.ndarray, t0: jnp.ndarray, delta: jnp.ndarray
                ) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Refined pose (R (3, 3), t (3,)) from the calibrated ``R0``, ``t0`` and ``delta`` (6,) =
    (d_omega rad, d_t m)."""
    return so3_exp(delta[:3]) @ R0, t0 + delta[3:]


def project(points: jnp.ndarray, K: jnp.ndarray, dist: jnp.ndarray, R: jnp.ndarray,
            t: jnp.ndarray) -> jnp.ndarray:
    """Distorted pixels (..., 2) of tunnel-frame points (..., 3).

    ``K`` (3, 3) px, ``dist`` (5,) = (k1, k2, p1, p2, k3), ``R`` (3, 3), ``t`` (3,) m with
    ``p_cam = R @ p + t``. Points must lie in front of the camera (no check: the estimator keeps
    the path inside the tunnel).
    """
    return pixels_from_camera_frame(points @ R.T + t, K, dist)


def pixels_from_camera_frame(pc: jnp.ndarray, K: jnp.ndarray, dist: jnp.ndarray) -> jnp.ndarray:
    """Distorted pixels (..., 2) of camera-frame points ``pc`` (..., 3); ``K`` (..., 3, 3) and
    ``dist`` (..., 5) broadcast against the leading axes of ``pc``."""
    x = pc[..., 0] / pc[..., 2]
    y = pc[..., 1] / pc[..., 2]
    k1, k2, p1, p2, k3 = (dist[..., i] for i in range(5))
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    u = K[..., 0, 0] * xd + K[..., 0, 1] * yd + K[..., 0, 2]
    v = K[..., 1, 1] * yd + K[..., 1, 2]
    return jnp.stack([u, v], axis=-1)


def project_cameras(points: jnp.ndarray, K: jnp.ndarray, dist: jnp.ndarray, R: jnp.ndarray,
                    t: jnp.ndarray) -> jnp.ndarray:
    """Project points (N, 3) through C cameras at once: ``K`` (C, 3, 3), ``dist`` (C, 5), ``R``
    (C, 3, 3), ``t`` (C, 3) -> pixels (N, C, 2)."""
    return jax.vmap(project, in_axes=(None, 0, 0, 0, 0), out_axes=1)(points, K, dist, R, t)
