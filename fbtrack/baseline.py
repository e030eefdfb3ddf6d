"""The paper's reconstruction (Abdelaziz & Sullivan), kept for side-by-side comparison.

"Conversion from pixel coordinates to Cartesian space", faithfully:

* each view turns its undistorted pixel into its two tunnel coordinates on the view's central
  plane: the front camera gives (x, z) where its ray meets y = 0, the left camera (y, z) where its
  ray meets x = 0, the top camera (x, y) where its ray meets a fixed reference height
  ``z = top_reference_z``;
* front and left make the 3D point (the top is a reference only): x from the front, y from the
  left, z, common to both, averaged;
* single-view fallback when a side view is occluded: front + top (x averaged, y from the top, z
  from the front) or left + top (y averaged, x from the top, z from the left);
* frames seen by the top alone (or by one side view alone) are excluded: no 3D point;
* velocities by finite differences of consecutive frames (central differences inside, one-sided
  at the ends of a run of reconstructed frames).

Because a sample is never exactly on a view's central plane, each view's coordinates carry a
perspective error that grows with the distance from that plane: zero on the tunnel axis, tens of
mm near the walls, which is the paper's ±23 / 12 / 36 mm. :mod:`fbtrack.estimate` removes it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from fbtrack.analysis.segments import detection_valid, label_segments
from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera

#: Central plane of each view: (index of the tunnel axis held fixed, the two axes it gives).
VIEW_PLANES = {"front": (1, (0, 2)), "left": (0, (1, 2)), "top": (2, (0, 1))}
_AXES = "xyz"


def pixels_to_plane(camera: Camera, uv: np.ndarray, axis: int, value: float) -> np.ndarray:
    """Tunnel points (N, 3) where the rays of undistorted pixels ``uv`` (N, 2) meet the plane
    ``p[axis] = value`` (m). NaN where the ray is parallel to the plane or meets it behind the
    camera.

    Pinhole model: ray direction ``R_cam_tunnel.T @ K^-1 @ (u, v, 1)`` from the camera centre.
    """
    uv = np.atleast_2d(np.asarray(uv, float))
    d_cam = np.c_[uv, np.ones(len(uv))] @ np.linalg.inv(camera.K).T
    d = d_cam @ camera.R_cam_tunnel  # rows: R.T @ d_cam
    c = camera.centre
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (value - c[axis]) / d[:, axis]
    s = np.where(np.isfinite(s) & (s > 0), s, np.nan)
    return c[None, :] + s[:, None] * d


def view_coordinates(camera: Camera, uv: np.ndarray, view: str,
                     top_reference_z: float = 1.0) -> np.ndarray:
    """The two tunnel coordinates (N, 2) one view gives for undistorted pixels ``uv`` (N, 2):
    front (x, z) on y = 0, left (y, z) on x = 0, top (x, y) on z = ``top_reference_z``."""
    axis, given = VIEW_PLANES[view]
    value = top_reference_z if view == "top" else 0.0
    p = pixels_to_plane(camera, uv, axis, value)
    return p[:, list(given)]


def _undistorted(detections: pd.DataFrame, cameras: dict[str, Camera]) -> np.ndarray:
    """Undistorted pixels (N, 2) of every detection row; rows with only ``u_raw, v_raw`` are
    undistorted here through their camera's model."""
    n = len(detections)
    uv = np.full((n, 2), np.nan)
    if "u" in detections and "v" in detections:
        uv[:, 0] = pd.to_numeric(detections["u"], errors="coerce").to_numpy(float)
        uv[:, 1] = pd.to_numeric(detections["v"], errors="coerce").to_numpy(float)
    if "u_raw" in detections and "v_raw" in detections:
        raw = np.c_[pd.to_numeric(detections["u_raw"], errors="coerce").to_numpy(float),
                    pd.to_numeric(detections["v_raw"], errors="coerce").to_numpy(float)]
        need = ~np.all(np.isfinite(uv), axis=1) & np.all(np.isfinite(raw), axis=1)
        cams = detections["camera"].astype(str).to_numpy()
        for name in np.unique(cams[need]):
            if name in cameras:
                rows = need & (cams == name)
                uv[rows] = cameras[name].undistort_pixels(raw[rows])
    return uv


