"""Trajectory segments by visibility, as the paper defines them, and per-second segments.

The paper (Abdelaziz & Sullivan, "Firebrand sample occlusion" and Fig. 5) divides a flight into
continuous segments, each running from the first to the last frame in which the sample is visible
in *both* side views (front and left); frames seen by one side view only are drawn as solid black
lines between them, frames seen by neither are gaps. Fig. 6 instead cuts the 3D path into
segments of one second each.

All functions work on one regular frame grid: ``times`` (T,) in s since insertion, and per-frame
boolean visibility (T,).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from fbtrack.errors import InputError

#: The side views whose joint visibility defines a segment.
SIDE_VIEWS = ("front", "left")


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) indices (inclusive) of the runs of True in a boolean array (T,)."""
    m = np.asarray(mask, bool)
    if m.size == 0:
        return []
    edges = np.diff(np.r_[0, m.astype(np.int8), 0])
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1) - 1
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


def label_segments(both: np.ndarray, max_gap: int = 0) -> np.ndarray:
    """Segment id per frame (T,) int: 0, 1, ... for runs of frames seen by both side views, -1
    elsewhere.

    ``max_gap`` bridges up to that many consecutive frames missing from both-view visibility
    inside a run (0, the paper's rule: any frame not seen by both ends the segment). Bridged
    frames carry the segment id too.
    """
    both = np.asarray(both, bool)
    if max_gap < 0:
        raise ValueError("max_gap must be >= 0")
    runs = _runs(both)
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and a - merged[-1][1] - 1 <= max_gap:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    labels = np.full(both.shape, -1, dtype=int)
    for k, (a, b) in enumerate(merged):
        labels[a : b + 1] = k
    return labels


def visibility_kind(front: np.ndarray, left: np.ndarray) -> np.ndarray:
    """Per-frame visibility class (T,) of str: ``"both"``, ``"front"``, ``"left"`` or ``"none"``."""
    front, left = np.asarray(front, bool), np.asarray(left, bool)
    kind = np.full(front.shape, "none", dtype=object)
    kind[front & ~left] = "front"
    kind[left & ~front] = "left"
    kind[front & left] = "both"
    return kind


def segment_table(times: np.ndarray, front: np.ndarray, left: np.ndarray,
                  max_gap: int = 0) -> pd.DataFrame:
    """Every run of constant visibility class along the flight, in time order.

    Returns one row per run with columns ``segment`` (the both-view segment id as
    :func:`label_segments` gives it, -1 for runs that are not both-view segments), ``kind``
    (``both``, ``front``, ``left``, ``none``), ``start`` and ``end`` (s, times of the first and
    last frame), ``first_frame`` and ``last_frame`` (grid indices), ``n_frames`` and
    ``duration`` (s, ``n_frames`` times the frame interval, so that durations add up to the
    flight time).
    """
    t = np.asarray(times, float)
    if t.ndim != 1 or len(t) != len(np.asarray(front)) or len(t) != len(np.asarray(left)):
        raise ValueError("times, front and left must be 1-D arrays of the same length")
    cols = ["segment", "kind", "start", "end", "first_frame", "last_frame", "n_frames",
            "duration"]
    if len(t) == 0:
        return pd.DataFrame(columns=cols)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    labels = label_segments(np.asarray(front, bool) & np.asarray(left, bool), max_gap)
    kind = visibility_kind(front, left)
    # Bridged frames belong to their segment whatever their own class.
    kind = np.where(labels >= 0, "both", kind)
    rows = []
    start = 0
    for i in range(1, len(t) + 1):
        if i == len(t) or kind[i] != kind[start] or labels[i] != labels[start]:
            n = i - start
            rows.append({
                "segment": int(labels[start]), "kind": str(kind[start]),
                "start": float(t[start]), "end": float(t[i - 1]),
                "first_frame": start, "last_frame": i - 1, "n_frames": n,
                "duration": n * dt,
            })
            start = i
    return pd.DataFrame(rows, columns=cols)


def time_segments(times: np.ndarray, period: float = 1.0, t0: float = 0.0) -> np.ndarray:
    """Per-period segment id (T,) int, ``floor((t - t0) / period)``: Fig. 6's one-second pieces."""
    if period <= 0:
        raise ValueError("period must be > 0")
    t = np.asarray(times, float)
    # A small tolerance so that t = k * period lands in segment k despite rounding.
    return np.floor((t - t0) / period + 1e-9).astype(int)


def visibility_from_detections(detections: pd.DataFrame) -> pd.DataFrame:
    """Per-frame visibility of each camera from a detections table.

    A camera sees the sample on a frame when it has a finite detection (``u, v`` or
    ``u_raw, v_raw``) that is not marked ``occluded``. Returns a DataFrame indexed by nothing,
    with column ``time`` (sorted, one row per scene frame) and one boolean column per camera.
    """
    need = {"camera", "time"}
    missing = need - set(detections.columns)
    if missing:
        raise InputError(f"detections table lacks columns {sorted(missing)}")
    valid = detection_valid(detections)
    raw_t = pd.to_numeric(detections["time"], errors="coerce").to_numpy(float)
    # Group rows of one scene frame on a microsecond key; report the recorded time.
    key = np.round(raw_t, 6)
    frame = pd.DataFrame({"key": key, "t": raw_t,
                          "camera": detections["camera"].astype(str).to_numpy(),
                          "valid": valid})
    table = frame.pivot_table(index="key", columns="camera", values="valid", aggfunc="max",
                              fill_value=False).astype(bool)
    table.insert(0, "time", frame.groupby("key")["t"].mean().reindex(table.index).to_numpy())
    table = table.reset_index(drop=True)
    table.columns.name = None
    for cam in ("front", "left", "top"):
        if cam not in table:
            table[cam] = False
    return table


def detection_valid(detections: pd.DataFrame) -> np.ndarray:
    """Whether each detection row (N,) holds a usable, non-occluded position."""
    n = len(detections)
    ok = np.zeros(n, bool)
    for cu, cv in (("u", "v"), ("u_raw", "v_raw")):
        if cu in detections and cv in detections:
            u = pd.to_numeric(detections[cu], errors="coerce").to_numpy(float)
            v = pd.to_numeric(detections[cv], errors="coerce").to_numpy(float)
            ok |= np.isfinite(u) & np.isfinite(v)
    if "occluded" in detections:
        occ = detections["occluded"]
        if occ.dtype == object:
            occ = occ.astype(str).str.lower().isin(["true", "1", "yes"])
        ok &= ~occ.fillna(False).astype(bool).to_numpy()
    return ok


def segments_from_detections(detections: pd.DataFrame, max_gap: int = 0) -> pd.DataFrame:
    """:func:`segment_table` of a detections table (front and left visibility per frame)."""
    vis = visibility_from_detections(detections)
    return segment_table(vis["time"].to_numpy(), vis["front"].to_numpy(), vis["left"].to_numpy(),
                         max_gap)
