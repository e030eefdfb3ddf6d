"""The paper's filtering steps on the pixels of interest, plus blob-level scoring.

Paper (Abdelaziz & Sullivan, "Bark tracking procedure"): candidate pixels are kept within a radius
of the previous centroid (about twice the sample size), all candidates are kept if none are near,
distant points are removed iteratively while re-centring, and the bounding box of what is left is
stored; the region of interest (ROI) follows the sample. Beyond the paper, candidates are grouped
into blobs (connected components after a small closing) so that small independent bright blobs
(embers) and isolated flicker can be rejected as a whole, and each blob is scored against the
sample's expected size and the predicted position.

Coordinates are pixels ``(u, v)`` = (column, row) of the image as recorded (distorted), origin at
the centre of the top-left pixel. Point arrays are (N, 2) float64.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from fbtrack.geometry.camera import Camera


def sample_size_pixels(camera: Camera, point: np.ndarray, size: float) -> float:
    """Image size (px) of a length ``size`` (m) at tunnel-frame ``point`` (3,)."""
    return float(size) * camera.pixels_per_metre(np.asarray(point, float))


def nonzero_pixels(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, cols)`` (N,) int of the set pixels of a mask (h, w), in row-major order: the
    same as ``np.nonzero(mask)``, by OpenCV's ``findNonZero`` (several times faster on the
    tracker's sparse masks)."""
    # A bool mask is read as uint8 in place (same item size; no copy).
    m = mask.view(np.uint8) if mask.dtype == bool else mask.astype(np.uint8, copy=False)
    pts = cv2.findNonZero(m)
    if pts is None:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    pts = pts.reshape(-1, 2)
    return pts[:, 1].astype(np.intp), pts[:, 0].astype(np.intp)


