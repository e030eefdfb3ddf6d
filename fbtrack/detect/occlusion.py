"""Where a camera cannot see the working section, from the rig and the tunnel model.

A camera sees an interior point when its line of sight leaves the section through a window (or the
open top) and misses every occluder (window mounts between windows and at the corners are simply
"not window"; the steel beam is an occluder box): :meth:`fbtrack.geometry.tunnel.Tunnel.
visible_from`. For a camera outside the section, every interior point on one pixel's ray shares
the ray's entry point into the section, so visibility is a property of the pixel alone: the
:class:`VisibilityMap` stores, on a grid of pixels, whether the ray misses the section
(``OUTSIDE``), enters it but the section is hidden there (``HIDDEN``), or sees it (``VISIBLE``).

The tracker uses the map to mark frames as occluded instead of inventing a detection: the predicted
position lies in a hidden or outside cell, or the detected blob touches one (the sample is cut by a
mount or the image edge, so its centroid would be biased). With a 3D estimate of the sample,
:func:`occluded_points` answers exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fbtrack.geometry.camera import Camera
from fbtrack.geometry.tunnel import FACES, Tunnel

OUTSIDE, HIDDEN, VISIBLE = 0, 1, 2


def section_segments(tunnel: Tunnel, origin: np.ndarray,
                     directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameters ``(t_in, t_out)`` (N,) where rays ``origin + t * d`` (d (N, 3)) are inside the
    section (a convex frustum: four tilted faces, the screen z = 0 and the exit z = length).
    ``t_in >= t_out`` means the ray misses it."""
    o = np.asarray(origin, float)
    d = np.atleast_2d(directions).astype(float)
    t_in = np.zeros(len(d))
    t_out = np.full(len(d), np.inf)
    planes = [tunnel.face_plane(face) for face in FACES]
    planes += [(np.array([0.0, 0.0, -1.0]), 0.0), (np.array([0.0, 0.0, 1.0]), tunnel.length)]
    for n, off in planes:
        rate = d @ n
        gap = off - float(o @ n)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = gap / rate
        leaving = rate > 0
        entering = rate < 0
        t_out = np.where(leaving, np.minimum(t_out, t), t_out)
        t_in = np.where(entering, np.maximum(t_in, t), t_in)
        parallel_outside = (rate == 0) & (gap < 0)
        t_out = np.where(parallel_outside, -np.inf, t_out)
    return t_in, t_out


def ray_midpoints(camera: Camera, tunnel: Tunnel, uv: np.ndarray) -> np.ndarray:
    """Midpoint (N, 3) of each pixel's ray segment inside the section (NaN where it misses).

    A stand-in 3D position for a pixel when the depth is unknown (side views: the section's
    middle), good for the image scale (px per m) to a few per cent.
    """
    d = camera.ray(np.atleast_2d(uv))
    t_in, t_out = section_segments(tunnel, camera.centre, d)
    ok = t_out > t_in
    t = np.where(ok, 0.5 * (t_in + np.where(np.isfinite(t_out), t_out, t_in)), np.nan)
    return camera.centre[None, :] + t[:, None] * d


@dataclass(frozen=True)
class VisibilityMap:
    """Per-pixel visibility of the section for one camera, on a grid of ``step`` px.

    ``codes`` (rows, cols) uint8: cell (i, j) covers pixels ``u in [j*step, (j+1)*step)``,
    ``v in [i*step, (i+1)*step)`` and holds the code of its centre pixel.
    """

    camera: str
    step: int
    codes: np.ndarray
    image_size: tuple[int, int]

    def code_at(self, uv: np.ndarray) -> np.ndarray:
        """Codes (N,) at pixels (N, 2); OUTSIDE off the image or for NaN pixels."""
        uv = np.atleast_2d(np.asarray(uv, float))
        if len(uv) == 1:
            # One pixel (the tracker asks for one every frame): plain floats, no array passes.
            u, v = float(uv[0, 0]), float(uv[0, 1])
            code = OUTSIDE
            if math.isfinite(u) and math.isfinite(v):
                i = math.floor((v + 0.5) / self.step)
                j = math.floor((u + 0.5) / self.step)
                if 0 <= i < self.codes.shape[0] and 0 <= j < self.codes.shape[1]:
                    code = self.codes[i, j]
            return np.array([code], np.uint8)
        out = np.full(len(uv), OUTSIDE, np.uint8)
        ok = np.all(np.isfinite(uv), axis=1)
        j = np.floor((uv[ok, 0] + 0.5) / self.step).astype(int)
        i = np.floor((uv[ok, 1] + 0.5) / self.step).astype(int)
        rows, cols = self.codes.shape
        inside = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        vals = np.full(len(i), OUTSIDE, np.uint8)
        vals[inside] = self.codes[i[inside], j[inside]]
        out[ok] = vals
        return out

    def box_visible(self, box: tuple[float, float, float, float], pad: float = 0.0) -> bool:
        """Whether every cell under a box (xmin, ymin, xmax, ymax) px, grown by ``pad`` px, and
        the image beyond it, is VISIBLE (the blob is not cut by a mount, the beam or the edge)."""
        xmin, ymin, xmax, ymax = box
        w, h = self.image_size
        if xmin - pad < 0 or ymin - pad < 0 or xmax + pad > w - 1 or ymax + pad > h - 1:
            return False
        j0 = int(np.floor((xmin - pad + 0.5) / self.step))
        j1 = int(np.floor((xmax + pad + 0.5) / self.step))
        i0 = int(np.floor((ymin - pad + 0.5) / self.step))
        i1 = int(np.floor((ymax + pad + 0.5) / self.step))
        rows, cols = self.codes.shape
        i0, j0 = max(i0, 0), max(j0, 0)
        i1, j1 = min(i1, rows - 1), min(j1, cols - 1)
        if i1 < i0 or j1 < j0:
            return False
        return bool(np.all(self.codes[i0:i1 + 1, j0:j1 + 1] == VISIBLE))

    def resampled(self, factor: int, shape: tuple[int, int]) -> np.ndarray:
        """VISIBLE mask (rows, cols) = ``shape`` bool on the grid of ``factor`` px blocks (the
        global search's coarse grid): a block counts as visible when its centre is."""
        rows, cols = shape
        u = (np.arange(cols) + 0.5) * factor - 0.5
        v = (np.arange(rows) + 0.5) * factor - 0.5
        uu, vv = np.meshgrid(u, v)
        codes = self.code_at(np.column_stack([uu.ravel(), vv.ravel()]))
        return (codes == VISIBLE).reshape(rows, cols)