def finite_difference_velocity(times: np.ndarray, positions: np.ndarray,
                               max_step: float | None = None) -> np.ndarray:
    """Velocities (T, 3) in m/s of positions (T, 3) on times (T,) by finite differences.

    Central difference ``(p[i+1] - p[i-1]) / (t[i+1] - t[i-1])`` where both neighbours are
    reconstructed, one-sided where only one is, NaN where neither is. Neighbours farther than
    ``max_step`` (default 1.5 frame intervals) count as missing, so a gap is never bridged.
    """
    t = np.asarray(times, float)
    p = np.asarray(positions, float)
    T = len(t)
    v = np.full((T, 3), np.nan)
    if T < 2:
        return v
    if max_step is None:
        max_step = 1.5 * float(np.median(np.diff(t)))
    ok = np.all(np.isfinite(p), axis=1)
    prev_ok = np.r_[False, ok[:-1] & (np.diff(t) <= max_step)] & ok
    next_ok = np.r_[ok[1:] & (np.diff(t) <= max_step), False] & ok
    p_prev = np.r_[p[:1] * np.nan, p[:-1]]
    p_next = np.r_[p[1:], p[:1] * np.nan]
    t_prev = np.r_[np.nan, t[:-1]]
    t_next = np.r_[t[1:], np.nan]
    with np.errstate(invalid="ignore", divide="ignore"):
        central = (p_next - p_prev) / (t_next - t_prev)[:, None]
        forward = (p_next - p) / (t_next - t)[:, None]
        backward = (p - p_prev) / (t - t_prev)[:, None]
    both = prev_ok & next_ok
    v[both] = central[both]
    only_next = next_ok & ~prev_ok
    v[only_next] = forward[only_next]
    only_prev = prev_ok & ~next_ok
    v[only_prev] = backward[only_prev]
    return v


