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

Where a phase changes is uncertain, and :func:`phase_run_bounds` says by how much: each run's
start and end get bounds ``(lo, hi]`` from the per-frame evidence the detector wrote (its
scores and which frames a camera saw the brand in, :func:`phase_series_from_detections` with
``evidence=True``). A boundary between a run of phase A and the next of phase B lies after the
last frame that is *clearly* A and at or before the first frame that is clearly B, where a
frame is clear when a camera saw the brand, its label is that phase and its score is out of
the classifier's hysteresis band (``enter``/``exit``: flaming needs ``score_flaming >=
enter``, burnout ``score_burnout >= enter``, glowing both ``<= exit``). Between them are the
frames the classifier could have called either way: frames no camera saw (their evidence is
interpolated, so the change is anywhere in the gap), frames with scores in the band, and
flicker merged away by the minimum duration (frames labelled otherwise, chained out from the
change). With clear frames on both sides and no gap the bound is one frame interval wide; N
unseen frames at the boundary widen it to (N + 1) frame intervals; and each boundary is
widened on both sides by the classifier's time resolution (``resolution``, 0.1 s: half its
scores' smoothing window). The durations' bounds follow (``end_lo - start_hi`` to ``end_hi -
start_lo``); the record's own first and last instants are fixed (a duration is the time in
the record). These are bounds (the change is somewhere inside, by the classifier's own
evidence), not probability intervals: a classifier that is wrong with confidence is not
covered. The detections hold the cameras' combined scores only, so a disagreement between
cameras shows as scores in the band, not separately.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.analysis.velocity import box_stats

PHASES = ("flaming", "glowing", "burnout")
_RUN_COLUMNS = ["run", "phase", "start", "end", "duration", "n_frames", "occurrence"]
#: Columns :func:`phase_run_bounds` adds to a runs table (s, frames).
BOUND_COLUMNS = ["start_lo", "start_hi", "end_lo", "end_hi", "duration_lo", "duration_hi",
                 "start_unseen", "start_unclear", "end_unseen", "end_unclear"]
_SCORES = ("score_flaming", "score_glowing", "score_burnout")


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
    if len(runs) and set(BOUND_COLUMNS) <= set(runs.columns):
        # Runs of one phase are never adjacent, so their boundaries are distinct: the bounds
        # of a phase's total are the sums of its runs' bounds.
        for p in PHASES:
            sel = runs[runs["phase"] == p]
            out[f"{p}_lo"] = float(sel["duration_lo"].sum())
            out[f"{p}_hi"] = float(sel["duration_hi"].sum())
        for p in ("glowing", "burnout"):
            sel = runs[runs["phase"] == p]
            first = sel.iloc[int(np.argmin(sel["start"].to_numpy(float)))] if len(sel) else None
            for end in ("lo", "hi"):
                out[f"{p}_start_{end}"] = (float(first[f"start_{end}"]) if first is not None
                                           else float("nan"))
    return out


def _clear_frames(series: pd.DataFrame, enter: float, exit_: float) -> dict[str, np.ndarray]:
    """phase -> (T,) bool: frames clearly in that phase (module docstring)."""
    lab = _clean_labels(series["phase"].to_numpy(object))
    n = len(series)
    seen = (series["n_seen"].to_numpy(float) > 0 if "n_seen" in series
            else np.ones(n, bool))

    def score(name: str) -> np.ndarray | None:
        if name not in series:
            return None
        v = series[name].to_numpy(float)
        return v if np.isfinite(v).any() else None

    f, b = score("score_flaming"), score("score_burnout")
    with np.errstate(invalid="ignore"):
        sure = {"flaming": f >= enter if f is not None else np.ones(n, bool),
                "burnout": b >= enter if b is not None else np.ones(n, bool),
                "glowing": ((f <= exit_) if f is not None else np.ones(n, bool))
                & ((b <= exit_) if b is not None else np.ones(n, bool))}
    return {p: seen & (lab == p) & sure[p] for p in PHASES}


def _flicker_edge(times: np.ndarray, start: float, span: float, direction: int) -> float:
    """The far end of a chain of ``times`` reached from ``start`` in ``direction`` (-1: back,
    +1: on) with steps no longer than ``span`` (s); ``start`` where the nearest is too far."""
    edge = start
    for tk in (np.sort(times)[::-1] if direction < 0 else np.sort(times)):
        if abs(edge - tk) > span + 1e-9:
            break
        edge = float(tk)
    return edge


