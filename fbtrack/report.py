"""``fbtrack report``: one self-contained HTML page of a fitted experiment.

Reads what the stages left in the experiment's ``results/``:

- ``trajectory.csv`` (``fbtrack fit``), required;
- ``detections.csv`` or ``detections.parquet`` (``fbtrack detect``), required;
- ``calibration.json`` (``fbtrack calibrate``), required (the baseline needs the cameras);
- ``sync.json`` (``fbtrack sync``), optional (a fit made from a detections table and a
  calibration alone has none; the page says so);
- the fan log and the sample of the experiment file, and ``truth/`` when the experiment has one
  (the synthetic twin's ``truth/frames.csv``).

It reconstructs the paper's baseline from the detections, analyses both (segments, phases,
velocities, v_T per phase, the sample table), writes the figures to ``results/figures/`` and the
tables to ``results/tables/`` (CSV, and Markdown for the sample table), and writes
``results/report.html`` with the figures embedded as base64 PNG. All files are written
atomically.
"""

from __future__ import annotations

import base64
import html
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.analysis.phases import (
    PHASES,
    bounded_phase_runs,
    bounds_against_truth,
    phase_durations,
    phase_runs,
    phase_series_from_detections,
    phase_transitions,
)
from fbtrack.analysis.sample_table import measured_columns, sample_table, write_sample_table
from fbtrack.analysis.segments import segments_from_detections
from fbtrack.analysis.settings import AnalyseSettings
from fbtrack.analysis.spotting import SpottingResult, spotting_from_results, write_spotting
from fbtrack.analysis.velocity import (
    ALBINI_SLOPE,
    terminal_velocity_by_phase,
    velocity_statistics,
    velocity_time_distributions,
)
from fbtrack.baseline import baseline_errors, match_truth, reconstruct_baseline
from fbtrack.config import Experiment, load_experiment
from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_write_text
from fbtrack.io.calibration import read_calibration
from fbtrack.io.results import read_trajectory
from fbtrack.io.tables import read_table
from fbtrack.plots.spotting import plot_spotting
from fbtrack.results_layout import ResultsLayout

#: Required inputs in results/: file names and the command that makes each.
REQUIRED = (("trajectory.csv", "fbtrack fit"), ("calibration.json", "fbtrack calibrate"))
DETECTIONS = ("detections.csv", "detections.parquet")


@dataclass
class ReportData:
    """Everything the page shows, computed from the results folder (tables are DataFrames)."""

    experiment: Experiment
    trajectory: pd.DataFrame
    detections: pd.DataFrame
    baseline: pd.DataFrame
    segments: pd.DataFrame
    phase_runs: pd.DataFrame
    transitions: pd.DataFrame
    durations: dict
    vt_by_phase: pd.DataFrame
    velocity_stats: pd.DataFrame
    distributions: pd.DataFrame
    samples: pd.DataFrame | None
    fan: pd.DataFrame | None
    sync: dict | None
    calibration: pd.DataFrame
    truth: pd.DataFrame | None = None
    truth_runs: pd.DataFrame | None = None
    errors: pd.DataFrame | None = None
    spotting: SpottingResult | None = None
    notes: list[str] = field(default_factory=list)


def _need(path: Path, command: str, experiment: Path) -> Path:
    if not path.is_file():
        raise InputError(f"missing {path.name}: run '{command} {experiment}' first", path)
    return path


def _read_detections(results: Path, experiment: Path) -> pd.DataFrame:
    for name in DETECTIONS:
        path = results / name
        if path.is_file():
            return read_table(path, columns=["camera", "time"])
    raise InputError(f"missing detections.csv: run 'fbtrack detect {experiment}' first",
                     results / DETECTIONS[0])


def _read_fan(exp: Experiment) -> pd.DataFrame | None:
    if exp.fan_log is None or not exp.fan_log.is_file():
        return None
    from fbtrack.experiment_logs import experiment_fan_log

    log = experiment_fan_log(exp)   # on its declared clock and unit: s since insertion, %
    assert log is not None          # None only without [logs] fan, checked above
    return pd.DataFrame({"time": log.times, "fan": log.settings})


def _truth_dir(exp: Experiment) -> Path | None:
    for d in (exp.truth_dir, exp.folder / "truth"):
        if d is not None and (d / "frames.csv").is_file():
            return d
    return None


def _phase_at(times: np.ndarray, series: pd.DataFrame) -> np.ndarray:
    """Phase label at each time (nearest labelled frame within one frame interval)."""
    if len(series) == 0:
        return np.full(len(times), None, dtype=object)
    m = match_truth(pd.DataFrame({"time": times}), series)
    return m["phase_truth"].to_numpy(object)


