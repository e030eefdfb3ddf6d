"""Detections tables from any tracker, made into the table the estimator reads.

fbtrack's own ``detect`` writes ``camera, frame, time, u_raw, v_raw`` (distorted pixels, time in
seconds since insertion) and one row per camera and frame. Another lab's tracker may write
undistorted ``u, v`` only, times in milliseconds or only frame numbers, and several candidates
per camera and frame (a multi-object tracker). :func:`normalise_detections` makes such a table
into fbtrack's form on purpose, or stops with an error that names the file and the rows:

* pixels: ``u_raw, v_raw`` if present, else ``u, v`` (undistorted, the same K) distorted with
  the camera's calibrated model;
* time: ``time`` in the declared ``time_unit`` (``"s"``, ``"ms"``, ``"us"``), or ``"frames"``
  (``time`` = ``frame`` / the camera's fps from the calibration); with no ``time`` column the
  frames and the fps are used. A step between frames that looks like another unit than the one
  declared (>= 1 s: milliseconds' 33 read as s; < 0.1 ms) is an error naming the unit it looks like;
* candidates: several rows with a detection for one camera and frame are an error naming them
  (``duplicates="error"``, the default), or one is kept on purpose: ``"quality"`` (the highest
  ``quality``), ``"nearest"`` (the candidate nearest, in pixels, to the camera's track through
  its unambiguous frames, interpolated in time: a gate as a multi-object tracker's association
  would use). Either way the notes say how many frames were resolved and how.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.errors import InputError
from fbtrack.geometry.camera import distort_normalised
from fbtrack.io.calibration import Calibration

__all__ = ["normalise_detections", "TIME_UNITS", "DUPLICATE_RULES"]

#: Seconds per unit of a table's ``time`` column.
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
#: How several candidates of one camera and frame are treated.
DUPLICATE_RULES = ("error", "quality", "nearest")


def _distort(uv: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Distorted pixels (N, 2) of undistorted pixels (N, 2) (ideal pinhole with the same K)."""
    Kinv = np.linalg.inv(K)
    xn = np.c_[uv, np.ones(len(uv))] @ Kinv.T
    xd = distort_normalised(xn[:, :2], dist)
    return xd @ K[:2, :2].T + K[:2, 2]


def _line(index: int) -> int:
    """The CSV line (1-based, header line 1) of a 0-based row of the table as read."""
    return int(index) + 2


def normalise_detections(table: pd.DataFrame, calibration: Calibration,
                         source: str | Path = "detections table", time_unit: str = "s",
                         duplicates: str = "error") -> tuple[pd.DataFrame, list[str]]:
    """The table in fbtrack's form (``camera, frame, time`` s, ``u_raw, v_raw`` distorted px,
    the other columns kept), one detection per camera and frame, and notes on what was done.

    Raises InputError naming ``source`` on a missing column, an unknown unit or rule, times
    that look like another unit than declared, and (``duplicates="error"``) several candidates
    for one camera and frame.
    """
    src = str(source)
    if time_unit not in (*TIME_UNITS, "frames"):
        raise InputError(f"unknown time unit {time_unit!r}; choose one of "
                         f"{[*TIME_UNITS, 'frames']}", src)
    if duplicates not in DUPLICATE_RULES:
        raise InputError(f"unknown rule for several candidates {duplicates!r}; choose one of "
                         f"{list(DUPLICATE_RULES)}", src)
    if not isinstance(table, pd.DataFrame):
        raise InputError("detections must be a pandas DataFrame", src)
    if len(table) == 0:
        raise InputError("the detections table is empty", src)
    if "camera" not in table.columns:
        raise InputError("the detections table lacks the column 'camera'", src)
    df = table.reset_index(drop=True).copy()
    df["camera"] = df["camera"].astype(str)
    notes: list[str] = []
    unknown = sorted(set(df["camera"]) - set(calibration.names))
    if unknown:
        raise InputError(f"the detections name cameras {unknown} that the calibration lacks "
                         f"(it has {list(calibration.names)})", src)

    # Time on the synchronised clock, in seconds.
    if "time" not in df.columns or time_unit == "frames":
        if "frame" not in df.columns:
            raise InputError("the detections table needs a 'time' column or a 'frame' column "
                             "(with the cameras' fps in the calibration)", src)
        fps = df["camera"].map({n: float(c.fps) for n, c in calibration.cameras.items()})
        df["time"] = df["frame"].to_numpy(float) / fps.to_numpy(float)
        notes.append("time taken as frame / fps of each camera's calibration")
    else:
        df["time"] = df["time"].to_numpy(float) * TIME_UNITS[time_unit]
        if time_unit != "s":
            notes.append(f"time converted from {time_unit} to s")
    t = df["time"].to_numpy(float)
    if not np.all(np.isfinite(t)):
        bad = np.flatnonzero(~np.isfinite(t))[:5]
        raise InputError(f"rows without a finite time (CSV lines {[_line(i) for i in bad]})",
                         src)
    steps = []
    for _, sub in df.groupby("camera"):
        u = np.unique(sub["time"].to_numpy(float))
        if len(u) > 1:
            steps.append(np.median(np.diff(u)))
    if steps:
        step = float(np.median(steps))
        if step >= 1.0:
            guess = "ms" if step < 1e3 else "us"
            raise InputError(f"the median step between a camera's frames is {step:g} s: "
                             f"the times look like {guess}, not {time_unit} (declare the unit: "
                             f"fbtrack fit --time-unit {guess}, or [estimate] time_unit)", src)
        if step < 1e-4:
            raise InputError(f"the median step between a camera's frames is {step:g} s "
                             "(over 10 000 frames per second): declare the time unit "
                             "(--time-unit)", src)

    # Pixels: distorted, as recorded.
    if {"u_raw", "v_raw"} <= set(df.columns):
        pass
    elif {"u", "v"} <= set(df.columns):
        raw = np.full((len(df), 2), np.nan)
        uv = df[["u", "v"]].to_numpy(float)
        for name, cam in calibration.cameras.items():
            sel = (df["camera"] == name).to_numpy() & np.all(np.isfinite(uv), axis=1)
            if sel.any():
                raw[sel] = _distort(uv[sel], np.asarray(cam.K, float), np.asarray(cam.dist))
        df["u_raw"], df["v_raw"] = raw[:, 0], raw[:, 1]
        notes.append("undistorted u, v distorted with each camera's calibrated model")
    else:
        raise InputError("the detections table needs pixel columns 'u_raw, v_raw' (distorted, "
                         "as recorded) or 'u, v' (undistorted)", src)
    if "frame" not in df.columns:
        df["frame"] = -1
    return _one_per_frame(df, src, duplicates, notes), notes