def mask_points(mask: np.ndarray, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Pixel coordinates (N, 2) ``(u, v)`` of the set pixels of a mask (h, w) whose top-left pixel
    is at ``origin`` = (u0, v0) of the full image."""
    rows, cols = nonzero_pixels(mask)
    return np.column_stack([cols + origin[0], rows + origin[1]]).astype(float)


def disk_mask(roi: tuple[int, int, int, int], centre: np.ndarray, radius: float) -> np.ndarray:
    """Pixels (h, w) bool of ``roi`` = (x0, y0, x1, y1) within ``radius`` px of ``centre`` (2,):
    ``(x - cu)^2 + (y - cv)^2 <= radius^2`` in float64, exactly as the broadcast comparison
    rounds it, but built row by row from each row's interval of columns. The broadcast form
    allocates an (h, w) float64 temporary per call (up to 3 MB: more time in page faults than
    in arithmetic)."""
    x0, y0, x1, y1 = roi
    dx2 = (np.arange(x0, x1, dtype=float) - centre[0]) ** 2
    dy2 = (np.arange(y0, y1, dtype=float) - centre[1]) ** 2
    r2 = float(radius) * float(radius)
    if len(dx2) == 0 or len(dy2) == 0:
        return np.zeros((len(dy2), len(dx2)), bool)
    # dx2 falls to its minimum at column jc and rises after it, so each row's set is one
    # interval: counted on each side of jc from the sorted half-profiles.
    jc = int(np.argmin(dx2))
    right = _leading_within(dx2[jc:], dy2, r2)
    left = _leading_within(dx2[jc::-1], dy2, r2)
    cols = np.arange(len(dx2))
    return (cols >= (jc + 1 - left)[:, None]) & (cols < (jc + right)[:, None])


def _leading_within(side: np.ndarray, dy2: np.ndarray, r2: float) -> np.ndarray:
    """Per row i (R,) int: how many leading entries of the non-decreasing ``side`` (n,) satisfy
    ``side + dy2[i] <= r2`` with the sum rounded in float64 (monotone in ``side``, so the count
    from ``searchsorted`` on ``r2 - dy2`` is off by at most one where rounding differs)."""
    n = np.searchsorted(side, r2 - dy2, side="right")
    ext = np.append(side, np.inf)
    while True:
        grow = (n < len(side)) & (ext[n] + dy2 <= r2)
        shrink = (n > 0) & ~(ext[np.maximum(n - 1, 0)] + dy2 <= r2)
        if not (grow.any() or shrink.any()):
            return n
        n = n + grow - shrink


def proximity_filter(points: np.ndarray, centre: np.ndarray,
                     radius: float) -> tuple[np.ndarray, bool]:
    """The paper's proximity step: points (N, 2) within ``radius`` px of ``centre`` (2,).

    Returns ``(kept, near)``; if no point is near, all points are kept and ``near`` is False.
    """
    if len(points) == 0:
        return points, False
    d2 = np.sum((points - np.asarray(centre, float)[None, :]) ** 2, axis=1)
    near = d2 <= radius * radius
    if not near.any():
        return points, False
    return points[near], True


def iterative_centroid(points: np.ndarray, start: np.ndarray | None, radius: float,
                       min_radius: float, k_sigma: float = 2.5, max_iter: int = 20,
                       tol: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """The paper's refinement: remove distant points and re-centre until the centroid settles.

    Each pass keeps the points within ``r = clip(k_sigma * rms_distance, min_radius, radius)`` of
    the current centre and moves the centre to their mean; it stops when the centre moves less
    than ``tol`` px.

    Parameters
    ----------
    points: (N, 2) candidate pixels, N >= 1.
    start: (2,) first centre (the prediction), or None for the mean of the points.
    radius: largest distance (px) a kept point may have.
    min_radius: the gate never shrinks below this (px; about half the sample size).

    Returns
    -------
    centre (2,) and the boolean mask (N,) of the kept points.
    """
    pts = np.asarray(points, float)
    keep = np.ones(len(pts), bool)
    centre = pts.mean(axis=0) if start is None else np.asarray(start, float)
    r = float(radius)
    for _ in range(max_iter):
        d = np.sqrt(np.sum((pts - centre) ** 2, axis=1))
        new_keep = d <= r
        if not new_keep.any():
            break
        keep = new_keep
        new_centre = pts[keep].mean(axis=0)
        rms = float(np.sqrt(np.mean(np.sum((pts[keep] - new_centre) ** 2, axis=1))))
        r = float(np.clip(k_sigma * rms, min_radius, radius))
        moved = float(np.hypot(*(new_centre - centre)))
        centre = new_centre
        if moved < tol:
            break
    d = np.sqrt(np.sum((pts - centre) ** 2, axis=1))
    final = d <= r
    if final.any():
        keep = final
    return centre, keep


def bounding_box(points: np.ndarray) -> tuple[float, float, float, float]:
    """``(xmin, ymin, xmax, ymax)`` px of points (N, 2), pixel centres (inclusive)."""
    lo = points.min(axis=0)
    hi = points.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def dynamic_roi(centre: np.ndarray, half_size: float, image_size: tuple[int, int],
                align: int = 4) -> tuple[int, int, int, int] | None:
    """The region of interest ``(x0, y0, x1, y1)`` (x1, y1 exclusive) of half size ``half_size`` px
    around ``centre`` (2,), clipped to the image (width, height) and aligned to ``align`` px (for
    4:2:0 chroma). None when it lies wholly outside the image."""
    w, h = image_size
    cu, cv = float(centre[0]), float(centre[1])
    if not (np.isfinite(cu) and np.isfinite(cv)):
        return None
    x0 = int(np.floor((cu - half_size) / align)) * align
    y0 = int(np.floor((cv - half_size) / align)) * align
    x1 = int(np.ceil((cu + half_size + 1) / align)) * align
    y1 = int(np.ceil((cv + half_size + 1) / align)) * align
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, (w // align) * align), min(y1, (h // align) * align)
    if x1 - x0 < align or y1 - y0 < align:
        return None
    return x0, y0, x1, y1


@dataclass
class Blob:
    """A connected group of candidate pixels.

    ``u, v``: centroid (px); ``box``: (xmin, ymin, xmax, ymax) px; ``n_pixels``: candidate pixels
    in it; ``level``: mean grey level of the current frame over those pixels (0..255 luma);
    ``points``: its pixels (N, 2).
    """

    u: float
    v: float
    box: tuple[float, float, float, float]
    n_pixels: int
    level: float
    points: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        return np.array([self.u, self.v])


def find_blobs(mask: np.ndarray, origin: tuple[int, int] = (0, 0), join: int = 1,
               min_pixels: int = 1, image: np.ndarray | None = None,
               grouped: np.ndarray | None = None) -> list[Blob]:
    """Group the set pixels of ``mask`` (h, w) into blobs.

    Pixels closer than about ``join`` px are grouped (connected components of the mask dilated by
    a ``join`` x ``join`` square, or of ``grouped`` (h, w) if given); pixel counts and centroids
    use the undilated pixels. Blobs with fewer than ``min_pixels`` pixels are dropped. ``image``
    (h, w) gives each blob's mean level.
    """
    m = mask.astype(np.uint8)
    if not m.any():
        return []
    if grouped is None:
        grouped = cv2.dilate(m, np.ones((join, join), np.uint8)) if join > 1 else m
    n, labels = cv2.connectedComponents(grouped.astype(np.uint8), connectivity=8)
    rows, cols = nonzero_pixels(m)
    lab = labels[rows, cols]
    blobs = []
    order = np.argsort(lab, kind="stable")
    lab_sorted = lab[order]
    bounds = np.searchsorted(lab_sorted, np.arange(1, n + 1))
    counts = np.diff(bounds)
    # Only the groups big enough are built (noise makes many tiny ones).
    for i in (np.nonzero(counts >= min_pixels)[0] + 1).tolist():
        idx = order[bounds[i - 1]:bounds[i]]
        pts = np.column_stack([cols[idx] + origin[0], rows[idx] + origin[1]]).astype(float)
        c = pts.mean(axis=0)
        level = float(image[rows[idx], cols[idx]].mean()) if image is not None else 0.0
        blobs.append(Blob(float(c[0]), float(c[1]), bounding_box(pts), len(idx), level, pts))
    return blobs


def blob_score(blob: Blob, predicted: np.ndarray | None, radius: float,
               expected_pixels: float) -> float:
    """Score (higher is better, 0..1) of a blob as the sample.

    Product of a size term (1 at ``expected_pixels``, falling off in log-ratio, so embers and
    large flicker patches both score low) and, with a prediction, a distance term
    ``exp(-(d / radius)^2)``.
    """
    ratio = max(blob.n_pixels, 1) / max(expected_pixels, 1.0)
    size_term = float(np.exp(-0.5 * (np.log(ratio) / np.log(4.0)) ** 2))
    if predicted is None or not np.all(np.isfinite(predicted)):
        return size_term
    d = float(np.hypot(blob.u - predicted[0], blob.v - predicted[1]))
    return size_term * float(np.exp(-((d / max(radius, 1.0)) ** 2)))


def reject_embers(blobs: list[Blob], main: Blob, ember_fraction: float) -> list[Blob]:
    """Keep the main blob and the blobs not smaller than ``ember_fraction`` of it (px count).

    Small blobs beside the sample are shed embers or flicker; they are rejected as a whole
    instead of dragging the centroid.
    """
    return [b for b in blobs if b is main or b.n_pixels >= ember_fraction * main.n_pixels]


def body_centre(points: np.ndarray, up: np.ndarray, max_half: float | None = None,
                waist_fraction: float = 0.9, smooth: int = 3) -> np.ndarray:
    """Centre (2,) px of the burning body in a blob of points (N, 2) that includes its flame.

    Beyond the paper, whose box centre includes the flame. The flame rises with the flow
    (``up``, (2,) the image direction of the tunnel's +z at the sample, any length) from the
    body, and is no wider than the body with the flame's base around it: the blob is the body and
    that base (together about centrally symmetric about the body's centre) plus a plume on the
    downstream side only. So the body's centre along ``up`` is at the blob's waist:
    the rows (1 px slices across ``up``) whose pixel count is at least ``waist_fraction`` of the
    widest, smoothed over ``smooth`` rows, averaged with weights above that level. Across
    ``up``, the centre is the mean of the points of the part that is symmetric about the waist
    (from the blob's upstream end to as far beyond the waist), which leaves out a plume that
    sways. Without a flame (a glowing or burnt-out body) the waist is the middle of the body too.
    ``max_half`` (px): the largest half-extent the body can have along ``up`` (half its diagonal);
    the waist is looked for only that far from the upstream end.
    """
    pts = np.asarray(points, float)
    if len(pts) < 8:
        return pts.mean(axis=0)
    a = np.asarray(up, float)
    a = a / max(float(np.hypot(*a)), 1e-12)
    b = np.array([-a[1], a[0]])
    s = pts @ a
    t = pts @ b
    lo = float(np.floor(s.min()))
    idx = np.floor(s - lo).astype(int)
    raw = np.bincount(idx).astype(float)
    at = np.bincount(idx, weights=s) / np.maximum(raw, 1.0)       # mean s of each slice
    counts = raw
    if smooth > 1 and len(counts) >= smooth:
        counts = np.convolve(counts, np.ones(smooth) / smooth, mode="same")
    if max_half is not None:
        counts = counts[:max(int(np.ceil(max_half)) + 1, 1)]
        raw, at = raw[:len(counts)], at[:len(counts)]
    level = waist_fraction * counts.max()
    wts = np.where(raw > 0, np.clip(counts - level, 0.0, None), 0.0)
    if wts.sum() <= 0:
        return pts.mean(axis=0)
    s_c = float(np.sum(wts * at) / wts.sum())
    # The symmetric part: from the upstream end (lowest s) to the mirror of that end.
    s_min = float(s.min())
    part = s <= 2.0 * s_c - s_min
    t_c = float(t[part].mean()) if part.any() else float(t.mean())
    return s_c * a + t_c * b


def flame_free_centre(points: np.ndarray, origin: tuple[int, int], luma: np.ndarray,
                      background: np.ndarray,
                      blue: np.ndarray | Callable[[], np.ndarray] | None, up: np.ndarray,
                      max_half: float | None = None, min_body_pixels: float = 8.0,
                      luma_offset: float = 0.0, luma_scale: float = 1.0,
                      bright_level: float = 100.0, dark_margin: float = 15.0,
                      emission: float = 30.0, flame_fraction: float = 0.35
                      ) -> tuple[np.ndarray, str]:
    """Centre (2,) px of the body in a blob that may include its flame, and how it was found.

    Beyond the paper. A flame is light added to the scene (it is translucent), strongest in red
    and weakest in blue; the body is opaque and dark (char). So:

    1. ``"opaque"``: where the background behind the blob is bright (median grey level at least
       ``bright_level``), the body is where the blob *hides* it: the blue channel is darker than
       the background (whose blue level is the background's luma times the ratio measured on the
       crop's pixels outside the blob, which absorbs tinted walls and the video's luma range)
       by ``dark_margin`` grey levels. The flame over a bright wall only brightens it, so its
       pixels never qualify. The body is convex: the centre is the centroid of the convex hull
       of those pixels (specks removed), used when the hull covers at least
       ``min_body_pixels`` px (about half the smallest face: a body partly behind its flame's
       core still shows its outline).
    2. ``"waist"``: else, when at least ``flame_fraction`` of the blob emits (luma above the
       background by ``emission`` grey levels: a flame; a glowing or burnt-out body emits far
       less), the waist of :func:`body_centre` along ``up``. On a dark wall the flame's core
       hides the body's outline, so step 1 cannot be used there.
    3. ``"mean"``: else (no flame) the blob's centroid: a symmetric body needs no correction,
       and the waist of a tilted one is noisier than its mean.

    Parameters
    ----------
    points: (N, 2) the blob's pixels (u, v), full-image px.
    origin: (u0, v0) full-image px of the crops' top-left pixel.
    luma: (h, w) uint8 frame luma of the crop; ``background``: (h, w) the background luma at the
        frame's gain (same levels); ``blue``: (h, w) uint8 full-range blue channel of the crop
        (or a function returning it, called only when step 1 needs it), or None (no colour:
        step 1 is skipped).
    up: (2,) image direction of the flow (tunnel +z) at the blob, any length.
    max_half: px, the body's largest half-extent along ``up`` (:func:`body_centre`).
    min_body_pixels: px^2, the smallest convex hull of the opaque pixels that is the body.
    luma_offset, luma_scale: the frames' luma = ``luma_offset + luma_scale * grey`` (0 and 1 for
        full range; 16 and 219 / 255 for limited range): grey-level settings are converted.
    """
    pts = np.asarray(points, float)
    if len(pts) < 8:
        return pts.mean(axis=0), "mean"
    h, w = luma.shape
    pu = pts[:, 0].astype(int) - origin[0]
    pv = pts[:, 1].astype(int) - origin[1]
    ok = (pu >= 0) & (pv >= 0) & (pu < w) & (pv < h)
    if ok.sum() < 8:
        return pts.mean(axis=0), "mean"
    pts, pu, pv = pts[ok], pu[ok], pv[ok]
    bg = np.asarray(background, np.float32)
    grey_bg = (bg[pv, pu] - luma_offset) / luma_scale
    if blue is not None and float(np.median(grey_bg)) >= bright_level:
        inside = np.zeros((h, w), np.uint8)
        inside[pv, pu] = 1
        ring = cv2.dilate(inside, np.ones((5, 5), np.uint8)) == 0
        ring &= bg > luma_offset + luma_scale * 0.25 * bright_level
        if ring.sum() >= 20:
            b = np.asarray(blue() if callable(blue) else blue, np.float32)
            if b.shape == (h, w):
                ratio = float(np.median(b[ring] / np.maximum(bg[ring], 1.0)))
                dark = np.zeros((h, w), np.uint8)
                sel = b[pv, pu] < ratio * bg[pv, pu] - dark_margin
                dark[pv[sel], pu[sel]] = 1
                # Specks (noise, a dark pixel of the wall's texture) would stretch the hull.
                dark = cv2.morphologyEx(dark, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
                rows, cols = np.nonzero(dark)
                if len(rows) >= 8:
                    hull = cv2.convexHull(np.column_stack([cols, rows]).astype(np.int32))
                    mom = cv2.moments(hull)
                    if mom["m00"] >= max(min_body_pixels, 8.0):
                        return np.array([mom["m10"] / mom["m00"] + origin[0],
                                         mom["m01"] / mom["m00"] + origin[1]]), "opaque"
    lum = luma[pv, pu].astype(np.float32)
    emitting = lum - bg[pv, pu] > emission * luma_scale
    if emitting.mean() >= flame_fraction:
        return body_centre(pts, up, max_half=max_half), "waist"
    return pts.mean(axis=0), "mean"