def _coverage(trajectory: pd.DataFrame, truth: pd.DataFrame, names: tuple[str, ...]
              ) -> dict[str, float]:
    m = match_truth(trajectory, truth[["time", *[n for n in names if n in truth]]])
    out = {}
    for n in names:
        if f"{n}_truth" in m and f"{n}_lo90" in m:
            lo, hi, tr = (m[c].to_numpy(float) for c in (f"{n}_lo90", f"{n}_hi90", f"{n}_truth"))
            ok = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(tr)
            out[n] = float(np.mean((tr[ok] >= lo[ok]) & (tr[ok] <= hi[ok]))) if ok.any() \
                else float("nan")
    return out


def collect(experiment: str | Path | Experiment) -> ReportData:
    """Read the results folder and compute every table of the report."""
    exp = experiment if isinstance(experiment, Experiment) else load_experiment(experiment)
    res = exp.results_dir
    traj_path = _need(res / REQUIRED[0][0], REQUIRED[0][1], exp.path)
    cal_path = _need(res / REQUIRED[1][0], REQUIRED[1][1], exp.path)
    detections = _read_detections(res, exp.path)
    trajectory = read_trajectory(traj_path)
    calibration = read_calibration(cal_path)
    settings = AnalyseSettings.from_table(exp.section("analyse"), exp.path)
    min_phase = settings.min_phase_duration
    top_z = settings.top_reference_z
    notes: list[str] = []

    baseline = reconstruct_baseline(detections, calibration.cameras, top_reference_z=top_z)
    segments = segments_from_detections(detections)
    series = phase_series_from_detections(detections)
    runs = bounded_phase_runs(detections, min_phase, exp.section("detect").get("phase"),
                              exp.path)
    if len(series) == 0:
        notes.append("The detections carry no combustion phase; phase tables are empty.")
    t = trajectory["time"].to_numpy(float)
    phase_t = _phase_at(t, series)
    vt_by_phase = terminal_velocity_by_phase(
        t, trajectory["v_T"].to_numpy(float), phase_t, trajectory["v_T_lo90"].to_numpy(float),
        trajectory["v_T_hi90"].to_numpy(float))
    if not np.isfinite(trajectory["v_T"].to_numpy(float)).any():
        notes.append("trajectory.csv has no terminal velocity (a kinematic or ballistic fit).")

    stats = pd.concat([velocity_statistics(trajectory).assign(method="estimate"),
                       velocity_statistics(baseline).assign(method="baseline")],
                      ignore_index=True)
    both = match_truth(trajectory[["time"]], baseline[["time", "both_sides"]])
    both_t = both["both_sides_truth"].fillna(False).to_numpy(bool)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0 / 30.0
    distributions = velocity_time_distributions(
        {"estimate": trajectory.assign(_both=both_t),
         "baseline": baseline.assign(_both=baseline["both_sides"].to_numpy(bool))},
        dt, mask_column="_both")

    durations = phase_durations(runs)
    samples = None
    if exp.sample is not None:
        samples = sample_table({exp.sample.id: exp.sample},
                               {exp.sample.id: measured_columns(durations, vt_by_phase)})

    sync = None
    sync_path = res / "sync.json"
    if sync_path.is_file():
        try:
            sync = json.loads(sync_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"cannot read sync JSON: {exc}", sync_path) from None
    else:
        notes.append(f"No sync.json in {res} (run 'fbtrack sync {exp.path}'); the detections "
                     "are taken as synchronised.")

    # The fit's warnings about cameras whose detections disagree with the others': the page
    # says so where a reader looks, not only fit_summary.json.
    fit_summary = ResultsLayout(res).fit_summary
    if fit_summary.is_file():
        try:
            fit_notes = json.loads(fit_summary.read_text()).get("notes", [])
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"cannot read the fit summary: {exc}", fit_summary) from None
        notes += [f"Warning from the fit: {n}" for n in fit_notes if str(n).startswith("camera ")]

    cal_rows = []
    for name, cam in calibration.cameras.items():
        d = calibration.diagnostics.get(name, {})
        sd = np.sqrt(np.diag(calibration.pose_cov[name]))
        cal_rows.append({"camera": name, "fx (px)": cam.K[0, 0], "fy (px)": cam.K[1, 1],
                         "cx (px)": cam.K[0, 2], "cy (px)": cam.K[1, 2],
                         "k1": cam.dist[0], "rms (px)": _number(d.get("rms")),
                         "survey rms (px)": _number((d.get("survey") or {}).get("rms")),
                         "centre x (m)": cam.centre[0], "centre y (m)": cam.centre[1],
                         "centre z (m)": cam.centre[2],
                         "rotation sd (deg)": float(np.degrees(sd[:3].max())),
                         "translation sd (mm)": float(1e3 * sd[3:].max())})

    cal_table = pd.DataFrame(cal_rows)
    # The reprojection RMS is the fit's (``fbtrack calibrate``: the board images' and the survey
    # photos'); a calibration with no fit behind it (taken from a rig description) has none,
    # and an empty column says nothing: leave it out (the page says so).
    cal_table = cal_table.drop(columns=[c for c in ("rms (px)", "survey rms (px)")
                                        if not cal_table[c].notna().any()])
    data = ReportData(exp, trajectory, detections, baseline, segments, runs,
                      phase_transitions(runs), durations, vt_by_phase, stats, distributions,
                      samples, _read_fan(exp), sync, cal_table, notes=notes)

    if np.isfinite(trajectory["v_T"].to_numpy(float)).any():
        try:
            heights = settings.spotting_release_heights or None
            data.spotting = spotting_from_results(res, release_heights=heights)
        except (InputError, ValueError) as exc:
            # e.g. too few frames with v_T, or burnout at the first frame (nothing left to
            # fall): the page says why instead of failing the whole report.
            notes.append(f"No spotting outputs: {exc}")

    tdir = _truth_dir(exp)
    if tdir is not None:
        truth = pd.read_csv(tdir / "frames.csv")
        if "speed" not in truth and {"vx", "vy", "vz"} <= set(truth.columns):
            truth["speed"] = np.linalg.norm(truth[["vx", "vy", "vz"]].to_numpy(float), axis=1)
        data.truth = truth
        if "phase" in truth:
            data.truth_runs = phase_runs(truth["time"].to_numpy(float),
                                         truth["phase"].to_numpy(object), min_phase)
        est = baseline_errors(trajectory, truth).assign(method="estimate")
        base = baseline_errors(baseline, truth).assign(method="baseline")
        cov = _coverage(trajectory, truth, ("x", "y", "z", "vx", "vy", "vz", "v_T"))
        est["coverage90"] = est["quantity"].map(cov)
        base["coverage90"] = np.nan
        errors = pd.concat([base, est], ignore_index=True)
        vt_err = _vt_errors(trajectory, truth)
        if vt_err is not None:
            errors = pd.concat([errors, vt_err], ignore_index=True)
        first = ["method", "quantity"]
        data.errors = errors[first + [c for c in errors.columns if c not in first]]
    return data