def _pixel_codes(camera: Camera, tunnel: Tunnel, uv: np.ndarray) -> np.ndarray:
    """Visibility codes (N,) uint8 of pixels (N, 2): each ray is cast into the tunnel (through
    the lens model) and the midpoint of its segment inside the section is tested with
    ``tunnel.visible_from``; a ray that misses the section is OUTSIDE."""
    d = camera.ray(uv)
    t_in, t_out = section_segments(tunnel, camera.centre, d)
    hits = (t_out > t_in) & (t_out > 0)
    codes = np.full(len(uv), OUTSIDE, np.uint8)
    if hits.any():
        t_far = np.where(np.isfinite(t_out[hits]), t_out[hits], t_in[hits] + 1.0)
        mid = camera.centre[None, :] + (0.5 * (t_in[hits] + t_far))[:, None] * d[hits]
        seen = tunnel.visible_from(mid, camera.centre)
        codes[np.nonzero(hits)[0]] = np.where(seen, VISIBLE, HIDDEN)
    return codes


def _grid_codes(camera: Camera, tunnel: Tunnel, step: int, rows: int, cols: int,
                i: np.ndarray | None = None, j: np.ndarray | None = None) -> np.ndarray:
    """Codes of the cells (i, j) of a ``step`` px grid (all (rows, cols) when i, j are None),
    each the code of its centre pixel."""
    w, h = camera.image_size
    if i is None or j is None:
        jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
        i, j = ii.ravel(), jj.ravel()
    u = np.minimum(j * step + 0.5 * (step - 1), w - 1)
    v = np.minimum(i * step + 0.5 * (step - 1), h - 1)
    return _pixel_codes(camera, tunnel, np.column_stack([u, v]).astype(float))


def visibility_map(camera: Camera, tunnel: Tunnel, step: int | None = None,
                   refine: int = 4) -> VisibilityMap:
    """Visibility of the section per pixel cell of ``step`` px (default: about 336 cells across),
    refined ``refine`` times finer where the visibility changes.

    Each cell's centre pixel is cast into the tunnel (:func:`_pixel_codes`). The cells next to
    a change of code (the edges of window mounts, the beam, the section's outline) are then
    split into ``refine`` x ``refine`` cells, each cast again: the map's ``step`` is
    ``step // refine``, so a mount's edge is known to a couple of pixels at full resolution
    (a body right beside a mount is not taken as cut by it) for the cost of the edges alone.
    """
    w, h = camera.image_size
    step = int(step or max(1, round(w / 336)))
    cols, rows = int(np.ceil(w / step)), int(np.ceil(h / step))
    coarse = _grid_codes(camera, tunnel, step, rows, cols).reshape(rows, cols)
    k = max(1, min(int(refine), step))
    while step % k:
        k -= 1
    if k == 1:
        return VisibilityMap(camera.name, step, coarse, (w, h))
    import cv2

    fine_step = step // k
    f_cols, f_rows = int(np.ceil(w / fine_step)), int(np.ceil(h / fine_step))
    codes = np.repeat(np.repeat(coarse, k, axis=0), k, axis=1)[:f_rows, :f_cols].copy()
    kernel = np.ones((3, 3), np.uint8)
    edge = cv2.dilate(coarse, kernel) != cv2.erode(coarse, kernel)
    ei, ej = np.nonzero(edge)
    if len(ei):
        di, dj = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        fi = (ei[:, None] * k + di.ravel()[None, :]).ravel()
        fj = (ej[:, None] * k + dj.ravel()[None, :]).ravel()
        ok = (fi < f_rows) & (fj < f_cols)
        fi, fj = fi[ok], fj[ok]
        codes[fi, fj] = _grid_codes(camera, tunnel, fine_step, f_rows, f_cols, fi, fj)
    return VisibilityMap(camera.name, fine_step, codes, (w, h))


def occluded_points(camera: Camera, tunnel: Tunnel, points: np.ndarray,
                    margin_px: float = 0.0) -> np.ndarray:
    """Whether tunnel-frame points (N, 3) are hidden from ``camera`` (N,) bool.

    Hidden = the line of sight is blocked (window mounts, beam: ``tunnel.visible_from``) or the
    projection falls outside the image (with ``margin_px``). NaN points count as hidden.
    """
    p = np.atleast_2d(np.asarray(points, float))
    out = np.ones(len(p), bool)
    ok = np.all(np.isfinite(p), axis=1)
    if ok.any():
        seen = tunnel.visible_from(p[ok], camera.centre)
        uv = camera.project(p[ok])
        out[ok] = ~(seen & camera.in_image(uv, margin_px))
    return out
