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


def _as_bytes(mask: np.ndarray) -> np.ndarray:
    """A mask (h, w) as uint8 for OpenCV: a contiguous bool mask is viewed in place (same item
    size), anything else converted."""
    if mask.dtype == bool and mask.flags.c_contiguous:
        return mask.view(np.uint8)
    return np.ascontiguousarray(mask, dtype=np.uint8)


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


def hysteresis(low: np.ndarray, high: np.ndarray, core: int = 5) -> np.ndarray:
    """Pixels (h, w) bool of ``low`` (h, w) bool in the 8-connected regions of ``low`` that hold
    a seed: a pixel of ``high`` (h, w) bool (the same difference at a higher threshold) with at
    least ``core`` of the 3 x 3 pixels around it (itself included) in ``high`` (1: any pixel of
    ``high``, the classic hysteresis; 5: a solid patch, a majority of its neighbourhood).

    Beyond the paper. The noise of a compressed video is heavy-tailed where the scene has a
    high-contrast texture (a perforated screen's dot grid: its quantisation error changes from
    frame to frame and across the group of pictures, a few per cent of the pixels beyond several
    robust sigmas, denser in patches near a moving body). Those pixels lie scattered, one to a
    few together, some above the higher threshold too, and a blob grouping that joins pixels a
    few px apart chains them to the body (F75's top view: the body's centroid pulled 10-40 px
    onto the grid). The body is a region of connected pixels around a solid core above the higher
    threshold; a speckle cluster has no such core.
    """
    m = low.view(np.uint8) if low.dtype == bool else low.astype(np.uint8, copy=False)
    n, labels = cv2.connectedComponents(m, connectivity=8)
    if n <= 1:
        return np.zeros(low.shape, bool)
    seed = high & low
    if core > 1:
        count = cv2.boxFilter(seed.view(np.uint8), -1, (3, 3), normalize=False,
                              borderType=cv2.BORDER_CONSTANT)
        seed &= count >= core
    kept = np.unique(labels[seed])
    kept = kept[kept != 0]
    if len(kept) <= 4:
        # Usually the body's one or two regions: a compare per region is ~20x cheaper than
        # gathering a keep-table through the whole label image.
        out = np.zeros(low.shape, bool)
        for label in kept.tolist():
            out |= labels == label
        return out
    keep = np.zeros(n, bool)
    keep[kept] = True
    return keep[labels]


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
    m = _as_bytes(mask)
    if not m.any():
        return []
    if grouped is None:
        grouped = cv2.dilate(m, np.ones((join, join), np.uint8)) if join > 1 else m
    n, labels = cv2.connectedComponents(_as_bytes(grouped), connectivity=8)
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


