"""Motion blur of the twin's cameras: the line kernel of a point's image motion over the
exposure (used by the ``soot`` and ``ribbon`` looks)."""

from __future__ import annotations

import numpy as np

__all__ = ["line_kernel"]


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