def reconstruct_baseline(detections: pd.DataFrame, cameras: dict[str, Camera],
                         top_reference_z: float = 1.0, average_top: bool = False,
                         max_gap: int = 0) -> pd.DataFrame:
    """The paper's 3D reconstruction of a detections table.

    Parameters
    ----------
    detections:
        One row per camera and frame: ``camera, time`` and ``u, v`` (undistorted px) and/or
        ``u_raw, v_raw`` (distorted px, undistorted here when ``u, v`` are missing), optionally
        ``occluded`` (an occluded row is no detection); NaN where nothing was detected. Rows of
        all cameras share one frame grid (the same ``time`` for the same scene frame).
    cameras:
        Calibrated cameras by name (``front``, ``left``, ``top``).
    top_reference_z:
        Height (m) of the plane on which the top view's pixels are turned into (x, y).
    average_top:
        The paper's text also suggests averaging all three views; with True, x (and y) from the
        top are averaged with the side views' even when both side views see the sample. Default
        False: front and left make the 3D point, the top is a reference.
    max_gap:
        Passed to :func:`fbtrack.analysis.segments.label_segments` for the ``segment`` column.

    Returns
    -------
    DataFrame, one row per scene frame with any detection, sorted by time: ``time`` (s),
    ``x, y, z`` (m, NaN when the frame cannot be reconstructed), ``vx, vy, vz, speed`` (m/s),
    ``views`` (the views used, e.g. ``"front+left"``, ``"front+top"``; for frames without a 3D
    point the views that saw the sample, e.g. ``"top"``), ``segment`` (both-side-view segment
    id, -1 outside), ``both_sides`` (bool), and each view's own coordinates ``x_front,
    z_front, y_left, z_left, x_top, y_top`` (m) for the 2D plots (Fig. 5).
    """
    need = {"camera", "time"}
    missing = need - set(detections.columns)
    if missing:
        raise InputError(f"detections table lacks columns {sorted(missing)}")
    has_pixels = {"u", "v"} <= set(detections.columns) or {"u_raw", "v_raw"} <= set(
        detections.columns)
    if not has_pixels:
        raise InputError("detections table needs columns u, v (or u_raw, v_raw)")
    det = detections.reset_index(drop=True)
    cams = det["camera"].astype(str).to_numpy()
    raw_t = pd.to_numeric(det["time"], errors="coerce").to_numpy(float)
    if not np.all(np.isfinite(raw_t)):
        raise InputError("detections table has rows with a missing or non-numeric time")
    # Rows of one scene frame share a time up to rounding (CSV round trips): group on a
    # microsecond key, but keep the recorded times (rounding them would bias velocities).
    keys, index = np.unique(np.round(raw_t, 6), return_inverse=True)
    T = len(keys)
    times = np.bincount(index, weights=raw_t, minlength=T) / np.bincount(index, minlength=T)
    valid = detection_valid(det)
    uv = _undistorted(det, cameras)
    valid &= np.all(np.isfinite(uv), axis=1)

    # Each view's two coordinates per frame, NaN where it has no detection.
    coords = {view: np.full((T, 2), np.nan) for view in VIEW_PLANES}
    for view in VIEW_PLANES:
        rows = valid & (cams == view)
        if not rows.any():
            continue
        if view not in cameras:
            raise InputError(f"detections of camera {view!r} but no such camera in the "
                             "calibration")
        coords[view][index[rows]] = view_coordinates(cameras[view], uv[rows], view,
                                                     top_reference_z)
    seen = {view: np.all(np.isfinite(c), axis=1) for view, c in coords.items()}
    xf, zf = coords["front"].T
    yl, zl = coords["left"].T
    xt, yt = coords["top"].T
    F, L, P = seen["front"], seen["left"], seen["top"]

    pos = np.full((T, 3), np.nan)
    views = np.empty(T, dtype=object)
    # Both side views: x from the front, y from the left, z averaged (top only as reference).
    both = F & L
    pos[both, 0] = xf[both]
    pos[both, 1] = yl[both]
    pos[both, 2] = 0.5 * (zf[both] + zl[both])
    views[both] = "front+left"
    if average_top:
        bt = both & P
        pos[bt, 0] = 0.5 * (xf[bt] + xt[bt])
        pos[bt, 1] = 0.5 * (yl[bt] + yt[bt])
        views[bt] = "front+left+top"
    # Single-side-view fallback with the top: the common coordinate averaged.
    ft = F & ~L & P
    pos[ft] = np.c_[0.5 * (xf[ft] + xt[ft]), yt[ft], zf[ft]]
    views[ft] = "front+top"
    lt = L & ~F & P
    pos[lt] = np.c_[xt[lt], 0.5 * (yl[lt] + yt[lt]), zl[lt]]
    views[lt] = "left+top"
    rest = ~(both | ft | lt)
    for i in np.flatnonzero(rest):
        views[i] = "+".join(v for v in ("front", "left", "top") if seen[v][i])

    vel = finite_difference_velocity(times, pos)
    out = pd.DataFrame({
        "time": times,
        "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
        "vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2],
        "speed": np.linalg.norm(vel, axis=1),
        "views": views.astype(str),
        "segment": label_segments(both, max_gap),
        "both_sides": both,
        "x_front": xf, "z_front": zf, "y_left": yl, "z_left": zl, "x_top": xt, "y_top": yt,
    })
    out.attrs["method"] = "baseline (Abdelaziz & Sullivan): central-plane pixel conversion"
    out.attrs["top_reference_z"] = float(top_reference_z)
    return out