def symmetric_completion(hull: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The smallest centrally symmetric convex polygon containing a convex polygon.

    ``hull`` (K, 2) px is the seen part of a centrally symmetric body (a slab's silhouette is
    one). For a centre ``c`` the smallest symmetric set about ``c`` containing the hull is the
    hull of it and its point reflection ``2 c - hull``; the centre minimises that area. A
    symmetric hull (the body seen whole) gives its own centre; a side lost completes from its
    opposite one. The least-area centre is not always unique (the hull of an L of two sides,
    a triangle, has a triangle of them), so :func:`outline_centre` trusts a completion only
    where edges support its boundary. Returns the centre (2,) px and the polygon (M, 2) px.
    """
    h = np.asarray(hull, float).reshape(-1, 2)
    both = np.empty((2 * len(h), 2), np.float32)
    both[:len(h)] = h

    def area(c: np.ndarray) -> float:
        np.subtract(2.0 * c, h, out=both[len(h):], casting="unsafe")
        return float(cv2.contourArea(cv2.convexHull(both)))

    # Nelder-Mead in the plane from the hull's vertex mean, to 0.1 px: a few dozen hulls of
    # at most 2K points (a general-purpose minimiser's overhead would cost more than that).
    simplex = h.mean(axis=0) + np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])
    f = np.array([area(p) for p in simplex])
    for _ in range(200):
        order = np.argsort(f)
        simplex, f = simplex[order], f[order]
        if np.abs(simplex[1:] - simplex[0]).max() < 0.1:
            break
        mid = 0.5 * (simplex[0] + simplex[1])
        xr = 2.0 * mid - simplex[2]
        fr = area(xr)
        if fr < f[0]:
            xe = 3.0 * mid - 2.0 * simplex[2]
            fe = area(xe)
            simplex[2], f[2] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < f[1]:
            simplex[2], f[2] = xr, fr
        else:
            xc = 0.5 * (mid + (xr if fr < f[2] else simplex[2]))
            fc = area(xc)
            if fc < min(fr, f[2]):
                simplex[2], f[2] = xc, fc
            else:                                     # shrink towards the best
                simplex[1:] = 0.5 * (simplex[1:] + simplex[0])
                f[1:] = [area(p) for p in simplex[1:]]
    c = simplex[int(np.argmin(f))].copy()
    poly = cv2.convexHull(np.vstack([h, 2.0 * c - h]).astype(np.float32)).reshape(-1, 2)
    return c, poly.astype(float)


def outline_centre(inside: np.ndarray, step: np.ndarray, wall: float, start: np.ndarray,
                   min_area: float, max_area: float, edge_fraction: float = 0.125,
                   min_cover: float = 0.9, min_inside: float = 0.95) -> np.ndarray | None:
    """Centre (2,) crop px of an opaque body under its flame, from the body's outline, or None.

    Beyond the paper. A flame adds smooth light (blurred, no sharp edges) to whatever is behind
    it; the body is opaque and nearly black. So in ``step`` (h, w) (the frame's blue channel
    minus the wall's blue level, blue being the channel the flame brightens least) a pixel of
    the body is darker than the wall pixel beside it by the wall's level less the body's,
    whatever flame light both receive: the body's outline is a sharp step down into the body
    all round, even where the flame is far brighter than the wall, while the flame's own edges
    are soft and face the other way (they brighten towards the flame, which lies around and
    above the body). The outline is the pixels of the blob ``inside`` (h, w) uint8 (dilated by
    one pixel) whose gradient of ``step`` exceeds ``edge_fraction`` of the ``wall`` level (a
    near-black body's step seen sharp gives half the step per pixel; smeared by motion or by
    4:2:0 chroma a quarter; this is half of that) and points outwards from ``start`` (2,) (a
    first estimate inside the body: the blob's waist). The body (a slab) is centrally symmetric:
    its centre is that of the smallest symmetric polygon holding the outline's hull
    (:func:`symmetric_completion`), which also completes a side whose step is lost (smeared, or
    a face close to the wall's level). The result is trusted only when the outline is nearly
    closed: at least
    ``min_cover`` of that polygon's boundary lies within 2 px of an outline pixel or of its
    mirror image, the polygon's area is within ``[min_area, max_area]`` px^2 (the body's
    projected area), it contains ``start`` (the waist lies on the body: a polygon without it
    missed part of the body, such as a face lit to the wall's level, which shows no step) and
    at least ``min_inside`` of it lies in the blob (dilated by 2 px; the body is part of the
    blob). Else None (the waist is kept).
    """
    h, w = inside.shape
    d = np.asarray(step, np.float32)
    gx = cv2.Sobel(d, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(d, cv2.CV_32F, 0, 1, ksize=3)
    # Sobel's 3x3 kernel sums 8 x the gradient (grey levels per px).
    tau = 8.0 * edge_fraction * float(wall)
    region = cv2.dilate(inside, np.ones((3, 3), np.uint8)) > 0
    rows, cols = np.nonzero(region & (gx * gx + gy * gy > tau * tau))
    if len(rows) < 8:
        return None
    c0 = np.asarray(start, float)
    out = gx[rows, cols] * (cols - c0[0]) + gy[rows, cols] * (rows - c0[1]) > 0
    if out.sum() < 8:
        return None
    edge = np.column_stack([cols[out], rows[out]]).astype(np.float32)
    hull = cv2.convexHull(edge).reshape(-1, 2)
    if len(hull) < 3:
        return None
    c, poly = symmetric_completion(hull)
    area = float(cv2.contourArea(poly.astype(np.float32)))
    if not min_area <= area <= max_area:
        return None
    # The waist lies on the body; a polygon without it missed part of the body (a face lit to
    # the wall's level shows no step).
    if cv2.pointPolygonTest(poly.astype(np.float32), (float(c0[0]), float(c0[1])), False) < 0:
        return None
    # How much of the polygon's boundary the outline (seen or mirrored) supports.
    both = np.vstack([edge, 2.0 * c - edge])
    lo = np.floor(np.minimum(both.min(axis=0), poly.min(axis=0))) - 3.0
    hi = np.ceil(np.maximum(both.max(axis=0), poly.max(axis=0))) + 3.0
    size = (hi - lo + 1).astype(int)
    canvas = np.ones((size[1], size[0]), np.uint8)
    ij = np.rint(both - lo).astype(int)
    canvas[ij[:, 1], ij[:, 0]] = 0
    dist = cv2.distanceTransform(canvas, cv2.DIST_L2, 3)
    nxt = np.roll(poly, -1, axis=0)
    steps = np.maximum(np.ceil(np.hypot(*(nxt - poly).T)).astype(int), 1)
    samples = np.concatenate([p + np.outer(np.arange(k) / k, q - p)
                              for p, q, k in zip(poly, nxt, steps, strict=True)])
    sij = np.rint(samples - lo).astype(int)
    if float(np.mean(dist[sij[:, 1], sij[:, 0]] <= 2.0)) < min_cover:
        return None
    # Pixels outside the crop count as outside the blob (the polygon's area is the measure).
    body = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(body, np.rint(poly).astype(np.int32), 1)
    blob = cv2.dilate(inside, np.ones((5, 5), np.uint8))
    if float((body & blob).sum()) < min_inside * area:
        return None
    return c


def flame_free_centre(points: np.ndarray, origin: tuple[int, int], luma: np.ndarray,
                      background: np.ndarray,
                      blue: np.ndarray | Callable[[], np.ndarray] | None, up: np.ndarray,
                      max_half: float | None = None, min_body_pixels: float = 8.0,
                      luma_offset: float = 0.0, luma_scale: float = 1.0,
                      bright_level: float = 100.0, dark_margin: float = 15.0,
                      emission: float = 30.0, flame_fraction: float = 0.35,
                      max_body_pixels: float | None = None, outline: bool = True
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
    2. ``"outline"``: else, when at least ``flame_fraction`` of the blob emits (luma above the
       background by ``emission`` grey levels: a flame; a glowing or burnt-out body emits far
       less) and colour is given (and ``outline``), the centre of the body's outline: on a
       dimmer wall the flame's light over the body can make it as bright as the wall, so
       step 1 sees only its unlit part, but the body stays a sharp step darker than the flame-
       lit wall beside it (:func:`outline_centre`, started from the waist, trusted only when
       the outline is nearly closed).
    3. ``"waist"``: else, with a flame, the waist of :func:`body_centre` along ``up`` (biased
       by several px where the flame's base spreads upstream of a thin body).
    4. ``"mean"``: else (no flame) the blob's centroid: a symmetric body needs no correction,
       and the waist of a tilted one is noisier than its mean.

    Parameters
    ----------
    points: (N, 2) the blob's pixels (u, v), full-image px.
    origin: (u0, v0) full-image px of the crops' top-left pixel.
    luma: (h, w) uint8 frame luma of the crop; ``background``: (h, w) the background luma at the
        frame's gain (same levels); ``blue``: (h, w) uint8 full-range blue channel of the crop
        (or a function returning it, called only when step 1 or 2 needs it), or None (no
        colour: steps 1 and 2 are skipped).
    up: (2,) image direction of the flow (tunnel +z) at the blob, any length.
    max_half: px, the body's largest half-extent along ``up`` (:func:`body_centre`).
    min_body_pixels: px^2, the smallest convex hull of the opaque pixels that is the body.
    max_body_pixels: px^2, the body's largest projected area (step 2; None: a disc of radius
        ``max_half``).
    outline: whether step 2 is tried.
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
    inside = np.zeros((h, w), np.uint8)
    inside[pv, pu] = 1
    colour: list = []                 # (blue (h, w) float32, blue / luma of the wall), once

    def wall_blue() -> tuple[np.ndarray, float] | None:
        """The crop's blue channel and the wall's blue-to-luma ratio (from the crop's pixels
        outside the blob: tinted walls and the video's luma range), or None."""
        if not colour:
            colour.append(None)
            ring = cv2.dilate(inside, np.ones((5, 5), np.uint8)) == 0
            ring &= bg > luma_offset + luma_scale * 0.25 * bright_level
            if ring.sum() >= 20:
                b = np.asarray(blue() if callable(blue) else blue, np.float32)
                if b.shape == (h, w):
                    colour[0] = (b, float(np.median(b[ring] / np.maximum(bg[ring], 1.0))))
        return colour[0]

    if blue is not None and float(np.median(grey_bg)) >= bright_level:
        got = wall_blue()
        if got is not None:
            b, ratio = got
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
    if emitting.mean() < flame_fraction:
        return pts.mean(axis=0), "mean"
    waist = body_centre(pts, up, max_half=max_half)
    got = wall_blue() if blue is not None and outline else None
    if got is not None:
        b, ratio = got
        if max_body_pixels is not None:
            top = float(max_body_pixels)
        else:
            top = np.pi * max_half**2 if max_half is not None else float(len(pts))
        o = np.asarray(origin, float)
        c = outline_centre(inside, b - ratio * bg, float(np.median(ratio * bg[pv, pu])),
                           waist - o, max(min_body_pixels, 8.0), top)
        if c is not None:
            return c + o, "outline"
    return waist, "waist"


def upstream_edge_offset(dims: tuple[float, float, float], standoff: float = 0.0,
                         quantile: float = 0.01, shrink: tuple[float, float] = (0.6, 1.0),
                         n: int = 512, seed: int = 0, rounded: float = 0.5
                         ) -> tuple[float, float, float, float]:
    """How far (m) the centre of a tumbling slab lies downstream of its silhouette's upstream
    edge, from the sample's size alone (no picture of any flame).

    Physics guarantees that a brand's flame and smoke are carried downstream: the upstream
    edge of what a side view sees is the body's own edge (or at most ``standoff`` m below it,
    the flame sheet's stand-off on the windward face). The body's half-extent along the flow is
    unknown while a flame hides its top, but it is fixed by its size and its orientation: this
    averages over ``n`` uniformly random orientations of a box ``dims`` (L, W, D) m scaled by a
    uniform factor in ``shrink`` (a burning sample loses mass: its dims go as (m / m0)^(1/3),
    0.6 at 20 % of the mass), seen orthographically from the side, with the upstream edge taken
    as the ``quantile`` of the silhouette's area along the flow (as :func:`edge_centre` takes
    it from a blob's pixels) and a stand-off uniform in [0, ``standoff``]. The body's shape
    is not known from its size: a fraction ``rounded`` of the draws is the ellipsoid inscribed
    in the box instead (a chunk or a quill with edges worn round; its lowest point lies nearer
    its centre than a box's corner: ~1 cm less for a 10 x 5 x 3 cm sample), so the mean lies
    between the two and the sd covers both.

    Returns ``(mean, sd, low, high)`` m: the mean and 1-sigma of the offset, and its 1st and 99th
    percentiles (the range any body of this size can show). Deterministic (``seed``).
    """
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    # The tunnel-z row (body -> tunnel) and the x row of each rotation: the view along y.
    rz = np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1)
    rx = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], 1)
    corners = 0.5 * np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)])
    # The inscribed ellipsoid's surface (a Fibonacci lattice of directions): its silhouette's
    # hull is the ellipse a side view shows.
    k = np.arange(160) + 0.5
    phi, cos_t = np.pi * (1 + 5**0.5) * k, 1 - 2 * k / 160
    sin_t = np.sqrt(1 - cos_t**2)
    ellipsoid = 0.5 * np.column_stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t])
    scale = rng.uniform(shrink[0], shrink[1], n)
    # Which draws are rounded: every draw's rotation and scale are the same either way.
    round_draw = (np.arange(n) % 2 == 1) if rounded == 0.5 else (
        np.random.default_rng(seed + 1).random(n) < rounded)
    out = np.empty(n)
    levels = np.linspace(-0.5, 0.5, 257)
    for i in range(n):
        pts = (ellipsoid if round_draw[i] else corners) * np.asarray(dims, float) * scale[i]
        poly = np.column_stack([pts @ rx[i], pts @ rz[i]]).astype(np.float32)
        hull = cv2.convexHull(poly).reshape(-1, 2).astype(float)
        zs = levels * (hull[:, 1].max() - hull[:, 1].min()) * 0.999 + 0.5 * (
            hull[:, 1].max() + hull[:, 1].min())
        # Width of the convex silhouette at each height.
        nxt = np.roll(hull, -1, axis=0)
        width = np.zeros(len(zs))
        lo = np.full(len(zs), np.inf)
        hi = np.full(len(zs), -np.inf)
        for p0, p1 in zip(hull, nxt, strict=True):
            if p0[1] == p1[1]:
                continue
            tt = (zs - p0[1]) / (p1[1] - p0[1])
            ok = (tt >= 0) & (tt <= 1)
            xs = p0[0] + tt * (p1[0] - p0[0])
            lo = np.where(ok, np.minimum(lo, xs), lo)
            hi = np.where(ok, np.maximum(hi, xs), hi)
        width = np.where(hi > lo, hi - lo, 0.0)
        cum = np.cumsum(width)
        if cum[-1] <= 0:
            out[i] = 0.0
            continue
        z_q = float(np.interp(quantile * cum[-1], cum, zs))
        out[i] = -z_q
    out += rng.uniform(0.0, max(standoff, 0.0), n)
    return (float(out.mean()), float(out.std()), float(np.percentile(out, 1)),
            float(np.percentile(out, 99)))


