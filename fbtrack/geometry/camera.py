"""The pinhole + OpenCV-distortion camera model, in numpy.

A :class:`Camera` holds intrinsics ``K`` (3, 3), distortion ``dist`` (5,) = (k1, k2, p1, p2, k3) and
the pose ``R_cam_tunnel`` (3, 3), ``t_cam_tunnel`` (3,) (m). Pixels ``(u, v)`` are (column, row) of
the distorted image as recorded, origin at the centre of the top-left pixel, as OpenCV.

The JAX twin used by the estimator lives in :mod:`fbtrack.estimate`; both agree with
``cv2.projectPoints``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from fbtrack.geometry.rotation import rodrigues, rotation_vector


def distort_normalised(xn: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply OpenCV's (k1, k2, p1, p2, k3) model to normalised coordinates ``xn`` (N, 2)."""
    k1, k2, p1, p2, k3 = np.asarray(dist, float).reshape(5)
    x, y = xn[:, 0], xn[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def project_points(
    points: np.ndarray, K: np.ndarray, dist: np.ndarray, R: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project tunnel-frame points (N, 3) to distorted pixels (N, 2); also returns depth (N,) in m.

    Points behind the camera (depth <= 0) get NaN pixels.
    """
    points = np.atleast_2d(np.asarray(points, float))
    p_cam = points @ np.asarray(R, float).T + np.asarray(t, float).reshape(1, 3)
    depth = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xn = p_cam[:, :2] / depth[:, None]
    xd = distort_normalised(xn, dist)
    uv = xd @ np.asarray(K, float)[:2, :2].T + np.asarray(K, float)[:2, 2]
    uv[depth <= 0] = np.nan
    return uv, depth


@dataclass(frozen=True)
class Camera:
    """One calibrated camera.

    Attributes
    ----------
    name: ``front``, ``left`` or ``top``.
    K: (3, 3) intrinsic matrix, px.
    dist: (5,) OpenCV distortion (k1, k2, p1, p2, k3).
    R_cam_tunnel: (3, 3) rotation taking tunnel-frame vectors into the camera frame.
    t_cam_tunnel: (3,) translation, m.
    image_size: (width, height) in px.
    fps: nominal frame rate, 1/s.
    """

    name: str
    K: np.ndarray
    dist: np.ndarray
    R_cam_tunnel: np.ndarray
    t_cam_tunnel: np.ndarray
    image_size: tuple[int, int] = (2688, 1520)
    fps: float = 30.0
    extras: dict = field(default_factory=dict, compare=False)

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in the tunnel frame (3,), m."""
        return -self.R_cam_tunnel.T @ self.t_cam_tunnel

    @property
    def rvec(self) -> np.ndarray:
        """Rotation vector (3,) of ``R_cam_tunnel``, rad (OpenCV ``rvec``)."""
        return rotation_vector(self.R_cam_tunnel)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) of tunnel-frame points (N, 3)."""
        return project_points(points, self.K, self.dist, self.R_cam_tunnel, self.t_cam_tunnel)[0]

    def depth(self, points: np.ndarray) -> np.ndarray:
        """Distance along the optical axis (N,) of tunnel-frame points (N, 3), m."""
        points = np.atleast_2d(points)
        return (points @ self.R_cam_tunnel.T + self.t_cam_tunnel)[:, 2]

    def undistort_pixels(self, uv: np.ndarray) -> np.ndarray:
        """Undistorted pixels (N, 2) (ideal pinhole with the same K) of distorted pixels (N, 2)."""
        import cv2

        uv = np.asarray(uv, float).reshape(-1, 1, 2)
        # OpenCV runs a fixed 5 iterations unless told to converge (see its docs).
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
        out = cv2.undistortPoints(uv, self.K, self.dist, R=None, P=self.K, criteria=criteria)
        return out.reshape(-1, 2)

    def ray(self, uv: np.ndarray) -> np.ndarray:
        """Unit viewing directions (N, 3) in the tunnel frame of distorted pixels (N, 2)."""
        q = self.undistort_pixels(uv)
        Kinv = np.linalg.inv(self.K)
        d_cam = np.c_[q, np.ones(len(q))] @ Kinv.T
        d = d_cam @ self.R_cam_tunnel
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether pixels (N, 2) lie inside the image, at least ``margin`` px from its edges."""
        w, h = self.image_size
        u, v = uv[:, 0], uv[:, 1]
        ok = np.isfinite(u) & np.isfinite(v)
        return ok & (u >= -0.5 + margin) & (u <= w - 0.5 - margin) & (v >= -0.5 + margin) & (
            v <= h - 0.5 - margin
        )

    def pixels_per_metre(self, point: np.ndarray) -> float:
        """Approximate image scale (px per m) at a tunnel-frame point (3,)."""
        z = float(self.depth(np.asarray(point)[None])[0])
        return float(np.sqrt(self.K[0, 0] * self.K[1, 1])) / z

    def with_pose(self, R_cam_tunnel: np.ndarray, t_cam_tunnel: np.ndarray) -> Camera:
        """A copy with another pose."""
        return replace(self, R_cam_tunnel=np.asarray(R_cam_tunnel, float),
                       t_cam_tunnel=np.asarray(t_cam_tunnel, float))

    def perturbed(self, rvec_delta: np.ndarray, t_delta_tunnel: np.ndarray) -> Camera:
        """A copy whose pose is rotated by ``rvec_delta`` (rad, camera frame, left-multiplied) and
        whose centre is moved by ``t_delta_tunnel`` (m, tunnel frame)."""
        R = rodrigues(rvec_delta) @ self.R_cam_tunnel
        centre = self.centre + np.asarray(t_delta_tunnel, float)
        return self.with_pose(R, -R @ centre)
