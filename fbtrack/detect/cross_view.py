"""The cross-view steps of detection: what the three cameras' tables say together.

Rows of the per-camera tables are matched by *scene frame* (:func:`scene_key`: the synchronised
time, s since insertion, times the frame rate, rounded), so that cameras with other frame
offsets meet on one clock. :func:`points_by_key` triangulates the sample's 3D position (m,
tunnel frame) from two or more views (the top view's reflection filter and the side views'
re-acquisition use it); :func:`occlusion_pass` marks where a camera without a detection cannot
see the sample, from the other views' position or the 3D track through the gap
(:func:`gap_track`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from fbtrack.detect.occlusion import occluded_points
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.geometry.views import triangulate

__all__ = ["gap_track", "near_section", "occlusion_pass", "points_by_key", "scene_key"]


def scene_key(time: np.ndarray, fps: float) -> np.ndarray:
    """Scene frame (int64, shape of ``time``) of synchronised times ``time`` (s since insertion)
    at ``fps`` frames per second: the key that matches rows of different cameras."""
    return np.round(np.asarray(time, float) * fps).astype(np.int64)


def points_by_key(tables: dict[str, pd.DataFrame], cams: dict[str, Camera], use: list[str],
                  fps: float, max_gap: int = 5) -> dict[int, np.ndarray]:
    """3D points by scene frame from the cameras ``use`` (two or more), gaps of up to
    ``max_gap`` frames filled by linear interpolation."""
    keys = sorted(set().union(*[set(scene_key(tables[c]["time"], fps)) for c in use]))
    if not keys:
        return {}
    idx = {k: i for i, k in enumerate(keys)}
    uvs = []
    for c in use:
        q = np.full((len(keys), 2), np.nan)
        t = tables[c]
        kk = scene_key(t["time"], fps)
        q[[idx[k] for k in kk]] = t[["u", "v"]].to_numpy(float)
        uvs.append(q)
    X = triangulate([cams[c] for c in use], uvs)
    arr = np.asarray(keys)
    ok = np.all(np.isfinite(X), axis=1)
    out: dict[int, np.ndarray] = {int(k): X[i] for i, k in enumerate(arr) if ok[i]}
    if ok.sum() >= 2:
        good = np.nonzero(ok)[0]
        for a, b in zip(good[:-1], good[1:], strict=True):
            if 1 < arr[b] - arr[a] <= max_gap + 1:
                for k in range(arr[a] + 1, arr[b]):
                    w = (k - arr[a]) / (arr[b] - arr[a])
                    out[int(k)] = (1 - w) * X[a] + w * X[b]
    return out


def gap_track(keys: np.ndarray, X: np.ndarray, fps: float, max_extrapolate: float = 1.0
              ) -> np.ndarray:
    """3D positions (len(keys), 3) m at every scene frame ``keys`` (sorted ints) from the rows of
    ``X`` (len(keys), 3) that are finite: gaps between known frames are filled by cubic Hermite
    interpolation with the end velocities (finite differences over up to 3 frames), so a
    sample that flies out of a view and back follows a plausible arc rather than a chord; after
    the last (before the first) known frame the position is extrapolated at constant velocity
    for up to ``max_extrapolate`` s, then held. NaN where nothing is known at all."""
    out = X.copy()
    ok = np.all(np.isfinite(X), axis=1)
    idx = np.nonzero(ok)[0]
    if len(idx) == 0:
        return out
    k = keys.astype(float)

    def vel(i: int, side: int) -> np.ndarray:
        # Velocity (m per frame) at known row i from the known rows on one side (up to 3 frames).
        nb = [j for j in idx if 0 < side * (j - i) and abs(k[j] - k[i]) <= 3]
        if not nb:
            nb = [j for j in idx if 0 < -side * (j - i) and abs(k[j] - k[i]) <= 3]
        if not nb:
            return np.zeros(3)
        j = nb[-1] if side > 0 else nb[0]
        return (X[j] - X[i]) / (k[j] - k[i])

    for a, b in zip(idx[:-1], idx[1:], strict=True):
        if b - a <= 1:
            continue
        T = k[b] - k[a]
        va, vb = vel(a, -1) * T, vel(b, 1) * T
        for m in range(a + 1, b):
            s = (k[m] - k[a]) / T
            h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
            h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
            out[m] = h00 * X[a] + h10 * va + h01 * X[b] + h11 * vb
    limit = max_extrapolate * fps
    for end, side in ((idx[-1], 1), (idx[0], -1)):
        v = vel(end, -side)
        rng = range(end + 1, len(keys)) if side > 0 else range(end - 1, -1, -1)
        for m in rng:
            dt = float(np.clip(k[m] - k[end], -limit, limit))
            out[m] = X[end] + v * dt
    return out


def occlusion_pass(tables: dict[str, pd.DataFrame], cams: dict[str, Camera], tunnel: Tunnel,
                   fps: float) -> None:
    """Where a camera has no detection, set ``occluded`` from the geometry: the sample's 3D
    position (triangulated from the other views where two see it; else the 3D track through
    the gap, :func:`gap_track`, moved onto the ray of any one view that sees it) is hidden
    from, or outside the image of, that camera. Frames with a detection stay unoccluded."""
    names = list(tables)
    if len(names) < 3:
        return
    keys = np.asarray(sorted(set().union(*[set(scene_key(tables[c]["time"], fps))
                                           for c in names])))
    if not len(keys):
        return
    pos = {int(kk): i for i, kk in enumerate(keys)}
    uvs = {}
    for c in names:
        q = np.full((len(keys), 2), np.nan)
        t = tables[c]
        q[[pos[int(kk)] for kk in scene_key(t["time"], fps)]] = t[["u", "v"]].to_numpy(float)
        uvs[c] = q
    X_all = triangulate([cams[c] for c in names], [uvs[c] for c in names])
    track = gap_track(keys, X_all, fps)
    for c, t in tables.items():
        others = [o for o in names if o != c]
        X = triangulate([cams[o] for o in others], [uvs[o] for o in others])
        est = np.where(np.all(np.isfinite(X), axis=1)[:, None], X, track)
        # Where only one other view sees it, keep the track's height along that view's ray
        # (top) or the track's depth along it (side views): the image position is measured.
        for o in others:
            single = ~np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(uvs[o]), axis=1) \
                & np.all(np.isfinite(track), axis=1)
            for i in np.nonzero(single)[0]:
                d = cams[o].ray(uvs[o][i][None, :])[0]
                co = cams[o].centre
                # The point on the ray nearest to the track's estimate.
                est[i] = co + max(float((track[i] - co) @ d), 0.0) * d
        miss = ~np.isfinite(t["u"].to_numpy(float))
        rows = np.array([pos[int(kk)] for kk in scene_key(t["time"], fps)], int)
        sel = np.nonzero(miss & np.all(np.isfinite(est[rows]), axis=1))[0]
        if not len(sel):
            continue
        hidden = occluded_points(cams[c], tunnel, est[rows[sel]])
        col = t["occluded"].to_numpy(bool).copy()
        # Two other views measure the point: their answer stands. Else the estimate is a
        # guess through a gap, and the tracker's own flag (its prediction went where the
        # camera cannot see) is kept as well.
        measured = np.all(np.isfinite(X[rows[sel]]), axis=1)
        # A measured point just outside the section (within 5 cm: a flame-biased centre by the
        # wall, triangulated) says little about this camera's view: the tracker's flag stands
        # there. Farther out (the sample has left the section) it is hidden.
        pts = est[rows[sel]]
        inside = tunnel.contains(pts)
        near = ~inside & near_section(tunnel, pts, 0.05)
        guess = np.where(measured, hidden, hidden | col[sel])
        if abs(float(cams[c].R_cam_tunnel[2, 2])) > 0.7:
            # A camera looking along the flow (the top view) sees the whole section: a guessed
            # position outside it is a poor extrapolation, not a reason to be hidden.
            guess = np.where(~measured & ~inside, col[sel], guess)
        col[sel] = np.where(near, col[sel], guess)
        t["occluded"] = col


def near_section(tunnel: Tunnel, points: np.ndarray, margin: float) -> np.ndarray:
    """Whether points (N, 3) m lie within ``margin`` m of the section (moved that far towards
    its axis and into its length, they are inside)."""
    p = np.array(points, float)
    r = np.hypot(p[:, 0], p[:, 1])
    scale = np.clip(1.0 - margin / np.maximum(r, 1e-9), 0.0, 1.0)
    p[:, 0] *= scale
    p[:, 1] *= scale
    p[:, 2] = np.clip(p[:, 2], np.minimum(margin, p[:, 2] + margin),
                      np.maximum(tunnel.length - margin, p[:, 2] - margin))
    return tunnel.contains(p)
