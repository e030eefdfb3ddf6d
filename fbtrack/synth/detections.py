"""Detections made from the twin's truth, without rendering: the estimator's test bench.

What a good detector would report: the true body centre projected through each true camera
(:meth:`fbtrack.geometry.Camera.project`), hidden where the tunnel hides it, with pixel noise,
random dropouts and a few gross outliers (an ember or a ghost taken for the sample). Each camera
keeps its own video frame numbers (``frame`` = insertion frame + scene frame), as the real
pipeline's detections table does.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from fbtrack.geometry.pixel_noise import ar1_noise
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.models import Rig


def detections_from_truth(flight, rig: Rig, tunnel: Tunnel, seconds: float | None = None,
                          seed: int = 0, pixel_sd: float = 1.0, dropout: float = 0.03,
                          outlier_fraction: float = 0.005, outlier_px: tuple[float, float] = (
                              25.0, 80.0),
                          insertion_frames: dict[str, int] | None = None,
                          pixel_rho: float = 0.0) -> pd.DataFrame:
    """A detections table (pipeline columns) of a twin flight seen by ``rig``.

    Parameters
    ----------
    flight: :class:`fbtrack.synth.physics.Flight`.
    rig: the true cameras (``TwinRun.rig``).
    seconds: length to sample (default: the whole flight), frames at ``rig.fps``.
    pixel_sd: 1-sigma isotropic pixel noise, px (stationary sd).
    pixel_rho: the noise's AR(1) coefficient from frame to frame, per camera and coordinate
    (0: white).
    dropout: fraction of visible frames with no detection.
    outlier_fraction: fraction of detections replaced by a gross error of ``outlier_px`` px.
    insertion_frames: per camera, the video frame of insertion (default 0).

    Returns one row per camera and scene frame: ``camera, frame, time, u, v, u_raw, v_raw,
    occluded, quality, phase``; NaN pixels where nothing is detected.
    """
    fps = rig.fps
    duration = flight.times[-1] if seconds is None else min(seconds, flight.times[-1])
    t = np.arange(int(np.floor(duration * fps + 1e-9)) + 1) / fps
    s = flight.at(t)
    p = s["position"]
    rng = np.random.default_rng([seed, 9107])
    parts = []
    for name, cam in rig.cameras.items():
        uv = cam.project(p)
        visible = cam.in_image(uv) & tunnel.visible_from(p, cam.centre)
        noise = rng.normal(0.0, pixel_sd, uv.shape)
        noise = ar1_noise(noise, pixel_rho)
        noisy = uv + noise
        bad = rng.random(len(t)) < outlier_fraction
        off = rng.uniform(*outlier_px, (len(t), 2)) * rng.choice([-1.0, 1.0], (len(t), 2))
        noisy[bad] += off[bad]
        missing = ~visible | (rng.random(len(t)) < dropout)
        noisy[missing] = np.nan
        und = np.full_like(noisy, np.nan)
        if (~missing).any():
            und[~missing] = cam.undistort_pixels(noisy[~missing])
        first = 0 if insertion_frames is None else int(insertion_frames.get(name, 0))
        parts.append(pd.DataFrame({
            "camera": name, "frame": first + np.arange(len(t)), "time": t,
            "u": und[:, 0], "v": und[:, 1], "u_raw": noisy[:, 0], "v_raw": noisy[:, 1],
            "occluded": ~visible, "quality": np.where(missing, 0.0, 1.0),
            "phase": np.asarray(s["phase"]),
        }))
    return pd.concat(parts, ignore_index=True)


def truth_table(flight, fps: float, seconds: float | None = None) -> pd.DataFrame:
    """Per scene frame ``time, x, y, z, vx, vy, vz, v_T, air_speed, fan, phase`` of a flight."""
    from fbtrack.synth.experiment import frames_truth

    return frames_truth(flight, flight.times[-1] if seconds is None else seconds, fps)
