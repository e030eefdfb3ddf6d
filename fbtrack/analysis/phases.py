"""Combustion-phase durations and transitions from a per-frame phase series (Fig. 10).

A phase series is per-frame labels ``flaming``, ``glowing`` or ``burnout`` on a regular frame
grid (s since insertion); missing labels (None, NaN, "") are unknown frames. The series is cut
into runs of one phase; runs shorter than a minimum duration are merged into a neighbour (the
classifier's flicker is not a phase change), then durations, transitions and re-flaming (a
flaming run after a glowing or burnout run) are counted per run and summarised across runs.

Two summaries across runs, because the paper's Fig. 10 mixes them: the box plot of phase
*durations* per sample (:func:`phase_duration_statistics`) and the box plot of the *times since
insertion* of the frames in each phase (:func:`phase_time_statistics`, whose outliers are
re-flaming frames, as the paper's 21 flaming outliers).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from fbtrack.analysis.velocity import box_stats

PHASES = ("flaming", "glowing", "burnout")
_RUN_COLUMNS = ["run", "phase", "start", "end", "duration", "n_frames", "occurrence"]


def _clean_labels(phases: np.ndarray) -> np.ndarray:
    out = np.empty(len(phases), dtype=object)
    for i, p in enumerate(phases):
        if p is None or (isinstance(p, float) and np.isnan(p)):
            out[i] = None
        else:
            s = str(p).strip().lower()
            out[i] = s if s and s not in ("nan", "none", "unknown") else None
    return out


def phase_runs(times: np.ndarray, phases: np.ndarray, min_duration: float = 0.0,
               frame_interval: float | None = None) -> pd.DataFrame:
    """Runs of constant phase along one flight.

    Parameters
    ----------
    times: (T,) s since insertion, increasing.
    phases: (T,) labels; None/NaN/"" are unknown (bridged when the same phase lies on both
        sides, otherwise left unassigned).
    min_duration: s; shorter runs are merged into a neighbour (both neighbours if they share a
        phase, else the longer one), shortest first.
    frame_interval: s (default: the median step of ``times``); a frame stands for this long.

    Returns one row per run: ``run`` (0, 1, ...), ``phase``, ``start`` (s, first frame),
    ``end`` (s, last frame + one interval), ``duration`` (s, ``end - start``), ``n_frames``
    (labelled frames) and ``occurrence`` (1 for a phase's first run, 2 for its second, ...).
    """
    t = np.asarray(times, float)
    lab = _clean_labels(np.asarray(phases, dtype=object))
    if t.shape != lab.shape:
        raise ValueError("times and phases must have the same length")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        order = np.argsort(t, kind="stable")
        t, lab = t[order], lab[order]
    if frame_interval is None:
        frame_interval = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    known = np.array([p is not None for p in lab], dtype=bool)
    t, lab = t[known], lab[known]
    runs: list[dict] = []
    for i in range(len(t)):
        if runs and runs[-1]["phase"] == lab[i]:
            runs[-1]["end"] = t[i] + frame_interval
            runs[-1]["n_frames"] += 1
        else:
            runs.append({"phase": lab[i], "start": t[i], "end": t[i] + frame_interval,
                         "n_frames": 1})
    # Merge short runs, shortest first, until every run lasts at least min_duration.
    while min_duration > 0 and len(runs) > 1:
        durations = np.array([r["end"] - r["start"] for r in runs])
        k = int(np.argmin(durations))
        if durations[k] >= min_duration - 1e-9:
            break
        prev = runs[k - 1] if k > 0 else None
        nxt = runs[k + 1] if k + 1 < len(runs) else None
        if prev is not None and nxt is not None and prev["phase"] == nxt["phase"]:
            prev["end"] = nxt["end"]
            prev["n_frames"] += runs[k]["n_frames"] + nxt["n_frames"]
            del runs[k : k + 2]
            continue
        take_prev = nxt is None or (prev is not None and
                                    prev["end"] - prev["start"] >= nxt["end"] - nxt["start"])
        if take_prev:
            prev["end"] = runs[k]["end"]
            prev["n_frames"] += runs[k]["n_frames"]
        else:
            nxt["start"] = runs[k]["start"]
            nxt["n_frames"] += runs[k]["n_frames"]
        del runs[k]
    counts: dict[str, int] = {}
    rows = []
    for i, r in enumerate(runs):
        counts[r["phase"]] = counts.get(r["phase"], 0) + 1
        rows.append({"run": i, "phase": r["phase"], "start": float(r["start"]),
                     "end": float(r["end"]), "duration": float(r["end"] - r["start"]),
                     "n_frames": int(r["n_frames"]), "occurrence": counts[r["phase"]]})
    return pd.DataFrame(rows, columns=_RUN_COLUMNS)


def phase_transitions(runs: pd.DataFrame) -> pd.DataFrame:
    """Transitions between consecutive runs: ``time`` (s, start of the new run), ``from_phase``,
    ``to_phase`` and ``reflaming`` (a transition into flaming after the first non-flaming
    run)."""
    rows = []
    seen_other = False
    for i in range(1, len(runs)):
        a, b = runs.iloc[i - 1], runs.iloc[i]
        seen_other |= a["phase"] != "flaming"
        rows.append({"time": float(b["start"]), "from_phase": a["phase"], "to_phase": b["phase"],
                     "reflaming": bool(b["phase"] == "flaming" and seen_other)})
    return pd.DataFrame(rows, columns=["time", "from_phase", "to_phase", "reflaming"])


def phase_durations(runs: pd.DataFrame) -> dict[str, float]:
    """Totals of one flight: ``<phase>`` (s, total time in each phase), ``n_<phase>_runs``,
    ``n_reflaming`` (flaming runs that follow a glowing or burnout run), ``glowing_start`` and
    ``burnout_start`` (s, first start; NaN if never), ``total`` (s)."""
    out: dict[str, float] = {}
    for p in PHASES:
        sel = runs[runs["phase"] == p]
        out[p] = float(sel["duration"].sum())
        out[f"n_{p}_runs"] = len(sel)
    out["n_reflaming"] = int(phase_transitions(runs)["reflaming"].sum()) if len(runs) else 0
    for p in ("glowing", "burnout"):
        sel = runs[runs["phase"] == p]
        out[f"{p}_start"] = float(sel["start"].min()) if len(sel) else float("nan")
    out["total"] = float(runs["duration"].sum()) if len(runs) else 0.0
    return out


def _series_items(series: Mapping[str, tuple[np.ndarray, np.ndarray]] | pd.DataFrame):
    if isinstance(series, pd.DataFrame):
        for name, g in series.groupby("run", sort=False):
            yield str(name), g["time"].to_numpy(float), g["phase"].to_numpy(object)
    else:
        for name, (t, p) in series.items():
            yield str(name), np.asarray(t, float), np.asarray(p, dtype=object)


def phase_summary(series: Mapping[str, tuple[np.ndarray, np.ndarray]] | pd.DataFrame,
                  min_duration: float = 0.5) -> pd.DataFrame:
    """One row per run (sample) with :func:`phase_durations`.

    ``series`` maps a run name to ``(times, phases)``, or is a long table with columns
    ``run, time, phase``.
    """
    rows = []
    for name, t, p in _series_items(series):
        rows.append({"run": name, **phase_durations(phase_runs(t, p, min_duration))})
    return pd.DataFrame(rows)


def phase_duration_statistics(summary: pd.DataFrame) -> pd.DataFrame:
    """Box-plot numbers across runs of each phase's total duration (s)."""
    rows = []
    for p in PHASES:
        if p in summary:
            s = box_stats(summary[p].to_numpy(float))
            s["outliers"] = s["outliers"].tolist()
            rows.append({"phase": p, **s})
    return pd.DataFrame(rows)


def phase_time_statistics(series: Mapping[str, tuple[np.ndarray, np.ndarray]] | pd.DataFrame,
                          min_duration: float = 0.5) -> pd.DataFrame:
    """Box-plot numbers of the times since insertion (s) of all frames in each phase, pooled
    over runs (the quantity the paper's Fig. 10 draws), after the minimum-duration merge."""
    pooled: dict[str, list[np.ndarray]] = {p: [] for p in PHASES}
    for _, t, p in _series_items(series):
        runs = phase_runs(t, p, min_duration)
        for _, r in runs.iterrows():
            if r["phase"] in pooled:
                pooled[r["phase"]].append(t[(t >= r["start"] - 1e-9) & (t < r["end"] - 1e-9)])
    rows = []
    for p in PHASES:
        if pooled[p]:
            s = box_stats(np.concatenate(pooled[p]))
            s["outliers"] = s["outliers"].tolist()
            rows.append({"phase": p, **s})
    return pd.DataFrame(rows)


def phase_series_from_detections(detections: pd.DataFrame,
                                 prefer: str = "top") -> pd.DataFrame:
    """Per-frame phase (``time, phase``) from a detections table: the ``prefer`` camera's label
    where it has one (the paper classifies from the top view), else the most common label of the
    other cameras on that frame."""
    if "phase" not in detections:
        return pd.DataFrame(columns=["time", "phase"])
    d = detections[["camera", "time", "phase"]].copy()
    d["t"] = d["time"].astype(float)
    d["time"] = np.round(d["t"], 6)  # group key; the recorded time is reported
    times = d.groupby("time")["t"].mean()
    d["phase"] = _clean_labels(d["phase"].to_numpy(object))
    d = d.dropna(subset=["phase"])
    pref = d[d["camera"].astype(str) == prefer].drop_duplicates("time").set_index("time")["phase"]
    other = (d[d["camera"].astype(str) != prefer].groupby("time")["phase"]
             .agg(lambda s: s.value_counts().index[0]))
    merged = pd.concat([pref, other[~other.index.isin(pref.index)]]).sort_index()
    return pd.DataFrame({"time": times.reindex(merged.index).to_numpy(float),
                         "phase": merged.to_numpy(object)})