def edge_centre(points: np.ndarray, up: np.ndarray, offset_px: float,
                quantile: float = 0.01) -> tuple[np.ndarray, float]:
    """Centre (2,) px of a body from its blob's upstream edge, and that edge (px along ``up``).

    Along the flow (``up``, (2,) the image direction of tunnel +z, any length) the centre lies
    ``offset_px`` downstream of the ``quantile`` of the blob's pixels (N, 2) (the body's upstream
    edge: the flame and smoke lie downstream, :func:`upstream_edge_offset`). Across the flow,
    the mean of the pixels within twice that offset of the edge (the body's part; a plume that
    sways above is left out).
    """
    pts = np.asarray(points, float)
    a = np.asarray(up, float)
    a = a / max(float(np.hypot(*a)), 1e-12)
    b = np.array([-a[1], a[0]])
    s = pts @ a
    t = pts @ b
    s_lo = float(np.quantile(s, quantile))
    s_c = s_lo + float(offset_px)
    part = s <= s_lo + 2.0 * max(float(offset_px), 1.0)
    t_c = float(t[part].mean()) if part.any() else float(t.mean())
    return s_c * a + t_c * b, s_lo


def pull_room(centre: np.ndarray, points: np.ndarray, up: np.ndarray, low: float,
              quantile: float = 0.01) -> float:
    """How far (px) downstream a body centre ``centre`` (2,) px lies of the lowest centre any
    body of the sample's size could have in its blob ``points`` (N, 2) px: the blob's upstream
    edge (its ``quantile`` along ``up``, (2,) px per m of tunnel +z) plus ``low`` m (the
    tracker: half the sample's thinnest side, shrunk as it burns). A flame or smoke can have
    pulled a cue downstream by at most about this much (0 where the centre is already that
    low)."""
    k = float(np.hypot(*up))
    a = np.asarray(up, float) / max(k, 1e-12)
    s_lo = float(np.quantile(np.asarray(points, float) @ a, quantile))
    return max(float(np.asarray(centre, float) @ a) - s_lo - float(low) * k, 0.0)