def _one_per_frame(df: pd.DataFrame, src: str, rule: str, notes: list[str]) -> pd.DataFrame:
    """One row with a detection per camera and instant (the rule of the module docstring)."""
    uv = df[["u_raw", "v_raw"]].to_numpy(float)
    has = np.all(np.isfinite(uv), axis=1)
    for col in ("occluded", "repeated"):
        if col in df.columns:
            has &= ~df[col].fillna(False).to_numpy(bool)
    # The instant, not the frame column: another tracker may number frames its own way.
    key = pd.DataFrame({"camera": df["camera"], "t": np.round(df["time"].to_numpy(float), 6)})
    counts = key[has].groupby(["camera", "t"]).size()
    multi = counts[counts > 1]
    if multi.empty:
        return df
    if rule == "error":
        shown = []
        for cam, tt in list(multi.index)[:5]:
            rows = np.flatnonzero(has & (key["camera"] == cam).to_numpy()
                                  & (key["t"] == tt).to_numpy())
            shown.append(f"{cam} at {tt:g} s (CSV lines {[_line(i) for i in rows]})")
        raise InputError(f"{len(multi)} camera-frames have several candidate detections, e.g. "
                         + "; ".join(shown) + ": keep one per camera and frame, or choose "
                         "one on purpose (fbtrack fit --duplicates quality|nearest)", src)
    if rule == "quality" and "quality" not in df.columns:
        raise InputError("--duplicates quality needs a 'quality' column", src)
    drop = np.zeros(len(df), bool)
    amb = np.zeros(len(df), bool)
    for cam, tt in multi.index:
        amb |= has & (key["camera"] == cam).to_numpy() & (key["t"] == tt).to_numpy()
    for cam in sorted({c for c, _ in multi.index}):
        in_cam = (df["camera"] == cam).to_numpy()
        clean = in_cam & has & ~amb
        tc = df["time"].to_numpy(float)
        for _, rows in pd.Series(np.flatnonzero(in_cam & amb)).groupby(
                key["t"].to_numpy()[in_cam & amb]):
            idx = rows.to_numpy()
            if rule == "quality":
                q = df["quality"].to_numpy(float)[idx]
                keep = idx[int(np.nanargmax(np.where(np.isfinite(q), q, -np.inf)))]
            else:
                if clean.sum() < 2:
                    raise InputError(f"camera {cam!r}: too few unambiguous detections to "
                                     "choose among several candidates by nearness", src)
                t0 = tc[idx[0]]
                pred = np.array([np.interp(t0, tc[clean], uv[clean, k]) for k in range(2)])
                keep = idx[int(np.argmin(np.linalg.norm(uv[idx] - pred, axis=1)))]
            drop[idx[idx != keep]] = True
    notes.append(f"{len(multi)} camera-frames had several candidates; kept one each by "
                 f"{'highest quality' if rule == 'quality' else 'nearness to the track'}")
    return df[~drop].reset_index(drop=True)
