"""Body shapes the twin draws that are more than a box: a curled bark strip as flat facets
(used by :mod:`fbtrack.synth.appearance` and :mod:`fbtrack.synth.flames_soot`). Body frame:
x along the strip's length, y across it, z through its thickness; m."""

from __future__ import annotations

import numpy as np

__all__ = ["bark_facets"]


def bark_facets(dims: np.ndarray, k: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A curled bark strip in its bounding box ``dims`` (L, W, D) (3,) m as ``k`` thin flat
    facets: a strip of length L along body x, its width curled across body y into a circular
    arc of chord W and sagitta D minus the thickness (the thickness is 0.3 D, at least 2 mm).

    Returns facet centres (k, 3) and rotations (k, 3, 3) facet -> body, with the arc's centroid
    (the strip's centre of mass) at the origin, and the facets' dims (3,) m.
    """
    L, W, D = (float(x) for x in dims)
    thick = min(max(0.3 * D, 0.002), 0.9 * D)
    sag = max(D - thick, 1e-4)
    radius = (0.25 * W * W + sag * sag) / (2.0 * sag)
    alpha = float(np.arcsin(min(0.5 * W / radius, 1.0)))
    phi = (np.arange(k) + 0.5) / k * 2 * alpha - alpha
    zbar = radius * np.sin(alpha) / alpha                 # the arc's centroid from its centre
    centres = np.stack([np.zeros(k), radius * np.sin(phi), radius * np.cos(phi) - zbar], 1)
    tang = np.stack([np.zeros(k), np.cos(phi), -np.sin(phi)], 1)
    norm = np.stack([np.zeros(k), np.sin(phi), np.cos(phi)], 1)
    ex = np.tile([1.0, 0.0, 0.0], (k, 1))
    rots = np.stack([ex, tang, norm], axis=2)             # columns: facet axes in the body
    seg = 2 * alpha * radius / k * 1.08                   # slight overlap: no gaps
    return centres, rots, np.array([L, seg, thick])