def _number(value: object) -> float:
    """A diagnostic's number, NaN where it is absent or not a number (JSON null)."""
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return float("nan")


def _vt_errors(trajectory: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame | None:
    if "v_T" not in truth or not np.isfinite(trajectory["v_T"].to_numpy(float)).any():
        return None
    m = match_truth(trajectory[["time", "v_T", "v_T_lo90", "v_T_hi90"]], truth[["time", "v_T"]])
    err = (m["v_T"] - m["v_T_truth"]).to_numpy(float)
    rel = err / m["v_T_truth"].to_numpy(float)
    ok = np.isfinite(err)
    if not ok.any():
        return None
    lo, hi, tr = (m[c].to_numpy(float) for c in ("v_T_lo90", "v_T_hi90", "v_T_truth"))
    inside = (tr >= lo) & (tr <= hi)
    return pd.DataFrame([{
        "quantity": "v_T", "n": int(ok.sum()), "bias": float(err[ok].mean()),
        "rms": float(np.sqrt(np.mean(err[ok] ** 2))), "mean_abs": float(np.mean(np.abs(err[ok]))),
        "max_abs": float(np.max(np.abs(err[ok]))), "method": "estimate",
        "coverage90": float(np.mean(inside[ok])),
        "rms_relative": float(np.sqrt(np.mean(rel[ok] ** 2))),
    }])


def _figures(data: ReportData, folder: Path) -> dict[str, Path]:
    from fbtrack import plots

    exp = data.experiment
    tunnel = exp.tunnel
    truth = data.truth
    figs: dict[str, Path] = {}
    figs["Trajectory in the side views (paper's Fig. 5; baseline)"] = plots.plot_views_2d(
        data.baseline, tunnel, folder / "views_2d.png", title=exp.name)
    figs["3D trajectory, one-second segments (Fig. 6; estimate)"] = plots.plot_trajectory_3d(
        data.trajectory, tunnel, folder / "trajectory_3d.png")
    figs["Velocity components with 90 % intervals (Fig. 7)"] = plots.plot_velocity_components(
        data.trajectory, folder / "velocity_components.png", truth, data.baseline)
    figs["Velocity distribution (Fig. 8)"] = plots.plot_velocity_boxplot(
        {"estimate": data.trajectory, "baseline": data.baseline}, folder / "velocity_box.png")
    figs["Velocity-time distribution (Fig. 9)"] = plots.plot_velocity_time_distributions(
        data.distributions, folder / "velocity_time.png")
    runs = {"detected": data.phase_runs}
    if data.truth_runs is not None:
        runs["truth"] = data.truth_runs
    figs["Combustion phases"] = plots.plot_phase_timeline(runs, folder / "phases.png")
    if len(data.phase_runs):
        series = phase_series_from_detections(data.detections)
        st, sp = series["time"].to_numpy(float), series["phase"].to_numpy(object)
        frame_times = {p: st[sp == p] for p in PHASES if np.any(sp == p)}
        summary = pd.DataFrame([{"run": exp.name, **data.durations}])
        figs["Phase durations and times (Fig. 10)"] = plots.plot_phase_durations(
            summary, folder / "phase_durations.png", frame_times)
    figs["Terminal velocity, air speed and fan"] = plots.plot_terminal_velocity(
        data.trajectory, folder / "terminal_velocity.png", truth, data.fan, data.phase_runs,
        data.vt_by_phase)
    if data.spotting is not None:
        figs["Spotting: v_T decay, viable fall height and travel distance"] = plot_spotting(
            data.spotting, folder / "spotting.png")
    if truth is not None:
        figs["Position error: baseline vs estimator"] = plots.plot_position_errors(
            truth, folder / "position_errors.png", data.trajectory, data.baseline)
        figs["Velocity error: baseline vs estimator"] = plots.plot_position_errors(
            truth, folder / "velocity_errors.png", data.trajectory, data.baseline,
            quantities=("vx", "vy", "vz"))
    return figs


def _write_tables(data: ReportData, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    tables = {"segments.csv": data.segments, "phase_runs.csv": data.phase_runs,
              "vt_by_phase.csv": data.vt_by_phase, "velocity_stats.csv": data.velocity_stats,
              "velocity_time.csv": data.distributions,
              "baseline.csv": data.baseline}
    if data.errors is not None:
        tables["errors_vs_truth.csv"] = data.errors
    for name, table in tables.items():
        atomic_write_text(folder / name, table.to_csv(index=False))
    if data.spotting is not None:
        write_spotting(data.spotting, folder)
    if data.samples is not None:
        write_sample_table(data.samples, folder / "sample_table.csv")


# A wide table scrolls in its own box (as on the campaign page), so the page keeps its width;
# headers wrap at their spaces and numbers do not, so the tables fit a 1280 px window
# without that box scrolling. Text reads left-aligned, numbers (class n) right-aligned; long
# text (class w) wraps with room for a few words a line instead of one.
_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1200px;color:#222;line-height:1.4;padding:0 1em}
h1{margin-bottom:0.1em} h2{border-bottom:1px solid #ccc;padding-bottom:0.2em;margin-top:1.6em}
table{border-collapse:collapse;font-size:0.85em;margin:0.6em 0;display:block;overflow-x:auto}
th,td{border:1px solid #ddd;padding:3px 6px;text-align:left}
td{white-space:nowrap} th{background:#f3f3f3;vertical-align:bottom} .n{text-align:right}
td.w{white-space:normal;min-width:13em}
figure{margin:1em 0} figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:0.9em;color:#555} .note{background:#fff8e1;padding:0.5em 0.8em;
border-left:4px solid #f0b400;font-size:0.9em} .meta{color:#666;font-size:0.9em}
ol.fn{font-size:0.85em;color:#444;margin-top:0.2em}
"""

#: Text longer than this (characters) wraps in its cell (class w).
_WRAP = 24


def fmt_number(value: float, spec: str) -> str:
    """``value`` formatted with ``spec`` (a format spec: ``".3f"``, ``".4g"``), never as a
    negative zero (``-0.000`` is ``0.000``: a value that rounds to zero has no sign)."""
    s = format(value, spec)
    if s.startswith("-") and float(s) == 0.0:
        s = s[1:]
    return s


def _default_spec(digits: int, style: str) -> object:
    if style == "g":
        return f".{digits}g"
    # Fixed decimals, switching to significant digits for large values (as pandas' did).
    return lambda v: fmt_number(v, f".{digits}g" if abs(v) >= 1e4 else f".{digits}f")


def _cell(value: object, spec: object) -> str:
    if value is None or (isinstance(value, float | np.floating) and np.isnan(value)):
        return ""
    if isinstance(value, bool | np.bool_):
        return str(bool(value))
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return spec(float(value)) if callable(spec) else fmt_number(float(value), str(spec))
    return str(value)


def _breakable(header: str) -> str:
    """An (escaped) header that may break before a ``_suffix`` of two or more characters
    (``v_T<wbr>_lo90``; never inside a symbol like ``v_T``), so that a long header wraps
    instead of widening its column; ``<wbr>`` adds no text (innerText is unchanged)."""
    return re.sub(r"_(?=[A-Za-z0-9]{2,})", "<wbr>_", header)


def html_table(df: pd.DataFrame | None, digits: int = 3, drop: tuple[str, ...] = (),
               formats: Mapping[str, object] | None = None,
               headers: Mapping[str, str] | None = None, style: str = "f") -> str:
    """An HTML table of ``df`` (index left out): floats with ``digits`` decimals (``style``
    ``"f"``; ``"g"``: significant digits), per column a format spec or a function of the float
    in ``formats``, never a negative zero; NaN as an empty cell; ``headers``: the shown name
    of a column (a column not named keeps its own). Text columns are left-aligned and long
    text wraps. An empty table is ``(none)``."""
    if df is None or len(df) == 0:
        return "<p class='meta'>(none)</p>"
    d = df.drop(columns=[c for c in drop if c in df.columns])
    formats, headers = formats or {}, headers or {}
    e = html.escape
    default = _default_spec(digits, style)
    classes = []
    for c in d.columns:
        col = d[c]
        numeric = pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col)
        if numeric:
            classes.append(" class='n'")
            continue
        longest = max((len(str(v)) for v in col if isinstance(v, str)), default=0)
        classes.append(" class='w'" if longest > _WRAP else "")
    head = "".join(f"<th{k}>{_breakable(e(str(headers.get(c, c))))}</th>"
                   for c, k in zip(d.columns, classes, strict=True))
    rows = []
    for values in d.itertuples(index=False, name=None):
        cells = "".join(f"<td{k}>{e(_cell(v, formats.get(c, default)))}</td>"
                        for c, k, v in zip(d.columns, classes, values, strict=True))
        rows.append(f"<tr>{cells}</tr>")
    return (f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>")


def _table(df: pd.DataFrame | None, digits: int = 3, drop: tuple[str, ...] = (),
           formats: Mapping[str, object] | None = None,
           headers: Mapping[str, str] | None = None) -> str:
    return html_table(df, digits, drop, formats, headers)


# -- what each table shows: headers with units, column order, formats --------------------------
_S = ".3f"          # times and durations (s): ms, finer than a frame
_MS2 = "m/s\N{SUPERSCRIPT TWO}"

#: Phase runs (tables/phase_runs.csv): the run, then start, end and duration each with its
#: bounds, then the frames behind the bounds.
_RUN_ORDER = ("run", "phase", "occurrence", "n_frames", "start", "start_lo", "start_hi", "end",
              "end_lo", "end_hi", "duration", "duration_lo", "duration_hi", "start_unseen",
              "start_unclear", "end_unseen", "end_unclear")
_RUN_HEADERS = {"n_frames": "frames", "start": "start (s)", "start_lo": "start lo (s)",
                "start_hi": "start hi (s)", "end": "end (s)", "end_lo": "end lo (s)",
                "end_hi": "end hi (s)", "duration": "duration (s)",
                "duration_lo": "duration lo (s)", "duration_hi": "duration hi (s)",
                "start_unseen": "start unseen (frames)", "start_unclear": "start unclear (frames)",
                "end_unseen": "end unseen (frames)", "end_unclear": "end unclear (frames)",
                "truth_start": "truth start (s)", "truth_duration": "truth duration (s)",
                "start_inside": "start inside", "duration_inside": "duration inside"}
_RUN_FORMATS = {c: _S for c in ("start", "start_lo", "start_hi", "end", "end_lo", "end_hi",
                                "duration", "duration_lo", "duration_hi", "truth_start",
                                "truth_duration")}
_SEGMENT_HEADERS = {"start": "start (s)", "end": "end (s)", "first_frame": "first frame",
                    "last_frame": "last frame", "n_frames": "frames", "duration": "duration (s)"}
_VT_HEADERS = {"n_frames": "frames", "duration": "duration (s)",
               "v_T_median": "v_T median (m/s)", "v_T_p05": "v_T p05 (m/s)",
               "v_T_p95": "v_T p95 (m/s)", "v_T_lo90": "v_T lo90 (m/s)",
               "v_T_hi90": "v_T hi90 (m/s)", "slope": f"slope ({_MS2})",
               "slope_se": f"slope se ({_MS2})", "slope_ref": f"slope ref ({_MS2})",
               "slope_z": "slope z"}
_VT_FORMATS = {"duration": _S, "n_eff": ".1f", "slope_z": ".2f"}
_DECAY_HEADERS = {"n_frames": "frames", "duration": "duration (s)", "v0": "v0 (m/s)",
                  "slope": f"slope ({_MS2})", "slope_lo90": f"slope lo90 ({_MS2})",
                  "slope_hi90": f"slope hi90 ({_MS2})", "slope_se": f"slope se ({_MS2})",
                  "curvature_p": "curvature p", "max_deviation": "max deviation (m/s)",
                  "slope_ref": f"slope ref ({_MS2})"}
_DECAY_FORMATS = {"duration": _S, "n_eff": ".1f", "curvature_p": ".3f"}
_STATS_ORDER = ("component", "method")
_STATS_HEADERS = {**{c: f"{c.replace('_', ' ')} (m/s)" for c in
                     ("mean", "median", "q1", "q3", "iqr", "whisker_lo", "whisker_hi")},
                  "n_outliers": "outliers"}
_ERROR_HEADERS = {"mean_abs": "mean |error|", "max_abs": "max |error|",
                  "rms_relative": "rms relative"}
_CAL_FORMATS = {"fx (px)": ".2f", "fy (px)": ".2f", "cx (px)": ".2f", "cy (px)": ".2f",
                "k1": ".4f", "rms (px)": ".2f", "survey rms (px)": ".2f",
                "centre x (m)": ".3f", "centre y (m)": ".3f", "centre z (m)": ".3f",
                "rotation sd (deg)": ".3f", "translation sd (mm)": ".2f"}
_SYNC_HEADERS = {"offset_frames": "offset (frames)", "insertion_frame": "insertion frame",
                 "n_frames": "frames", "dropped_after": "dropped (frames)",
                 "duplicated": "duplicated (frames)"}


def _ordered(df: pd.DataFrame, first: tuple[str, ...]) -> pd.DataFrame:
    """``df`` with the columns of ``first`` that it has leading, in that order."""
    lead = [c for c in first if c in df.columns]
    return df[lead + [c for c in df.columns if c not in lead]]


def _with_unit(errors: pd.DataFrame) -> pd.DataFrame:
    """The errors-against-truth table with each row's unit beside its quantity (m for
    positions, m/s for velocities and v_T)."""
    unit = errors["quantity"].map(lambda q: "m" if q in ("x", "y", "z") else "m/s")
    at = list(errors.columns).index("quantity") + 1
    return errors.copy().assign(**{"unit": unit})[
        [*errors.columns[:at], "unit", *errors.columns[at:]]]


def _totals(durations: dict) -> tuple[pd.DataFrame, str]:
    """The totals of :func:`fbtrack.analysis.phases.phase_durations` as one row per phase
    (duration and first start, each with its bounds where there are any, and the runs), and
    the flight's total and re-flaming count as a sentence."""
    nan = float("nan")
    rows = [{"phase": p, "duration": durations.get(p, nan),
             "duration_lo": durations.get(f"{p}_lo", nan),
             "duration_hi": durations.get(f"{p}_hi", nan),
             "runs": durations.get(f"n_{p}_runs"),
             "first start": durations.get(f"{p}_start", nan),
             "first start_lo": durations.get(f"{p}_start_lo", nan),
             "first start_hi": durations.get(f"{p}_start_hi", nan)} for p in PHASES]
    df = pd.DataFrame(rows)
    df = df[[c for c in df.columns if c in ("phase", "duration", "runs")
             or df[c].notna().any()]]
    total = durations.get("total", nan)
    return df, (f"Total {fmt_number(total, _S)} s; re-flaming runs: "
                f"{int(durations.get('n_reflaming', 0))}.")


_TOTAL_HEADERS = {"duration": "duration (s)", "duration_lo": "duration lo (s)",
                  "duration_hi": "duration hi (s)", "first start": "first start (s)",
                  "first start_lo": "first start lo (s)",
                  "first start_hi": "first start hi (s)"}


def _totals_html(durations: dict) -> str:
    df, sentence = _totals(durations)
    return (_table(df, formats={c: _S for c in df.columns if c not in ("phase", "runs")},
                   headers=_TOTAL_HEADERS) + f"<p class='meta'>{html.escape(sentence)}</p>")


def _samples_html(samples: pd.DataFrame) -> str:
    """Table 1 as two tables that each fit the page: the sample's own columns (the sample
    file's, in the paper's units; 4 significant digits) and, by its ID, the measured ones."""
    from fbtrack.analysis.sample_table import MEASURED_COLUMNS

    measured = [c for c in samples.columns if c in MEASURED_COLUMNS]
    own = [c for c in samples.columns if c not in MEASURED_COLUMNS]
    formats: dict[str, object] = {c: _S for c in measured if c.endswith("(s)")}
    formats |= {c: ".3f" for c in measured if c.endswith("(m/s)")}
    formats |= {"re-flaming": ".0f", "dv_T/dt glowing (m/s2)": ".4f"}
    headers = {"re-flaming": "re-flaming (runs)", "dv_T/dt glowing (m/s2)":
               f"dv_T/dt glowing ({_MS2})"}
    parts = ["<h3>The sample</h3>", html_table(samples[own], 4, style="g")]
    if measured:
        key = ["ID"] if "ID" in samples.columns else []
        parts += ["<h3>Measured</h3>",
                  _table(samples[key + measured], formats=formats, headers=headers)]
    return "\n".join(parts)


def _img(path: Path, caption: str) -> str:
    b64 = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f"<figure><img alt='{html.escape(caption)}' src='data:image/png;base64,{b64}'>"
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def render_html(data: ReportData, figures: dict[str, Path]) -> str:
    """The report page (one string, figures embedded)."""
    exp = data.experiment
    e = html.escape
    traj = data.trajectory
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>fbtrack report: "
             f"{e(exp.name)}</title><style>{_CSS}</style></head><body>",
             f"<h1>fbtrack report: {e(exp.name)}</h1>",
             f"<p class='meta'>Experiment file {e(str(exp.path))}; generated "
             f"{datetime.now(UTC).isoformat(timespec='seconds')}. Time is seconds since "
             "insertion (hatch closure); positions in the tunnel frame (origin at the centre of "
             "the screen, z up).</p>"]
    for note in data.notes:
        parts.append(f"<p class='note'>{e(note)}</p>")

    t = traj["time"].to_numpy(float)
    vt = traj["v_T"].to_numpy(float)
    summary = [{"quantity": "frames in trajectory", "value": len(traj)},
               {"quantity": "time span (s)", "value": f"{t[0]:.2f} to {t[-1]:.2f}"},
               {"quantity": "baseline frames with a 3D point",
                "value": int(np.isfinite(data.baseline["x"]).sum())},
               {"quantity": "frames seen by both side views",
                "value": int(data.baseline["both_sides"].sum())}]
    if np.isfinite(vt).any():
        summary.append({"quantity": "median v_T (m/s) [median 90 % interval]",
                        "value": f"{np.nanmedian(vt):.3f} [{np.nanmedian(traj['v_T_lo90']):.3f},"
                                 f" {np.nanmedian(traj['v_T_hi90']):.3f}]"})
    gs = traj.attrs.get("globals_summary")
    parts += ["<h2>Summary</h2>", _table(pd.DataFrame(summary))]
    if gs:
        parts.append(f"<p class='meta'>Global parameters: {e(json.dumps(gs))}</p>")

    if data.errors is not None:
        parts += ["<h2>Baseline vs estimator against truth</h2>",
                  "<p>Errors (estimate minus truth) in m and m/s; <code>coverage90</code> is "
                  "the fraction of frames whose truth lies inside the estimator's 90 % "
                  "interval (calibrated: about 0.9). The baseline is the paper's method on the "
                  "same detections.</p>", _table(_with_unit(data.errors), 4,
                                                 formats={"coverage90": ".3f",
                                                          "rms_relative": ".4f"},
                                                 headers=_ERROR_HEADERS)]

    parts += ["<h2>Figures</h2>"] + [_img(p, c) for c, p in figures.items()]

    parts += ["<h2>Visibility segments</h2>",
              "<p>A segment (the paper's rule) runs from the first to the last frame seen by "
              "both side views; runs seen by one side view only, or none, between them.</p>",
              _table(data.segments, formats={c: _S for c in ("start", "end", "duration")},
                     headers=_SEGMENT_HEADERS)]
    parts += ["<h2>Combustion phases</h2>",
              "<p>Each run's start and end (s) with bounds <code>(lo, hi]</code>: the change "
              "lies after the last frame clearly in the old phase and at or before the first "
              "clearly in the new one (seen by a camera, its score out of the classifier's "
              "hysteresis band), widened by the classifier's time resolution; "
              "<i>unseen</i> counts the frames inside no camera saw (the change is "
              "anywhere in such a gap), <i>unclear</i> those seen but ambiguous. "
              "Durations' bounds follow; the record's first and last instants are fixed. "
              "These are bounds by the classifier's own evidence, not probability "
              "intervals.</p>",
              _table(_ordered(data.phase_runs, _RUN_ORDER), formats=_RUN_FORMATS,
                     headers=_RUN_HEADERS),
              "<h3>Totals</h3>", _totals_html(data.durations)]
    if data.truth_runs is not None:
        parts += ["<h3>Truth</h3>", _totals_html(phase_durations(data.truth_runs))]
        if "start_lo" in data.phase_runs and len(data.phase_runs):
            vs = bounds_against_truth(data.phase_runs, data.truth_runs)
            cols = ["phase", "occurrence", "start_lo", "start_hi", "truth_start",
                    "start_inside", "duration_lo", "duration_hi", "truth_duration",
                    "duration_inside"]
            parts += ["<h3>Bounds against truth</h3>",
                      _table(vs[cols], formats=_RUN_FORMATS, headers=_RUN_HEADERS)]
    parts += ["<h3>Transitions</h3>",
              _table(data.transitions, formats={"time": _S},
                     headers={"time": "time (s)", "from_phase": "from", "to_phase": "to",
                              "reflaming": "re-flaming"})]
    parts += ["<h2>Terminal velocity per phase</h2>",
              f"<p>Median v_T over each phase's frames, the spread of v_T within the phase (5 to "
              f"95 %), the median per-frame 90 % bounds, and the least-squares slope of v_T(t) "
              f"with its standard error (corrected for autocorrelation) against the "
              f"Tarifa/Albini burning law's {ALBINI_SLOPE:.3f} m/s<sup>2</sup>.</p>",
              _table(data.vt_by_phase, 4, formats=_VT_FORMATS, headers=_VT_HEADERS)]
    if data.spotting is not None:
        sp = data.spotting
        parts += ["<h2>Spotting</h2>",
                  f"<p>From the measured v_T(t) and burnout: the viable fall height (the "
                  f"height a brand falls before it burns out, from each moment), the "
                  f"burnout-limited travel distance in the wind {e(str(sp.wind))}, and the "
                  f"linear-decay comparison with Tarifa/Albini's {ALBINI_SLOPE:.3f} "
                  f"m/s<sup>2</sup>, with 90 % intervals from the fit's v_T posterior.</p>",
                  _table(sp.table, 4, headers={"release_height": "release height (m)"}),
                  "<h3>Linear decay by phase</h3>",
                  _table(sp.decay, 4, formats=_DECAY_FORMATS, headers=_DECAY_HEADERS)]
        parts += [f"<p class='note'>{e(n)}</p>" for n in sp.notes]
    parts += ["<h2>Velocity statistics</h2>",
              "<p class='meta'>Box-plot numbers of the per-frame velocities (m/s) of the "
              "estimate and the baseline.</p>",
              _table(_ordered(data.velocity_stats, _STATS_ORDER), 3, drop=("outliers",),
                     headers=_STATS_HEADERS)]
    if data.samples is not None:
        parts += ["<h2>Sample (Table 1) with measured columns</h2>",
                  _samples_html(data.samples)]
    parts += ["<h2>Calibration</h2>", _table(data.calibration, 4, formats=_CAL_FORMATS)]
    if "rms (px)" not in data.calibration:
        parts.append("<p class='meta'>calibration.json gives no reprojection RMS (a "
                     "calibration not fitted to board images, e.g. taken from a rig "
                     "description): no rms column.</p>")
    if data.sync is not None:
        rows = []
        for cam, c in data.sync.get("cameras", {}).items():
            rows.append({"camera": cam, **{k: (len(v) if isinstance(v, list) else v)
                                           for k, v in c.items()
                                           if isinstance(v, int | float | str | list)}})
        parts += ["<h2>Synchronisation</h2>",
                  f"<p class='meta'>reference camera {e(str(data.sync.get('reference', '')))}, "
                  f"residual {e(str(data.sync.get('residual_frames', '')))} frames</p>",
                  _table(pd.DataFrame(rows), headers=_SYNC_HEADERS)]
    parts.append("</body></html>")
    return "\n".join(parts)


def make_report(experiment: str | Path | Experiment) -> Path:
    """Write ``results/report.html`` (with ``results/figures/`` and ``results/tables/``) for an
    experiment; returns the page's path. Missing inputs raise InputError naming the file and the
    command that makes it."""
    data = collect(experiment)
    res = data.experiment.results_dir
    figures = _figures(data, res / "figures")
    _write_tables(data, res / "tables")
    page = render_html(data, figures)
    return atomic_write_text(res / "report.html", page)
