"""Pixel noise for the simulators (the twin's truth-derived detections, the estimator's
simulated flights and throws): white, or persistent from frame to frame."""

from __future__ import annotations

import numpy as np

__all__ = ["ar1_noise"]


def ar1_noise(white: np.ndarray, rho: float) -> np.ndarray:
    """Stationary AR(1) noise (T, ...) along the first axis from white noise ``white`` (T, ...)
    of the wanted stationary sd: ``n_0 = w_0``, ``n_t = rho n_t-1 + sqrt(1 - rho^2) w_t``; the
    input itself (not a copy) where ``rho`` is 0."""
    if not rho:
        return white
    out = np.array(white, float)
    innov = np.sqrt(1.0 - rho ** 2)
    for t in range(1, len(out)):
        out[t] = rho * out[t - 1] + innov * out[t]
    return out