def phase_run_bounds(runs: pd.DataFrame, series: pd.DataFrame, enter: float = 0.6,
                     exit: float = 0.4, resolution: float = 0.1,
                     flicker: float = 0.5) -> pd.DataFrame:
    """Bounds on each run's start, end and duration (module docstring).

    Parameters
    ----------
    runs: a :func:`phase_runs` table of ``series``.
    series: (T,) frames: ``time`` (s), ``phase``; optionally ``score_flaming``,
        ``score_burnout`` (0-1, the classifier's scores) and ``n_seen`` (cameras that saw the
        brand), as :func:`phase_series_from_detections` gives with ``evidence=True``. Without
        scores every labelled frame's score counts as clear; without ``n_seen`` every frame
        counts as seen (the bounds are then the frame quantisation and the merged flicker).
    enter, exit: the classifier's hysteresis thresholds
        (:class:`fbtrack.detect.phase.PhaseParams`, defaults 0.6 and 0.4).
    resolution: s added on each side of every boundary between runs: the classifier's own
        time resolution (its scores are running medians over ``smooth_seconds``, 0.2 s, so a
        change in the evidence is placed to about half of that; default 0.1 s). On the twin's
        standard look the detected changes lie 0-3 frames from the true ones at 30 fps.
    flicker: s; frames labelled otherwise inside the two runs, chained out from the change
        with steps up to this long, belong to the change (the flicker :func:`phase_runs`
        merged away with its ``min_duration``; pass the same).

    Returns ``runs`` with :data:`BOUND_COLUMNS`: ``start_lo``, ``start_hi``, ``end_lo``,
    ``end_hi`` (s: the boundary lies in ``(lo, hi]``), ``duration_lo``, ``duration_hi`` (s),
    and per boundary the frames inside its bound that no camera saw (``*_unseen``) and that
    were seen but not clear (``*_unclear``). The first run's start and the last run's end are
    the record's (no width).
    """
    out = runs.copy().reset_index(drop=True)
    for c in BOUND_COLUMNS:
        out[c] = np.nan
    if not len(out):
        return out
    s = series.sort_values("time", kind="stable").reset_index(drop=True)
    t = s["time"].to_numpy(float)
    clear = _clear_frames(s, enter, exit)
    seen = s["n_seen"].to_numpy(float) > 0 if "n_seen" in s else np.ones(len(s), bool)
    starts, ends = out["start"].to_numpy(float), out["end"].to_numpy(float)
    phases = out["phase"].astype(str).to_numpy()
    eps = 1e-9
    out.loc[0, ["start_lo", "start_hi", "start_unseen", "start_unclear"]] = [starts[0],
                                                                              starts[0], 0, 0]
    last = len(out) - 1
    out.loc[last, ["end_lo", "end_hi", "end_unseen", "end_unclear"]] = [ends[last], ends[last],
                                                                        0, 0]
    lab = _clean_labels(s["phase"].to_numpy(object))
    known = np.array([p is not None for p in lab], dtype=bool)
    for i in range(last):
        a, b = phases[i], phases[i + 1]
        nominal = starts[i + 1]
        in_a = (t >= starts[i] - eps) & (t < nominal - eps)
        in_b = (t >= nominal - eps) & (t < ends[i + 1] - eps)
        # Flicker merged into either run next to the change belongs to the change: walk out
        # from it over frames labelled otherwise, no further apart than ``flicker``.
        first = _flicker_edge(t[in_a & known & (lab != a)], nominal, flicker, -1)
        final = _flicker_edge(t[in_b & known & (lab != b)], nominal, flicker, +1)
        before = in_a & (t < first - eps) & clear.get(a, False)
        after = in_b & (t > final + eps) & clear.get(b, False) if final > nominal + eps \
            else in_b & clear.get(b, False)
        lo = float(t[before].max()) if before.any() else float(starts[i])
        hi = float(t[after].min()) if after.any() else float(ends[i + 1])
        lo, hi = max(lo - resolution, starts[i]), min(hi + resolution, ends[i + 1])
        inside = (t > lo + eps) & (t < hi - eps)
        unseen = int(np.sum(inside & ~seen))
        unclear = int(np.sum(inside & seen))
        out.loc[i, ["end_lo", "end_hi", "end_unseen", "end_unclear"]] = [lo, hi, unseen, unclear]
        out.loc[i + 1, ["start_lo", "start_hi", "start_unseen", "start_unclear"]] = [
            lo, hi, unseen, unclear]
    out["duration_lo"] = np.maximum(out["end_lo"] - out["start_hi"], 0.0)
    out["duration_hi"] = out["end_hi"] - out["start_lo"]
    for c in ("start_unseen", "start_unclear", "end_unseen", "end_unclear"):
        out[c] = out[c].astype(int)
    return out


