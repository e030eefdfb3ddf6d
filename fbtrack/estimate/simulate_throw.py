"""Thrown and dropped objects seen by random rigs: truth for fits of any rig.

fbtrack's own twin is a tunnel with three cameras named front, left and top. Another lab's
recording is a ball thrown across a room, a particle dropped in a column, seen by two to six
cameras with names of their own, in a frame whose "down" need not be -z. :func:`random_rig`
draws such a rig, :func:`thrown_flight` integrates a throw (gravity along any direction,
optionally quadratic drag), and :func:`detections_from_rig` makes its detections table. Numpy
only (RK4 on sub-steps), independent of the estimator's code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from fbtrack.geometry.camera import Camera
from fbtrack.geometry.pixel_noise import ar1_noise
from fbtrack.geometry.rotation import look_at_rotation, rodrigues

__all__ = ["Throw", "thrown_flight", "random_rig", "detections_from_rig", "rotated_frame"]

G_STANDARD = 9.80665  # m/s^2


@dataclass(frozen=True)
class Throw:
    """Truth of one throw: ``times`` (T,) s, ``position``, ``velocity`` (T, 3) in the rig's
    frame, ``g`` m/s^2 along the unit vector ``down`` (3,), and ``v_T`` m/s of its quadratic
    drag (inf: none)."""

    times: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    g: float
    down: np.ndarray
    v_T: float


def thrown_flight(seconds: float = 1.0, fps: float = 60.0, seed: int = 0,
                  g: float = G_STANDARD, down: np.ndarray | None = None,
                  v_T: float = np.inf, speed: float = 4.0, substeps: int = 16) -> Throw:
    """A throw from near the origin with a random launch of ``speed`` m/s (upward component
    against ``down``), under gravity ``g`` along ``down`` (default -z) and quadratic drag of
    terminal velocity ``v_T`` (acceleration ``-g |v| v / v_T^2``); sampled at ``fps``."""
    rng = np.random.default_rng(seed)
    d = np.array([0.0, 0.0, -1.0]) if down is None else np.asarray(down, float)
    d = d / np.linalg.norm(d)
    n = int(round(seconds * fps)) + 1
    h = 1.0 / (fps * substeps)
    lateral = rng.normal(size=3)
    lateral -= d * float(lateral @ d)
    lateral /= np.linalg.norm(lateral)
    # Up at 45-70 deg: it rises and falls within the second.
    ang = np.deg2rad(rng.uniform(45, 70))
    v = speed * (np.cos(ang) * lateral - np.sin(ang) * d)
    p = rng.normal(0, 0.05, 3)
    k = 0.0 if not np.isfinite(v_T) else g / v_T ** 2

    def acc(vel):
        return g * d - k * np.linalg.norm(vel) * vel

    pos, vel = [], []
    for _ in range(n):
        pos.append(p.copy())
        vel.append(v.copy())
        for _ in range(substeps):
            k1v = acc(v)
            k2v = acc(v + 0.5 * h * k1v)
            k3v = acc(v + 0.5 * h * k2v)
            k4v = acc(v + h * k3v)
            p = p + h * (v + h / 6.0 * (k1v + k2v + k3v))
            v = v + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return Throw(np.arange(n) / fps, np.array(pos), np.array(vel), float(g), d, float(v_T))


def random_rig(throw: Throw, n_cameras: int, seed: int = 0,
               names: list[str] | None = None) -> dict[str, Camera]:
    """``n_cameras`` cameras with free names, 2-5 m from the throw's middle, all round it and
    above or below it, each looking at the middle (within a few cm), focal length 800-2000 px,
    1920 x 1080 px, a small radial distortion; the image's up is against ``throw.down``."""
    rng = np.random.default_rng(seed + 7)
    mid = 0.5 * (throw.position.min(axis=0) + throw.position.max(axis=0))
    up = -throw.down
    # Two directions across 'up', so cameras spread around the vertical of this frame.
    a = np.cross(up, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 0.1:
        a = np.cross(up, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    names = names or [f"cam{k}_{chr(97 + int(rng.integers(26)))}" for k in range(n_cameras)]
    cams = {}
    az0 = rng.uniform(0, 2 * np.pi)
    for k, name in enumerate(names[:n_cameras]):
        az = az0 + 2 * np.pi * k / n_cameras + rng.uniform(-0.4, 0.4)
        el = rng.uniform(-0.4, 0.6)
        dist = rng.uniform(2.0, 5.0)
        centre = mid + dist * (np.cos(el) * (np.cos(az) * a + np.sin(az) * b) + np.sin(el) * up)
        R = look_at_rotation(centre, mid + rng.normal(0, 0.03, 3), up)
        f = rng.uniform(800, 2000)
        K = np.array([[f, 0, 959.5 + rng.normal(0, 5)], [0, f, 539.5 + rng.normal(0, 5)],
                      [0, 0, 1]])
        dist_c = np.array([rng.normal(0, 0.05), 0.0, 0.0, 0.0, 0.0])
        cams[name] = Camera(name, K, dist_c, R, -R @ centre, (1920, 1080), 1.0 / float(
            np.median(np.diff(throw.times))))
    return cams


def detections_from_rig(throw: Throw, cameras: dict[str, Camera], pixel_sd: float = 1.0,
                        seed: int = 0, dropout: float = 0.05, pixel_rho: float = 0.0
                        ) -> pd.DataFrame:
    """Detections (``camera, frame, time, u_raw, v_raw``; NaN where the object is outside the
    image or dropped out) with Gaussian pixel noise of ``pixel_sd`` px (stationary sd; an AR(1)
    from frame to frame with coefficient ``pixel_rho`` per camera and coordinate, white at
    0)."""
    rng = np.random.default_rng(seed + 11)
    rows = []
    T = len(throw.times)
    for name, cam in cameras.items():
        noise = rng.normal(0, pixel_sd, (T, 2))
        noise = ar1_noise(noise, pixel_rho)
        uv = cam.project(throw.position) + noise
        miss = ~cam.in_image(uv) | (rng.random(T) < dropout)
        uv[miss] = np.nan
        rows.append(pd.DataFrame({"camera": name, "frame": np.arange(T), "time": throw.times,
                                  "u_raw": uv[:, 0], "v_raw": uv[:, 1]}))
    return pd.concat(rows, ignore_index=True)


def rotated_frame(throw: Throw, cameras: dict[str, Camera], seed: int
                  ) -> tuple[Throw, dict[str, Camera]]:
    """The same throw and rig expressed in a randomly rotated frame (a lab whose frame's -z is
    not down): positions and velocities rotated, cameras' poses rotated with them (their
    pictures unchanged), ``down`` rotated."""
    rng = np.random.default_rng(seed + 13)
    w = rng.normal(size=3)
    Rw = rodrigues(w / np.linalg.norm(w) * rng.uniform(0.3, 2.5))  # p_new = Rw p_old
    t2 = Throw(throw.times, throw.position @ Rw.T, throw.velocity @ Rw.T, throw.g,
               Rw @ throw.down, throw.v_T)
    cams = {n: c.with_pose(c.R_cam_tunnel @ Rw.T, c.t_cam_tunnel) for n, c in cameras.items()}
    return t2, cams
