"""Ghosts of the sample reflected by the acrylic windows (mainly the top view), and their rejection.

The inner surface of a window acts as a (weak) plane mirror. A camera sees the mirror image
``Tunnel.mirror(p, face)`` of the sample at ``p`` where its line of sight to that virtual point
meets the face plane inside the window, coming from inside the section. The paper removes these
"extraneous points caused by glass reflections" with geometric constraints; here the ghost
positions are predicted from the rig and tunnel geometry and the current 3D estimate of the
sample (from the side views when available), and candidates at a ghost position, or outside the
working section's image footprint, are rejected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fbtrack.detect.filters import Blob
from fbtrack.detect.occlusion import VISIBLE, VisibilityMap
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.tunnel import Tunnel


@dataclass(frozen=True)
class Ghost:
    """A predicted reflection: the window ``face``, its virtual 3D point (3,) m and pixel (2,)
    (distorted px)."""

    face: str
    point: np.ndarray
    uv: np.ndarray


def ghost_positions(point: np.ndarray, tunnel: Tunnel, camera: Camera) -> list[Ghost]:
    """The reflections of a sample at ``point`` (3,) m that ``camera`` can see, one per window face.

    A ghost exists when the ray from the camera centre to the mirror image crosses the face plane
    inside one of its windows, the crossing lies beyond the camera (the reflection happens on the
    way in) and the projection falls inside the image.
    """
    p = np.asarray(point, float).reshape(3)
    if not np.all(np.isfinite(p)):
        return []
    c = camera.centre
    out = []
    for face in tunnel.window_faces:
        m = tunnel.mirror(p[None, :], face)[0]
        n, off = tunnel.face_plane(face)
        d = m - c
        rate = float(d @ n)
        if abs(rate) < 1e-12:
            continue
        t = (off - float(c @ n)) / rate
        # The mirror point lies beyond the face, so the sight line must cross the plane between.
        if not (0.0 < t < 1.0):
            continue
        q = c + t * d
        if not tunnel.in_window(q[None, :], face)[0]:
            continue
        # The crossing must be reached from inside the section (camera sees the inner surface).
        if not tunnel.contains((c + (t - 1e-4) * d)[None, :])[0]:
            continue
        uv = camera.project(m[None, :])[0]
        if not camera.in_image(uv[None, :])[0]:
            continue
        out.append(Ghost(face, m, uv))
    return out


def ghost_curve(uv: np.ndarray, tunnel: Tunnel, camera: Camera, step: float = 0.02
                ) -> list[Ghost]:
    """The reflections (one per window face and height) of a sample seen at pixel ``uv`` (2,)
    (distorted px) whose depth is unknown: of the points of its ray at heights ``step`` m apart
    over the whole working section (0 to ``tunnel.length``) that lie inside it.

    The ghost of such a sample lies somewhere on this curve; a few fixed heights miss it where
    the curve is steep (a sample high in the section near a window: about 7 px per cm of height
    at half resolution). Each point is :func:`ghost_positions` of the lifted point.
    """
    out: list[Ghost] = []
    for face, points, pixels in _curve_arrays(uv, tunnel, camera, step):
        out += [Ghost(face, mm, g) for mm, g in zip(points, pixels, strict=True)]
    return out


def ghost_curve_pixels(uv: np.ndarray, tunnel: Tunnel, camera: Camera, step: float = 0.02
                       ) -> np.ndarray:
    """The pixels (N, 2) of :func:`ghost_curve` (same order), without building its objects."""
    parts = [pixels for _, _, pixels in _curve_arrays(uv, tunnel, camera, step)]
    return np.concatenate(parts) if parts else np.zeros((0, 2))


def _curve_arrays(uv: np.ndarray, tunnel: Tunnel, camera: Camera, step: float
                  ) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Per window face with ghosts: (face, virtual points (n, 3) m, pixels (n, 2))."""
    zs = np.arange(0.5 * step, tunnel.length, step)
    d = camera.ray(np.asarray(uv, float).reshape(1, 2))[0]
    c = camera.centre
    if abs(d[2]) < 1e-9 or not np.all(np.isfinite(d)):
        return []
    pts = c[None, :] + ((zs - c[2]) / d[2])[:, None] * d[None, :]
    pts = pts[tunnel.contains(pts)]
    out: list[tuple[str, np.ndarray, np.ndarray]] = []
    for face in tunnel.window_faces:
        if not len(pts):
            break
        m = tunnel.mirror(pts, face)
        n, off = tunnel.face_plane(face)
        dm = m - c[None, :]
        rate = dm @ n
        ok = np.abs(rate) >= 1e-12
        t = np.where(ok, (off - float(c @ n)) / np.where(ok, rate, 1.0), np.nan)
        # As in ghost_positions: the sight line crosses the face between camera and mirror point,
        # inside a window, coming from inside the section, and the ghost is in the image.
        ok &= (t > 0.0) & (t < 1.0)
        q = c[None, :] + t[:, None] * dm
        ok &= tunnel.in_window(np.where(ok[:, None], q, 0.0), face)
        ok &= tunnel.contains(c[None, :] + (t[:, None] - 1e-4) * dm)
        if not ok.any():
            continue
        uvs = camera.project(m[ok])
        inside = camera.in_image(uvs)
        if inside.any():
            out.append((face, m[ok][inside], uvs[inside]))
    return out


