"""Several views of one rig: a camera at its video's image size, triangulation, and each
camera's role (a side view across the flow, or a view along it) from its pose, not its name.

:func:`camera_at_size` maps a calibration onto an image of another size (a pure rescale, pixel
centres kept); :func:`triangulate` finds the tunnel-frame point (m) that undistorted pixels of
two or more cameras see (linear DLT). Both are numpy and know nothing of videos or tables.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera

__all__ = ["camera_at_size", "triangulate", "looks_along_flow", "side_views_first"]

#: A camera whose optical axis is within this angle of the flow (the tunnel frame's z) looks
#: along it (the CSIRO rig's top camera): it sees x and y, and depth is its poor axis.
AXIAL_ANGLE = np.deg2rad(45.0)


def camera_at_size(camera: Camera, size: tuple[int, int], what: str = "the video") -> Camera:
    """The camera with its intrinsics rescaled to an image ``size`` (w, h) px, pixel centres
    kept (``u' + 0.5 = (u + 0.5) * w' / w``).

    Only a pure rescale is allowed: a size of another aspect ratio (a crop, or a sensor mode
    that drops rows) moves the principal point by an unknown amount, so it raises an
    :class:`InputError` naming the camera, ``what`` has that size and both sizes. Sizes agree
    in aspect when each is within 1 px of the other scaled by the width's ratio (or the
    height's). The same rule as :func:`fbtrack.calibrate.rescaled_camera`.
    """
    w, h = camera.image_size
    W, H = int(size[0]), int(size[1])
    if (w, h) == (W, H):
        return camera
    if abs(H - h * W / w) > 1.0 and abs(W - w * H / h) > 1.0:
        raise InputError(
            f"camera {camera.name!r}: {what} is {W}x{H} px but its calibration photos are "
            f"{w}x{h} px, another aspect ratio ({W / H:.3f} vs {w / h:.3f}): a cropped image "
            "cannot be mapped onto the calibration; calibrate the camera at the video's size "
            "(or record the video at the photos' size)")
    K = camera.K.copy()
    sx, sy = W / w, H / h
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return replace(camera, K=K, image_size=(W, H))


def triangulate(cameras: list[Camera], uv: list[np.ndarray]) -> np.ndarray:
    """Linear (DLT) triangulation of undistorted pixels.

    ``uv[i]`` (N, 2) are undistorted px in ``cameras[i]`` (NaN where unseen); returns (N, 3) m
    in the tunnel frame, NaN where fewer than two cameras see the point.
    """
    n = len(uv[0])
    rows = np.zeros((n, 2 * len(cameras), 4))
    seen = np.zeros((n, len(cameras)), bool)
    for i, (cam, q) in enumerate(zip(cameras, uv, strict=True)):
        P = cam.K @ np.c_[cam.R_cam_tunnel, cam.t_cam_tunnel]
        q = np.asarray(q, float)
        ok = np.all(np.isfinite(q), axis=1)
        seen[:, i] = ok
        qq = np.where(ok[:, None], q, 0.0)
        rows[:, 2 * i] = (qq[:, 0:1] * P[2][None, :] - P[0][None, :]) * ok[:, None]
        rows[:, 2 * i + 1] = (qq[:, 1:2] * P[2][None, :] - P[1][None, :]) * ok[:, None]
    out = np.full((n, 3), np.nan)
    good = seen.sum(axis=1) >= 2
    if good.any():
        _, _, vt = np.linalg.svd(rows[good])
        X = vt[:, -1]
        with np.errstate(divide="ignore", invalid="ignore"):
            out[good] = X[:, :3] / X[:, 3:4]
    return out


def looks_along_flow(camera: Camera) -> bool:
    """Whether ``camera``'s optical axis is within :data:`AXIAL_ANGLE` of the tunnel frame's z
    (up or down the flow): a top or bottom view, whose image is of x and y."""
    axis = np.asarray(camera.R_cam_tunnel, float).T @ np.array([0.0, 0.0, 1.0])
    return bool(abs(axis[2]) >= np.cos(AXIAL_ANGLE) * np.linalg.norm(axis))


def side_views_first(cameras: dict[str, Camera]) -> list[str]:
    """Camera names with the side views (across the flow) first and the views along the flow
    after them, each group in the given order: the order the detector runs them in (a view
    along the flow is guided by the side views' 3D estimate)."""
    axial = {n: looks_along_flow(c) for n, c in cameras.items()}
    return [n for n in cameras if not axial[n]] + [n for n in cameras if axial[n]]
