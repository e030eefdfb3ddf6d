"""Blur of the twin's cameras: the line kernel of a point's image motion over the exposure
(used by the ``soot`` and ``ribbon`` looks), and a lens's veiling glare as a sum of Gaussians
(the ``quill`` and ``plate`` looks, each with its own point-spread function)."""

from __future__ import annotations

import numpy as np

__all__ = ["gaussian_glare", "glare_reach", "line_kernel"]


def line_kernel(du: float, dv: float) -> np.ndarray | None:
    """Normalised line kernel (n + 2, n + 2) float32 of an image motion (du, dv) px over the
    exposure, n the motion's length rounded up to odd: the segment sampled at 4 n + 1 points,
    each spread bilinearly over its four pixels. None for a motion under 0.3 px (no blur)."""
    length = float(np.hypot(du, dv))
    if length < 0.3:
        return None
    n = int(np.ceil(length)) | 1
    size = n + 2
    ker = np.zeros((size, size), np.float32)
    c = 0.5 * (size - 1)
    for f in np.linspace(-0.5, 0.5, 4 * n + 1):
        x, y = c + f * du, c + f * dv
        ix, iy = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - ix, y - iy
        for jx, wx in ((ix, 1 - fx), (ix + 1, fx)):
            for jy, wy in ((iy, 1 - fy), (iy + 1, fy)):
                if 0 <= jx < size and 0 <= jy < size:
                    ker[jy, jx] += wx * wy
    ker /= ker.sum()
    return ker


def gaussian_glare(light: np.ndarray, f_px: float, psf: tuple[tuple[float, float], ...],
                   max_step: int) -> np.ndarray:
    """A lens's veiling-glare halo (h, w, 3) float32 of the emitted ``light`` (h, w, 3) float32
    (linear, unclipped) for a camera of focal length ``f_px``: the sum over ``psf`` ((sigma rad,
    share of the light), ...) of each Gaussian's share of the light, spread isotropically; a wide
    Gaussian on a grid up to ``max_step`` px coarser (a third of its sigma: cheap, and smooth)."""
    import cv2

    h, w = light.shape[:2]
    out = np.zeros_like(light, dtype=np.float32)
    for sig_rad, share in psf:
        sig = sig_rad * f_px
        k = int(max(1, min(max_step, sig // 3)))
        if k > 1 and h >= 2 * k and w >= 2 * k:
            small = cv2.resize(light, (w // k, h // k), interpolation=cv2.INTER_AREA)
            small = cv2.GaussianBlur(small, (0, 0), sig / k)
            out += share * cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
        else:
            out += share * cv2.GaussianBlur(light, (0, 0), max(sig, 0.3))
    return out


def glare_reach(f_px: float, psf: tuple[tuple[float, float], ...]) -> int:
    """How far (px) a glare of point-spread function ``psf`` reaches: 3 sigma of its widest
    Gaussian, and 2 px."""
    return int(np.ceil(3.0 * max(s for s, _ in psf) * f_px)) + 2
