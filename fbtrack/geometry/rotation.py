"""Rotations in numpy: Rodrigues vectors, look-at frames and small tilts.

Conventions (docs/conventions.md): ``R_cam_tunnel`` maps tunnel-frame vectors into the camera frame,
``p_cam = R_cam_tunnel @ p_tunnel + t_cam_tunnel``. Camera frame: x right, y down, z forward
(OpenCV).
"""

from __future__ import annotations

import numpy as np


def rodrigues(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) from a rotation vector (3,) in rad (axis times angle)."""
    rvec = np.asarray(rvec, dtype=float).reshape(3)
    theta = float(np.linalg.norm(rvec))
    if theta < 1e-12:
        k = np.array(
            [[0.0, -rvec[2], rvec[1]], [rvec[2], 0.0, -rvec[0]], [-rvec[1], rvec[0], 0.0]]
        )
        return np.eye(3) + k
    axis = rvec / theta
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(theta) * k + (1.0 - np.cos(theta)) * (k @ k)


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) in rad of a rotation matrix (3, 3) (inverse of :func:`rodrigues`)."""
    R = np.asarray(R, dtype=float)
    cos_theta = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_theta))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-9:
        return w / 2.0
    if np.pi - theta < 1e-6:
        # Near 180 deg: take the axis from the symmetric part.
        M = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(M), 0.0, None))
        i = int(np.argmax(axis))
        axis = M[:, i] / np.sqrt(M[i, i])
        return axis * theta
    return w * theta / (2.0 * np.sin(theta))


def look_at_rotation(position: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``R_cam_tunnel`` (3, 3) of a camera at ``position`` looking at ``target``.

    ``up`` is the tunnel-frame direction that should appear upwards (towards -v) in the image.
    """
    forward = np.asarray(target, float) - np.asarray(position, float)
    forward /= np.linalg.norm(forward)
    down = -np.asarray(up, float)
    down = down - forward * float(down @ forward)
    norm = np.linalg.norm(down)
    if norm < 1e-9:
        raise ValueError("camera 'up' direction is parallel to its viewing direction")
    down /= norm
    right = np.cross(down, forward)
    return np.stack([right, down, forward])


def rotation_from_tilt(roll_pitch_yaw_deg: np.ndarray) -> np.ndarray:
    """Small extra camera-frame rotation (3, 3): roll about z (optical axis), pitch about x, yaw
    about y, applied in that order, angles in degrees."""
    roll, pitch, yaw = np.deg2rad(np.asarray(roll_pitch_yaw_deg, float))
    return (
        rodrigues(np.array([0.0, yaw, 0.0]))
        @ rodrigues(np.array([pitch, 0.0, 0.0]))
        @ rodrigues(np.array([0.0, 0.0, roll]))
    )
