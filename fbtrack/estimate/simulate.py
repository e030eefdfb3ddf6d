"""Synthetic flights with known truth for the estimator's tests and benchmarks.

:func:`simulate_flight` integrates the vertical drag ODE of a brand whose terminal velocity decays
slowly (linear trend plus a small random walk), with random lateral forcing, turbulence, an
operator who trims the fan in steps (the air following with the tunnel's flow lag) or, for
``model="ballistic"``, a sphere dropped in still air. :func:`detections_from_flight` projects the
truth through the rig's cameras (:meth:`fbtrack.geometry.Camera.project`) with pixel noise,
dropouts, occlusion gaps and a few gross outliers, giving a detections table in the pipeline's
format. Independent of the estimator's own code (numpy, RK4 on sub-steps), so it is a fair test.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from fbtrack.estimate.dynamics import G0, lagged_fan
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.pixel_noise import ar1_noise
from fbtrack.geometry.tunnel import AirMapping, Tunnel

__all__ = ["SimFlight", "simulate_flight", "detections_from_flight", "perturb_cameras", "draw_air",
           "calibration_with_errors", "calibration_about_centres", "pose_covariance"]


@dataclass
class SimFlight:
    """Truth of one simulated flight: per frame ``times`` (T,) s, ``position``, ``velocity``
    (T, 3), ``v_T``, ``air_speed``, ``fan`` (effective, lagged) (T,); the fan ``fan_log``
    (DataFrame ``time, fan``); the true ``air`` mapping; ``g`` m/s^2."""

    times: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    v_T: np.ndarray
    air_speed: np.ndarray
    fan: np.ndarray
    fan_log: pd.DataFrame
    air: AirMapping
    g: float = G0
    extras: dict = field(default_factory=dict)


def simulate_flight(tunnel: Tunnel, seconds: float = 10.0, fps: float = 30.0, seed: int = 0,
                    v_T0: float = 5.5, v_T_slope: float = -0.02, v_T_walk: float = 0.01,
                    lateral_q: float = 0.01, vertical_q: float = 0.005,
                    z_hover: float = 1.05, air: AirMapping | None = None,
                    fan_interval: float = 3.0, model: str = "drag",
                    substeps: int = 8) -> SimFlight:
    """Simulate one flight sampled at ``fps`` for ``seconds``.

    ``v_T`` m/s starts at ``v_T0`` and changes by ``v_T_slope`` m/s per s plus a random walk of
    ``v_T_walk`` m/s per sqrt(s). ``lateral_q``/``vertical_q`` are the spectral densities
    (m^2/s^3) of random accelerations; laterally a weak spring (0.3 s^-2) keeps the brand near
    the axis, and drag damps the lateral velocity. The fan is re-trimmed every ``fan_interval``
    s to hold ``z_hover`` (0.5 % steps).
    ``air`` is the true mapping (default: the tunnel's). ``model="ballistic"``: a sphere
    released at rest near the top of the window in still air (no fan, no drag).
    """
    rng = np.random.default_rng(seed)
    air = air or tunnel.air
    n = int(round(seconds * fps)) + 1
    times = np.arange(n) / fps
    h = 1.0 / (fps * substeps)
    other = _OTHER_FLIGHTS.get(model)  # the default: a brand hovering in the tunnel
    if other is not None:
        return other(rng, times, h, substeps, air)

    # Terminal velocity history on the fine grid.
    n_fine = (n - 1) * substeps + 1
    t_fine = np.arange(n_fine) * h
    walk = np.cumsum(rng.normal(0, v_T_walk * np.sqrt(h), n_fine))
    vt_fine = v_T0 + v_T_slope * t_fine + walk
    # Operator: fan steps that would hold the brand at z_hover given its current v_T.
    log_t, log_f = [-5.0], []
    setting = round(tunnel.fan_for_hover(v_T0, z_hover, air) * 2) / 2
    log_f.append(setting)
    t_next = fan_interval * rng.uniform(0.6, 1.0)
    while t_next < seconds:
        k = int(t_next / h)
        new = round(tunnel.fan_for_hover(vt_fine[k], z_hover, air) * 2) / 2
        if new != log_f[-1]:
            log_t.append(t_next)
            log_f.append(new)
        t_next += fan_interval * rng.uniform(0.7, 1.3)
    fan_fine = lagged_fan(t_fine, np.array(log_t), np.array(log_f), air.flow_lag)

    def accel(p, v, k, noise):
        u = float(tunnel.air_speed(p[2], fan_fine[k], air))
        rel = u - v[2]
        inv = G0 / vt_fine[k] ** 2
        az = G0 * (rel * abs(rel) / vt_fine[k] ** 2 - 1.0)
        # Lateral: drag on the lateral relative velocity plus a weak spring towards the axis.
        lat = -inv * abs(rel) * v[:2] - 0.3 * p[:2]
        return np.array([lat[0], lat[1], az]) + noise

    z0 = tunnel.hover_height(v_T0, fan_fine[0], air) + rng.normal(0, 0.05)
    p = np.array([rng.normal(0, 0.03), rng.normal(0, 0.03), z0])
    v = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), rng.normal(0, 0.05)])
    sd_noise = np.sqrt(np.array([lateral_q, lateral_q, vertical_q]) / h)
    P, V = np.empty((n_fine, 3)), np.empty((n_fine, 3))
    for k in range(n_fine):
        P[k], V[k] = p, v
        if k == n_fine - 1:
            break
        noise = rng.normal(0, 1, 3) * sd_noise
        # RK4 with the random forcing held over the sub-step.
        k1v = accel(p, v, k, noise)
        k1p = v
        k2v = accel(p + 0.5 * h * k1p, v + 0.5 * h * k1v, k, noise)
        k2p = v + 0.5 * h * k1v
        k3v = accel(p + 0.5 * h * k2p, v + 0.5 * h * k2v, k, noise)
        k3p = v + 0.5 * h * k2v
        k4v = accel(p + h * k3p, v + h * k3v, k + 1, noise)
        k4p = v + h * k3v
        p = p + h / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
        v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    idx = np.arange(n) * substeps
    pos, vel = P[idx], V[idx]
    fan = fan_fine[idx]
    u = np.asarray(tunnel.air_speed(pos[:, 2], fan, air))
    return SimFlight(times, pos, vel, vt_fine[idx], u, fan,
                     pd.DataFrame({"time": log_t, "fan": log_f}), air, G0)


def detections_from_flight(flight: SimFlight, cameras: dict[str, Camera], seed: int = 0,
                           pixel_sd: float = 1.0, dropout: float = 0.05,
                           gap_seconds: float = 1.0, outlier_fraction: float = 0.005,
                           tunnel: Tunnel | None = None, pixel_rho: float = 0.0
                           ) -> pd.DataFrame:
    """A detections table (one row per camera and frame) of the true path.

    Pixel noise ``pixel_sd`` px (stationary sd; an AR(1) in time with coefficient
    ``pixel_rho`` per camera and coordinate, white at 0), random ``dropout`` fraction, one
    occlusion gap of ``gap_seconds`` per camera at a random time, ``outlier_fraction`` gross
    outliers (30-80 px off). If ``tunnel`` is given its windows and occluders hide what they
    hide. Missing detections are NaN rows (``occluded`` True for the gap and the hidden ones).
    """
    rng = np.random.default_rng(seed + 7919)
    T = len(flight.times)
    rows = []
    for name, cam in cameras.items():
        uv = cam.project(flight.position)
        seen = cam.in_image(uv)
        if tunnel is not None:
            seen &= tunnel.visible_from(flight.position, cam.centre)
        occluded = ~seen
        if gap_seconds > 0:
            g0 = rng.uniform(0, max(flight.times[-1] - gap_seconds, 0))
            occluded |= (flight.times >= g0) & (flight.times < g0 + gap_seconds)
        drop = rng.random(T) < dropout
        noise = rng.normal(0, pixel_sd, uv.shape)
        noise = ar1_noise(noise, pixel_rho)
        noisy = uv + noise
        bad = rng.random(T) < outlier_fraction
        off = rng.uniform(30, 80, (T, 2)) * rng.choice([-1, 1], (T, 2))
        noisy[bad] += off[bad]
        missing = occluded | drop
        noisy[missing] = np.nan
        und = np.full_like(noisy, np.nan)
        ok = ~missing
        if ok.any():
            und[ok] = cam.undistort_pixels(noisy[ok])
        rows.append(pd.DataFrame({
            "camera": name, "frame": np.arange(T), "time": flight.times,
            "u": und[:, 0], "v": und[:, 1], "u_raw": noisy[:, 0], "v_raw": noisy[:, 1],
            "quality": np.where(missing, 0.0, 1.0), "occluded": occluded,
            "phase": "flaming",
        }))
    return pd.concat(rows, ignore_index=True)


def perturb_cameras(cameras: dict[str, Camera], rotation_deg: float, translation_m: float,
                    seed: int = 0, names: tuple[str, ...] | None = None) -> dict[str, Camera]:
    """Copies of ``cameras`` with the named ones (default all) rotated by ``rotation_deg`` about a
    random axis and moved by ``translation_m`` in a random direction."""
    rng = np.random.default_rng(seed + 104729)
    out = {}
    for name, cam in cameras.items():
        if names is not None and name not in names:
            out[name] = cam
            continue
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        out[name] = cam.perturbed(np.deg2rad(rotation_deg) * axis, translation_m * direction)
    return out


def draw_air(air: AirMapping, seed: int) -> AirMapping:
    """A 'true' air mapping drawn from the prior stated by ``air`` (means and sds)."""
    from dataclasses import replace

    rng = np.random.default_rng(seed + 15485863)
    z = rng.standard_normal(4)
    return replace(air, fan_gain=air.fan_gain + air.fan_gain_sd * z[0],
                   fan_offset=air.fan_offset + air.fan_offset_sd * z[1],
                   core_factor=air.core_factor + air.core_factor_sd * z[2],
                   core_slope=air.core_slope + air.core_slope_sd * z[3])


def calibration_with_errors(cameras: dict[str, Camera], rotation_sd: float,
                            translation_sd: float, seed: int):
    """A :class:`~fbtrack.io.calibration.Calibration` whose poses err from the true ``cameras``
    by draws from the covariance it states (``rotation_sd`` rad, ``translation_sd`` m per axis,
    in the estimator's convention ``R = Exp(d_omega) R0``, ``t = t0 + d_t``)."""
    from fbtrack.geometry.rotation import rodrigues
    from fbtrack.io.calibration import Calibration

    rng = np.random.default_rng(seed + 32452843)
    cams, covs = {}, {}
    cov = np.diag([rotation_sd ** 2] * 3 + [translation_sd ** 2] * 3)
    for name, cam in cameras.items():
        w = rng.normal(0, rotation_sd, 3)
        dt = rng.normal(0, translation_sd, 3)
        # The calibration reports R0 with truth = Exp(w) R0, t_true = t0 + dt.
        R0 = rodrigues(-w) @ cam.R_cam_tunnel
        cams[name] = cam.with_pose(R0, cam.t_cam_tunnel - dt)
        covs[name] = cov.copy()
    return Calibration(cams, covs)


def pose_covariance(camera: Camera, rotation_sd: float, centre_sd: float) -> np.ndarray:
    """Covariance (6, 6) of the estimator's pose refinement (d_omega rad, d_t m) for independent
    errors of a camera's rotation (``rotation_sd`` rad per axis, camera frame) and of its centre
    (``centre_sd`` m per axis, tunnel frame): ``d_t = [R c]_x d_omega - R d_c``."""
    R = camera.R_cam_tunnel
    c = R @ camera.centre
    # The skew matrix [R c]_x in numpy: this runs in float64 whether or not JAX's x64 is on.
    a = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
    Sw = np.eye(3) * rotation_sd ** 2
    Sc = np.eye(3) * centre_sd ** 2
    cov = np.zeros((6, 6))
    cov[:3, :3] = Sw
    cov[3:, :3] = a @ Sw
    cov[:3, 3:] = (a @ Sw).T
    cov[3:, 3:] = a @ Sw @ a.T + R @ Sc @ R.T
    return 0.5 * (cov + cov.T)


def calibration_about_centres(cameras: dict[str, Camera], rotation_sd: float, centre_sd: float,
                              seed: int):
    """A :class:`~fbtrack.io.calibration.Calibration` whose cameras err from the true
    ``cameras`` the way a chequerboard calibration does: each turned about its own centre by a
    draw of ``rotation_sd`` rad per axis and its centre moved by a draw of ``centre_sd`` m per
    axis, stating exactly that covariance (:func:`pose_covariance`, in the estimator's
    ``R = Exp(dw) R0, t = t0 + dt`` convention)."""
    from fbtrack.geometry.rotation import rodrigues
    from fbtrack.io.calibration import Calibration

    rng = np.random.default_rng(seed + 32452843)
    cams, covs = {}, {}
    for name, cam in cameras.items():
        w = rng.normal(0, rotation_sd, 3)
        dc = rng.normal(0, centre_sd, 3)
        R0 = rodrigues(-w) @ cam.R_cam_tunnel          # truth = Exp(w) R0
        centre0 = cam.centre - dc
        cams[name] = cam.with_pose(R0, -R0 @ centre0)
        covs[name] = pose_covariance(cams[name], rotation_sd, centre_sd)
    return Calibration(cams, covs)


def _dropped_sphere(rng: np.random.Generator, times: np.ndarray, h: float, substeps: int,
                    air: AirMapping) -> SimFlight:
    """A sphere released near the top of the window in still air (no fan, no drag)."""
    n = len(times)
    p = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 1.9])
    v = np.array([rng.normal(0, 0.1), rng.normal(0, 0.1), rng.uniform(0.5, 1.0)])
    pos, vel = [], []
    for _ in range(n):
        pos.append(p.copy())
        vel.append(v.copy())
        for _ in range(substeps):
            p = p + h * v + 0.5 * h * h * np.array([0, 0, -G0])
            v = v + h * np.array([0, 0, -G0])
    zeros = np.zeros(n)
    return SimFlight(times, np.array(pos), np.array(vel), zeros, zeros, zeros,
                     pd.DataFrame({"time": [0.0], "fan": [0.0]}), air, G0)


#: Flights other than the hovering brand, by ``simulate_flight``'s ``model``.
_OTHER_FLIGHTS = {"ballistic": _dropped_sphere}