def lift_to_height(camera: Camera, uv: np.ndarray, z: float) -> np.ndarray:
    """Tunnel point (3,) on the ray of pixel ``uv`` (2,) at height ``z`` m (top view: depth from a
    guessed height when no side-view estimate is available)."""
    d = camera.ray(np.asarray(uv, float).reshape(1, 2))[0]
    c = camera.centre
    if abs(d[2]) < 1e-9:
        return np.full(3, np.nan)
    return c + ((z - c[2]) / d[2]) * d


def reject_ghosts(blobs: list[Blob], ghosts: list[Ghost], predicted: np.ndarray | None,
                  radius: float, merge_distance: float, keep_within: float = 0.0
                  ) -> list[Blob]:
    """Blobs (list) that are not reflections.

    A blob is a ghost when it is within ``radius`` px of a predicted ghost and nearer to that
    ghost than to the predicted sample position. A ghost closer than ``merge_distance`` px to the
    predicted sample (the sample is near the wall; body and reflection touch) rejects nothing.
    A blob within ``keep_within`` px of the prediction is never a ghost: with the depth unknown
    the ghosts form a curve (:func:`ghost_curve`) that starts at the sample's own pixel where
    its ray meets a window, so a body a little off its prediction would be nearer to the
    curve's first live point than to the prediction.
    """
    if not ghosts or not blobs:
        return list(blobs)
    # All ghosts at once (a curve has ~200): per ghost and blob the same distances as one by one.
    live = np.array([g.uv for g in ghosts], float).reshape(-1, 2)
    known = predicted is not None and bool(np.all(np.isfinite(predicted)))
    if known:
        live = live[~(np.hypot(live[:, 0] - predicted[0], live[:, 1] - predicted[1])
                      < merge_distance)]
    if not len(live):
        return list(blobs)
    kept = []
    for b in blobs:
        c = b.centre
        dp = float(np.hypot(c[0] - predicted[0], c[1] - predicted[1])) if known else np.inf
        if dp < keep_within:
            kept.append(b)
            continue
        dg = np.hypot(c[0] - live[:, 0], c[1] - live[:, 1])
        if not np.any((dg < radius) & (dg < dp)):
            kept.append(b)
    return kept


def reject_mutual_ghosts(blobs: list[Blob], tunnel: Tunnel, camera: Camera, radius: float,
                         merge_distance: float, step: float = 0.02, size_ratio: float = 2.0
                         ) -> list[Blob]:
    """Blobs (list) that are not the reflection of another blob, their depths unknown.

    Blob ``j`` is a ghost of blob ``i`` when it lies within ``radius`` px of ``i``'s ghost curve
    (:func:`ghost_curve` of ``i``'s centre, without its part within ``merge_distance`` px of
    ``i``, where body and reflection touch) while ``i`` does not lie on ``j``'s curve. The
    relation is one-way: the mirror image lies beyond the window, outside the section, so the
    ghost's own curve runs on away from the body. Unlike :func:`reject_ghosts` it needs no
    prediction: a track whose prediction sits between a body and its ghost (the two blobs
    merged) is told apart. A plane mirror images the body at about its own size, so only blobs
    within a factor ``size_ratio`` of each other's pixel count pair up (an ember or a flame
    fragment whose curve runs through the body does not reject it).
    """
    if len(blobs) < 2:
        return list(blobs)
    centres = np.array([b.centre for b in blobs])
    n = np.array([max(b.n_pixels, 1) for b in blobs], float)
    ratio = n[:, None] / n[None, :]
    comparable = (ratio <= size_ratio) & (ratio >= 1.0 / size_ratio)
    np.fill_diagonal(comparable, False)
    near = np.zeros((len(blobs), len(blobs)), bool)      # near[i, j]: j on i's curve
    for i, c in enumerate(centres):
        if not comparable[i].any():
            continue              # only pairs of comparable size count: its curve is not needed
        guv = ghost_curve_pixels(c, tunnel, camera, step)
        if not len(guv):
            continue
        guv = guv[np.hypot(*(guv - c).T) >= merge_distance]
        if not len(guv):
            continue
        d = np.hypot(guv[None, :, 0] - centres[:, None, 0], guv[None, :, 1] - centres[:, None, 1])
        near[i] = d.min(axis=1) < radius
        near[i, i] = False
    near &= comparable
    ghost = (near & ~near.T).any(axis=0)
    return [b for b, g in zip(blobs, ghost, strict=True) if not g]


def inside_footprint(blobs: list[Blob], vis: VisibilityMap) -> list[Blob]:
    """Blobs whose centroid lies where the camera sees the working section (the footprint)."""
    if not blobs:
        return []
    codes = vis.code_at(np.array([[b.u, b.v] for b in blobs]))
    return [b for b, c in zip(blobs, codes, strict=True) if c == VISIBLE]