def baseline_errors(baseline: pd.DataFrame, truth: pd.DataFrame,
                    tolerance: float | None = None) -> pd.DataFrame:
    """Position and velocity errors of a reconstruction against truth, per axis.

    ``truth`` has ``time, x, y, z`` (and optionally ``vx, vy, vz``); rows are matched on the
    nearest time within ``tolerance`` (default half the truth's frame interval). Returns one row
    per quantity (``x, y, z, vx, vy, vz`` where present) with ``n``, ``bias``, ``rms``,
    ``mean_abs`` and ``max_abs`` (m or m/s).
    """
    matched = match_truth(baseline, truth, tolerance)
    rows = []
    for q in ("x", "y", "z", "vx", "vy", "vz", "speed"):
        if q not in baseline or f"{q}_truth" not in matched:
            continue
        err = (matched[q] - matched[f"{q}_truth"]).to_numpy(float)
        err = err[np.isfinite(err)]
        if len(err) == 0:
            continue
        rows.append({"quantity": q, "n": len(err), "bias": float(err.mean()),
                     "rms": float(np.sqrt(np.mean(err**2))),
                     "mean_abs": float(np.mean(np.abs(err))),
                     "max_abs": float(np.max(np.abs(err)))})
    return pd.DataFrame(rows, columns=["quantity", "n", "bias", "rms", "mean_abs", "max_abs"])


def match_truth(table: pd.DataFrame, truth: pd.DataFrame,
                tolerance: float | None = None) -> pd.DataFrame:
    """``table`` with the truth's columns (suffixed ``_truth``) of the nearest truth time within
    ``tolerance`` s (default half the truth's median frame interval); unmatched rows get NaN."""
    tt = truth["time"].to_numpy(float)
    if tolerance is None:
        tolerance = 0.5 * float(np.median(np.diff(tt))) if len(tt) > 1 else 1e-6
    left = table.reset_index(drop=True).copy()
    left["_order"] = np.arange(len(left))
    right = truth.add_suffix("_truth").rename(columns={"time_truth": "time"})
    merged = pd.merge_asof(left.sort_values("time"), right.sort_values("time"), on="time",
                           direction="nearest", tolerance=tolerance)
    return merged.sort_values("_order").drop(columns="_order").reset_index(drop=True)


def exact_detections(times: np.ndarray, points: np.ndarray, cameras: dict[str, Camera],
                     visible: dict[str, np.ndarray] | None = None) -> pd.DataFrame:
    """A noise-free detections table of known 3D points: what a perfect detector reports.

    ``times`` (T,) s, ``points`` (T, 3) m in the tunnel frame; ``visible`` (camera -> (T,) bool)
    marks occluded frames (``occluded`` True and NaN pixels), default all visible. Columns
    ``camera, frame, time, u, v`` (undistorted px, the ideal pinhole projection), ``u_raw,
    v_raw`` (distorted px, :meth:`Camera.project`), ``occluded``. Used to measure the
    baseline's geometric error, which is then the method's alone.
    """
    t = np.asarray(times, float)
    p = np.atleast_2d(np.asarray(points, float))
    parts = []
    for name, cam in cameras.items():
        pc = p @ cam.R_cam_tunnel.T + cam.t_cam_tunnel
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (pc[:, :2] / pc[:, 2:3]) @ cam.K[:2, :2].T + cam.K[:2, 2]
        raw = cam.project(p)
        vis = np.ones(len(t), bool) if visible is None or name not in visible else np.asarray(
            visible[name], bool)
        uv[~vis] = np.nan
        raw[~vis] = np.nan
        parts.append(pd.DataFrame({
            "camera": name, "frame": np.arange(len(t)), "time": t,
            "u": uv[:, 0], "v": uv[:, 1], "u_raw": raw[:, 0], "v_raw": raw[:, 1],
            "occluded": ~vis,
        }))
    return pd.concat(parts, ignore_index=True)