def bounds_against_truth(runs: pd.DataFrame, truth_runs: pd.DataFrame) -> pd.DataFrame:
    """Each detected run (with :func:`phase_run_bounds`) beside the true run of the same phase
    and occurrence: ``truth_start``, ``truth_end``, ``truth_duration`` (s) and whether each
    lies inside its bound (``start_inside``: ``start_lo < truth <= start_hi``, the same for
    the end; ``duration_inside``: ``duration_lo <= truth <= duration_hi``); NaN / False where
    the truth has no such run."""
    key = ["phase", "occurrence"]
    tr = truth_runs[key + ["start", "end", "duration"]].rename(
        columns={"start": "truth_start", "end": "truth_end", "duration": "truth_duration"})
    m = runs.merge(tr, on=key, how="left")
    eps = 1e-9
    for q in ("start", "end"):
        tq = m[f"truth_{q}"].to_numpy(float)
        m[f"{q}_inside"] = (tq > m[f"{q}_lo"].to_numpy(float) - eps) & \
            (tq <= m[f"{q}_hi"].to_numpy(float) + eps)
    td = m["truth_duration"].to_numpy(float)
    m["duration_inside"] = (td >= m["duration_lo"].to_numpy(float) - eps) & \
        (td <= m["duration_hi"].to_numpy(float) + eps)
    return m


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


def phase_series_from_detections(detections: pd.DataFrame, prefer: str = "top",
                                 evidence: bool = False) -> pd.DataFrame:
    """Per-frame phase (``time, phase``) from a detections table: the ``prefer`` camera's label
    where it has one (the paper classifies from the top view), else the most common label of the
    other cameras on that frame.

    ``evidence``: also ``score_flaming``, ``score_glowing``, ``score_burnout`` (the
    classifier's scores on that frame, mean over the cameras' rows; NaN where the table has
    none) and ``n_seen`` (cameras with a detection, finite ``u`` and ``v``, on that frame), what
    :func:`phase_run_bounds` needs."""
    if "phase" not in detections:
        return pd.DataFrame(columns=["time", "phase", *(_SCORES + ("n_seen",)
                                                         if evidence else ())])
    if evidence:
        base = phase_series_from_detections(detections, prefer)
        d = detections.copy()
        d["_key"] = np.round(d["time"].astype(float), 6)
        have = np.ones(len(d), bool)
        for c in ("u", "v"):
            if c in d:
                have &= np.isfinite(d[c].to_numpy(float))
        d["_seen"] = have
        g = d.groupby("_key")
        keys = np.round(base["time"].to_numpy(float), 6)
        for c in _SCORES:
            base[c] = (g[c].mean().reindex(keys).to_numpy(float) if c in d
                       else np.full(len(base), np.nan))
        base["n_seen"] = g["_seen"].sum().reindex(keys).fillna(0).to_numpy(int)
        return base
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


def bounded_phase_runs(detections: pd.DataFrame, min_duration: float = 0.5,
                       phase_settings: Mapping[str, object] | None = None,
                       path: str | Path | None = None) -> pd.DataFrame:
    """The phase runs of a detections table with their bounds, as the report writes them
    (``tables/phase_runs.csv``): :func:`phase_runs` of :func:`phase_series_from_detections`
    (runs shorter than ``min_duration`` s merged) and :func:`phase_run_bounds` with the
    classifier's ``enter``/``exit`` and half its ``smooth_seconds`` as resolution, from the
    experiment's ``[detect.phase]`` table ``phase_settings`` (defaults without one; ``path``
    names the file in errors)."""
    from fbtrack.detect.phase import PhaseParams

    p = PhaseParams.from_dict(phase_settings, path) if phase_settings else PhaseParams()
    series = phase_series_from_detections(detections, evidence=True)
    runs = phase_runs(series["time"].to_numpy(float), series["phase"].to_numpy(object),
                      min_duration)
    return phase_run_bounds(runs, series, p.enter, p.exit, p.smooth_seconds / 2.0,
                            flicker=min_duration)
