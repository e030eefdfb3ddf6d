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


def lift_to_height(camera: Camera, uv: np.ndarray, z: float) -> np.ndarray:
    """Tunnel point (3,) on the ray of pixel ``uv`` (2,) at height ``z`` m (top view: depth from a
    guessed height when no side-view estimate is available)."""
    d = camera.ray(np.asarray(uv, float).reshape(1, 2))[0]
    c = camera.centre
    if abs(d[2]) < 1e-9:
        return np.full(3, np.nan)
    return c + ((z - c[2]) / d[2]) * d


def reject_ghosts(blobs: list[Blob], ghosts: list[Ghost], predicted: np.ndarray | None,
                  radius: float, merge_distance: float) -> list[Blob]:
    """Blobs (list) that are not reflections.

    A blob is a ghost when it is within ``radius`` px of a predicted ghost and nearer to that
    ghost than to the predicted sample position. A ghost closer than ``merge_distance`` px to the
    predicted sample (the sample is near the wall; body and reflection touch) rejects nothing.
    """
    if not ghosts:
        return list(blobs)
    live = []
    for g in ghosts:
        if predicted is not None and np.all(np.isfinite(predicted)) and float(
                np.hypot(*(g.uv - predicted))) < merge_distance:
            continue
        live.append(g.uv)
    if not live:
        return list(blobs)
    kept = []
    for b in blobs:
        c = b.centre
        is_ghost = False
        for g in live:
            dg = float(np.hypot(*(c - g)))
            dp = (float(np.hypot(*(c - predicted)))
                  if predicted is not None and np.all(np.isfinite(predicted)) else np.inf)
            if dg < radius and dg < dp:
                is_ghost = True
                break
        if not is_ghost:
            kept.append(b)
    return kept


def inside_footprint(blobs: list[Blob], vis: VisibilityMap) -> list[Blob]:
    """Blobs whose centroid lies where the camera sees the working section (the footprint)."""
    if not blobs:
        return []
    codes = vis.code_at(np.array([[b.u, b.v] for b in blobs]))
    return [b for b, c in zip(blobs, codes, strict=True) if c == VISIBLE]
