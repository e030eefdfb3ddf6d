"""Telling the burning body from its plume (flame, smoke, sparks) by what physics guarantees.

Issue 12. Everything a burning brand gives off -- flame gases, soot and smoke, sparks -- is
carried downstream by the air (+z: up in the side views, towards the top camera in the top
view); nothing of it lies upstream of the body. Smoke only scatters the LEDs' light (grey,
unsaturated); a flame is white-yellow; glowing char is red-orange and saturated. Sparks are tiny
and move downstream faster than the body. So:

- In a side view, of two bright things on one line along the flow, the upstream one is the body
  and the other its plume (:func:`plume_members`): a search that meets both starts its track on
  the upstream one.
- In the top view (looking down the flow, the plume rises towards the camera over the body) a
  blob larger than the body can show is the body under a diffuse plume: the body is its compact
  warm core (:func:`warm_core_centre`), and where no such core shows, the blob's centre is
  reported with the spread of the excess as its uncertainty.

Coordinates are image pixels (u, v) as recorded; flow directions (2,) are the image direction
of the tunnel's +z at a point (any length).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["lit_smoke", "plume_members", "warm_core_centre", "warm_pixels"]


def plume_members(uv: np.ndarray, flows: list[np.ndarray | None], half_width: float,
                  reach: float, angle: float) -> np.ndarray:
    """Which of N candidate positions lie in another candidate's plume.

    Candidate ``j`` is in candidate ``i``'s plume when it lies downstream of ``i`` (along ``i``'s
    flow direction ``flows[i]`` (2,), None: unknown, as for a camera looking along the flow) by
    at most ``reach`` px, and across the flow within ``half_width`` px (the plume leaves the
    body anywhere along its width) plus ``tan(angle)`` times the distance downstream (the
    plume spreads and sways).

    ``uv`` (N, 2) px. Returns (N,) bool: True for the candidates that are another's plume. Of
    a chain (body, flame, smoke) only the most upstream one is left.
    """
    uv = np.asarray(uv, float)
    n = len(uv)
    out = np.zeros(n, bool)
    tan = float(np.tan(angle))
    for i in range(n):
        f = flows[i]
        if f is None:
            continue
        a = np.asarray(f, float)
        a = a / max(float(np.hypot(*a)), 1e-12)
        d = uv - uv[i]
        s = d @ a                                   # downstream distance, px
        t = np.abs(d @ np.array([-a[1], a[0]]))     # across the flow, px
        inside = (s > 0.0) & (s <= reach) & (t <= half_width + tan * s)
        inside[i] = False
        out |= inside
    return out


def warm_pixels(mask: np.ndarray, bgr: np.ndarray, wall_mask: np.ndarray,
                margin: float = 12.0) -> np.ndarray | None:
    """The warm pixels (h, w) uint8 (0/1) among the set pixels of ``mask`` (h, w) bool of a
    crop ``bgr`` (h, w, 3) uint8, or None where the crop shows too little (fewer than 8 pixels
    in ``mask`` or 20 of wall).

    ``wall_mask`` (h, w) bool: the crop's pixels that are wall (none of the brand's light).
    Warm light is what the LEDs and the smoke cannot give: red-orange or yellow (R - B above
    the wall's median R - B by ``margin`` grey levels: 4:2:0 chroma noise and a tinted wall
    stay below) or clipped (a flame's core at the sensor's top). Smoke scatters the LEDs'
    light and stays grey, so a plume adds no warm pixel. Specks (noise, sparks: a few px) are
    removed by a 3 x 3 opening.
    """
    if int(mask.sum()) < 8 or int(wall_mask.sum()) < 20:
        return None
    chroma = bgr[:, :, 2].astype(np.int16) - bgr[:, :, 0].astype(np.int16)
    wall = float(np.median(chroma[wall_mask]))
    warm = mask & ((chroma > wall + margin) | (bgr.max(axis=2) >= 250))
    return cv2.morphologyEx(warm.view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))


def warm_core_centre(warm: np.ndarray, origin: tuple[int, int], min_pixels: float,
                     max_pixels: float) -> tuple[np.ndarray, tuple[float, float, float, float]
                                                 ] | None:
    """The warm core in a warm-pixel mask (h, w) uint8 of a crop whose top-left pixel is at
    ``origin`` (:func:`warm_pixels`): its centre (2,) and box (xmin, ymin, xmax, ymax),
    full-image px, or None where there is none.

    The core is the largest 8-connected group of warm pixels; it is taken when its area lies
    within ``[min_pixels, max_pixels]`` px^2 (the body's smallest face to its largest view
    with its flame): glowing char, or the flame sitting over the body. Its centroid is the
    centre.
    """
    n, _, stats, cents = cv2.connectedComponentsWithStats(warm, connectivity=8)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    area = float(stats[k, cv2.CC_STAT_AREA])
    if not min_pixels <= area <= max_pixels:
        return None
    x, y, w, h = (int(v) for v in stats[k, :4])
    u0, v0 = origin
    return (np.asarray(cents[k], float) + np.asarray(origin, float),
            (float(u0 + x), float(v0 + y), float(u0 + x + w - 1), float(v0 + y + h - 1)))


def lit_smoke(mask: np.ndarray, bgr: np.ndarray, luma: np.ndarray, background: np.ndarray,
              warm: np.ndarray, wall_mask: np.ndarray, margin: float = 12.0,
              brighter: float = 10.0) -> int:
    """How many pixels of a blob (``mask`` (h, w) bool of a crop ``bgr`` (h, w, 3) uint8) are
    lit smoke: not warm (``warm`` (h, w), :func:`warm_pixels`, dilated by one pixel: chroma
    bleeds across 4:2:0 blocks), grey (R - B within ``margin`` of the wall's, ``wall_mask``)
    and brighter than the background (``luma``, ``background`` (h, w) of the crop, the same
    levels) by ``brighter`` grey levels. A body is opaque: it emits warm light (flaming,
    glowing) or is dark char (burnt out), never a grey glow over the wall; smoke scatters
    the LEDs' light and is exactly that."""
    chroma = bgr[:, :, 2].astype(np.int16) - bgr[:, :, 0].astype(np.int16)
    wall = float(np.median(chroma[wall_mask])) if wall_mask.any() else 0.0
    grey = np.abs(chroma - wall) <= margin
    lit = luma.astype(np.float32) - np.asarray(background, np.float32) > brighter
    near_warm = cv2.dilate(warm, np.ones((3, 3), np.uint8)).astype(bool)
    return int((mask & grey & lit & ~near_warm).sum())