def waist_is_peak(points: np.ndarray, up: np.ndarray, max_half: float,
                  smooth: int = 3) -> bool:
    """Whether the blob's width profile along ``up`` peaks within ``0.9 max_half`` px of its
    upstream end (a body whose flame narrows downstream: the waist of :func:`body_centre` is
    the body's middle) rather than further downstream (a flame body wider than the body: the
    window's widest slice is merely its last one and says nothing of the body)."""
    pts = np.asarray(points, float)
    a = np.asarray(up, float)
    a = a / max(float(np.hypot(*a)), 1e-12)
    s = pts @ a
    idx = np.floor(s - np.floor(s.min())).astype(int)
    counts = np.bincount(idx).astype(float)
    if smooth > 1 and len(counts) >= smooth:
        counts = np.convolve(counts, np.ones(smooth) / smooth, mode="same")
    span = counts[:max(int(np.ceil(1.5 * max_half)) + 1, 1)]
    return int(np.argmax(span)) <= 0.9 * max_half


def checked_body_centre(centre: np.ndarray, method: str, points: np.ndarray, up: np.ndarray,
                        max_half: float, edge: tuple[float, float, float, float],
                        sample_size: float, keep_cue: bool = False, tol: float = 1.0
                        ) -> tuple[np.ndarray, float, float]:
    """A body cue's centre (2,) px checked against what physics guarantees, with its spread.

    Issue 12: the flame and smoke go downstream (``up``, (2,) px per m of tunnel +z at the
    body), so the blob's (``points`` (N, 2) px) upstream edge is the body's own (a flame's
    stand-off at most below it), and the body's centre lies downstream of that edge by an
    amount its size and orientation fix: ``edge`` = (mean, sd, low, high) m from
    :func:`upstream_edge_offset` (low, high: the 1st and 99th percentiles over all
    orientations). The cue ``centre`` found by ``method`` (:func:`flame_free_centre`:
    ``"opaque"``, ``"outline"``, ``"waist"`` or ``"mean"``) is kept where it lies no farther
    downstream than that range reaches (``tol`` px of slack) and, for the waist, where the
    blob's width peaks within the body (:func:`waist_is_peak`); else the picture cannot tell
    body from flame, and the centre is the edge's mean offset (:func:`edge_centre`) with that
    offset's sd as its spread along the flow. ``keep_cue``: keep the cue whatever (the
    detector before issue 12), with the same spreads.

    Returns the centre (2,) px and its 1-sigma along and across the flow, px (without the
    detector's floor: blur and noise, added by the tracker): a cue's a fraction of the sample
    size (``sample_size`` m; the opaque pixels and the outline 5 %, the waist 10 %, across the
    flow half of that), the edge's ``sd`` and across 5 % of the sample size.
    """
    k = float(np.hypot(*up))                      # px per m along the flow
    a = np.asarray(up, float) / max(k, 1e-12)
    mean, sd, _, high = edge
    size_px = sample_size * k
    cue_sd = {"opaque": 0.05, "outline": 0.05, "waist": 0.1}.get(method, 0.0)
    edge_c, s_lo = edge_centre(points, up, mean * k)
    s_cue = float(np.asarray(centre, float) @ a)
    # Only a cue too far downstream can be the flame's doing (the flame and smoke never pull it
    # upstream); one nearer the edge than the sample's smallest half-extent is a body that
    # has shrunk more than assumed (a burnt-out slab), not a flame.
    fits = s_cue <= s_lo + high * k + tol
    if fits and method == "waist":
        fits = waist_is_peak(points, up, max_half)
    if keep_cue or fits:
        return np.asarray(centre, float), cue_sd * size_px, 0.5 * cue_sd * size_px
    return edge_c, sd * k, 0.05 * size_px
