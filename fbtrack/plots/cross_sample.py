"""Figures across the samples of a campaign, from :mod:`fbtrack.analysis.cross_sample`'s
tables: the paper's Fig. 9 (velocity-time distributions with their mean), Fig. 10 (phase
durations, start times and the frames' times, re-flaming counted), Fig. 8 (velocity components
per sample), v_T against the sample's mass, size, shape and surface density, the drag
characteristic and v_T in standard air, and the trend of v_T(t) per phase.

Each function takes the tables and an output path, writes a PNG (a PDF beside it with ``pdf``)
and returns the PNG path; drawn on the Agg canvas without pyplot (:mod:`fbtrack.plots.style`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib as mpl
import numpy as np
import pandas as pd

from fbtrack.analysis.cross_sample import (
    PERIODS,
    PREDICTORS,
    CrossSample,
    ExperimentResults,
)
from fbtrack.analysis.phases import PHASES
from fbtrack.analysis.velocity import ALBINI_SLOPE, VELOCITY_COLUMNS
from fbtrack.plots.style import (
    COMPONENT_COLOURS,
    PHASE_COLOURS,
    box_plot,
    new_figure,
    no_data,
    save_figure,
)
from fbtrack.plots.velocity import speed_limit

__all__ = ["plot_cross_sample", "plot_drag_characteristic", "plot_phase_trends",
           "plot_phases_across", "plot_velocity_box_across", "plot_velocity_time_across",
           "plot_vt_against_sample", "plot_vt_time_across"]

#: Panel titles of Fig. 8: the components, and the speed |v| (the velocity's magnitude in the
#: tunnel frame, trajectory.csv's ``speed``; not the terminal velocity v_T).
_LABELS = {"vx": "$v_x$", "vy": "$v_y$", "vz": "$v_z$", "speed": "speed $|v|$"}
#: Smallest text on these figures (pt at the figure's size): legible where the page shrinks
#: a wide figure to its column.
_SMALL = 8
#: Marker per period in the v_T panels.
_PERIOD_STYLE = {"flight": ("o", "black"), "flaming": ("^", PHASE_COLOURS["flaming"]),
                 "glowing": ("s", PHASE_COLOURS["glowing"]),
                 "burnout": ("v", PHASE_COLOURS["burnout"])}


def _colours(names: Sequence[str]) -> dict[str, tuple]:
    cmap = mpl.colormaps["tab10" if len(names) <= 10 else "tab20"]
    return {n: cmap(i % cmap.N) for i, n in enumerate(names)}


def _err(v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(2, N) non-negative error-bar lengths (0 where a bound is missing)."""
    return np.vstack([np.nan_to_num(v - lo, nan=0.0).clip(0),
                      np.nan_to_num(hi - v, nan=0.0).clip(0)])


def plot_velocity_time_across(table: pd.DataFrame, path: str | Path, title: str | None = None,
                              pdf: bool = False) -> Path:
    """Fig. 9 across samples: each sample's smoothed time per speed bin (s against m/s; the
    legend gives its visible and flight time), the mean over samples as a thick black line
    with its 90 % interval shaded; the speed axis to a little past the fastest bin with
    time in it (:func:`fbtrack.plots.velocity.speed_limit`)."""
    fig = new_figure(7.5, 4.5)
    ax = fig.subplots()
    if not len(table):
        no_data(ax)
    else:
        names = [n for n in dict.fromkeys(table["experiment"]) if n != "mean"]
        col = _colours(names)
        for n in names:
            g = table[table["experiment"] == n]
            ax.plot(g["bin_centre (m/s)"], g["time_smoothed (s)"], color=col[n], lw=1.0,
                    label=f"{n} ({g['visible (s)'].iloc[0]:.0f} of "
                          f"{g['flight (s)'].iloc[0]:.0f} s)")
        m = table[table["experiment"] == "mean"]
        if len(m):
            ax.fill_between(m["bin_centre (m/s)"], m["time_smoothed_lo90 (s)"],
                            m["time_smoothed_hi90 (s)"], color="black", alpha=0.12, lw=0,
                            label="mean: 90 % interval")
            ax.plot(m["bin_centre (m/s)"], m["time_smoothed (s)"], color="black", lw=3.0,
                    label="mean over samples")
        ax.legend(fontsize=_SMALL, ncols=2 if len(names) > 6 else 1)
        hi = speed_limit(table["bin_centre (m/s)"].to_numpy(float),
                         table["time_smoothed (s)"].to_numpy(float))
        if hi is not None:
            ax.set_xlim(0, hi)
    ax.set_xlabel("speed |v| (m/s)")
    ax.set_ylabel("time in bin (s)")
    ax.set_title(title or "Velocity-time distributions across samples (Fig. 9)")
    return save_figure(fig, path, pdf)


def _bound_bars(ax, phases: pd.DataFrame, lo_col: str, hi_col: str) -> None:
    """Each sample's bounds as a thin grey bar beside phase ``i``'s box (x = i + 0.36 ...)."""
    for i, p in enumerate(PHASES):
        lo_name, hi_name = lo_col.format(p=p), hi_col.format(p=p)
        if lo_name not in phases or hi_name not in phases:
            continue
        lo, hi = phases[lo_name].to_numpy(float), phases[hi_name].to_numpy(float)
        ok = np.flatnonzero(np.isfinite(lo) & np.isfinite(hi))
        xs = i + 0.36 + 0.1 * np.arange(len(ok)) / max(len(ok), 1)
        ax.vlines(xs, lo[ok], hi[ok], colors="0.35", lw=1.2)


def plot_phases_across(phases: pd.DataFrame, path: str | Path,
                       frame_times: Mapping[str, np.ndarray] | None = None,
                       title: str | None = None, pdf: bool = False) -> Path:
    """Fig. 10 across samples: box plots of each phase's duration per sample and of its first
    start (s since insertion; each sample a dot, its bounds from
    :func:`fbtrack.analysis.phases.phase_run_bounds` a grey bar right of the box where the
    table has them), and of the times of every frame in each phase pooled over samples (the
    paper's quantity; re-flaming frames are its flaming outliers); the re-flaming runs counted
    in the title."""
    n_panels = 3 if frame_times else 2
    fig = new_figure(3.6 * n_panels + 0.4, 4.0)
    axes = fig.subplots(1, n_panels, squeeze=False)[0]
    cols = [PHASE_COLOURS[p] for p in PHASES]
    if not len(phases):
        for ax in axes:
            no_data(ax)
    else:
        box_plot(axes[0], {p: np.nan_to_num(phases[f"{p} (s)"].to_numpy(float)) for p in PHASES},
             cols, PHASES, dots=True)
        _bound_bars(axes[0], phases, "{p}_lo (s)", "{p}_hi (s)")
        axes[0].set_ylabel("duration (s)")
        axes[0].set_title("Phase duration per sample")
        box_plot(axes[1], {p: phases[f"{p} start (s)"].to_numpy(float) for p in PHASES}, cols,
             PHASES, dots=True)
        _bound_bars(axes[1], phases, "{p} start_lo (s)", "{p} start_hi (s)")
        axes[1].set_ylabel("first start (s since insertion)")
        axes[1].set_title("Phase start per sample")
        if frame_times:
            present = [p for p in PHASES if p in frame_times]
            box_plot(axes[2], {p: frame_times[p] for p in present},
                 [PHASE_COLOURS[p] for p in present], present)
            axes[2].set_ylabel("time since insertion (s)")
            axes[2].set_title("Time of frames in each phase")
    n_re = int(phases["re-flaming (runs)"].sum()) if len(phases) else 0
    k = int((phases["re-flaming (runs)"] > 0).sum()) if len(phases) else 0
    fig.suptitle(title or f"Combustion phases across {len(phases)} samples (Fig. 10): "
                          f"{n_re} re-flaming run(s) in {k} sample(s)")
    return save_figure(fig, path, pdf)


def plot_velocity_box_across(box: pd.DataFrame, path: str | Path, title: str | None = None,
                             pdf: bool = False) -> Path:
    """Fig. 8 across samples: one panel per velocity component, one box per sample (25-75 %,
    the median in orange, whiskers to 1.5 IQR, outliers as points; numbers from
    :func:`fbtrack.analysis.cross_sample.velocity_box_table`)."""
    comps = [c for c in VELOCITY_COLUMNS if len(box) and c in set(box["component"])]
    names = list(dict.fromkeys(box["experiment"])) if len(box) else []
    fig = new_figure(max(7.0, 1.2 + 0.45 * len(names) * max(len(comps), 1) / 2), 4.2)
    axes = fig.subplots(1, max(len(comps), 1), squeeze=False)[0]
    if not comps:
        no_data(axes[0])
    for ax, c in zip(axes, comps, strict=False):
        g = box[box["component"] == c]
        stats = []
        for _, r in g.iterrows():
            out = np.array([float(v) for v in str(r["outliers (m/s)"]).split()]) \
                if isinstance(r["outliers (m/s)"], str) and r["outliers (m/s)"] else np.array([])
            stats.append({"med": r["median (m/s)"], "q1": r["q1 (m/s)"], "q3": r["q3 (m/s)"],
                          "whislo": r["whisker_lo (m/s)"], "whishi": r["whisker_hi (m/s)"],
                          "fliers": out, "label": r["experiment"]})
        art = ax.bxp(stats, patch_artist=True, widths=0.6,
                     medianprops={"color": "tab:orange", "lw": 1.5},
                     flierprops={"markersize": 2, "alpha": 0.5})
        for patch in art["boxes"]:
            patch.set_facecolor(COMPONENT_COLOURS[c])
            patch.set_alpha(0.45)
        ax.tick_params(axis="x", labelrotation=30, labelsize=_SMALL)
        ax.set_title(_LABELS.get(c, c))
        ax.set_ylabel("m/s")
    fig.suptitle(title or "Velocity components per sample (Fig. 8)")
    return save_figure(fig, path, pdf)


def plot_vt_against_sample(points: pd.DataFrame, fits: pd.DataFrame, path: str | Path,
                           periods: Sequence[str] = ("flight", "flaming"),
                           title: str | None = None, pdf: bool = False) -> Path:
    """v_T (m/s, with its 90 % interval) against each predictor of the sample, per period,
    with the power-law fit v_T = a x^b (fitted in logs, drawn on linear axes) and its
    exponent's 90 % interval in the legend."""
    fig = new_figure(12.0, 3.8)
    axes = fig.subplots(1, len(PREDICTORS), squeeze=False)[0]
    for ax, (col, (label, _)) in zip(axes, PREDICTORS.items(), strict=True):
        drawn = False
        for period in periods:
            sel = points[points["period"] == period] if len(points) else points
            if not len(sel):
                continue
            marker, colour = _PERIOD_STYLE[period]
            x = sel[col].to_numpy(float)
            v = sel["v_T (m/s)"].to_numpy(float)
            ax.errorbar(x, v, _err(v, sel["v_T_lo90 (m/s)"].to_numpy(float),
                                   sel["v_T_hi90 (m/s)"].to_numpy(float)),
                        fmt=marker, color=colour, ms=4, capsize=2, lw=0.8)
            f = fits[(fits["period"] == period) & (fits["predictor"] == col)] \
                if len(fits) else fits
            lab = period
            if len(f) and np.isfinite(f["exponent"].iloc[0]):
                r = f.iloc[0]
                xx = np.geomspace(np.nanmin(x), np.nanmax(x), 20)
                ax.plot(xx, r["prefactor"] * xx ** r["exponent"], color=colour, lw=0.8, ls="--")
                lab = (f"{period}: b = {r['exponent']:.2f} [{r['exponent_lo90']:.2f}, "
                       f"{r['exponent_hi90']:.2f}]")
            ax.plot([], [], marker, color=colour, label=lab)
            drawn = True
        if not drawn:
            no_data(ax)
            continue
        ax.set_xlabel(label)
        ax.legend(fontsize=_SMALL)
    axes[0].set_ylabel("v_T (m/s)")
    fig.suptitle(title or "Terminal velocity against the sample (90 % intervals)")
    return save_figure(fig, path, pdf)


def plot_drag_characteristic(drag: pd.DataFrame, path: str | Path, title: str | None = None,
                             pdf: bool = False) -> Path:
    """Per sample and period: C_d A / m (m^2/kg) with its 90 % interval, and v_T as measured
    against v_T in standard air (m/s; samples without an environment log are absent from the
    second panel: no correction)."""
    fig = new_figure(10.0, 4.0)
    ax1, ax2 = fig.subplots(1, 2)
    if not len(drag):
        no_data(ax1)
        no_data(ax2)
        return save_figure(fig, path, pdf)
    names = list(dict.fromkeys(drag["experiment"]))
    periods = [p for p in PERIODS if p in set(drag["period"])]
    width = 0.8 / max(len(periods), 1)
    for j, period in enumerate(periods):
        g = drag[drag["period"] == period].set_index("experiment").reindex(names)
        x = np.arange(len(names)) + (j - (len(periods) - 1) / 2) * width
        v = g["CdA/m (m2/kg)"].to_numpy(float)
        marker, colour = _PERIOD_STYLE[period]
        ax1.errorbar(x, v, _err(v, g["CdA/m_lo90 (m2/kg)"].to_numpy(float),
                                g["CdA/m_hi90 (m2/kg)"].to_numpy(float)),
                     fmt=marker, color=colour, ms=4, capsize=2, lw=0.8, label=period)
        s = g["v_T_std (m/s)"].to_numpy(float)
        ok = np.isfinite(s)
        if ok.any():
            m = g["v_T (m/s)"].to_numpy(float)
            ax2.errorbar(m[ok], s[ok], _err(s, g["v_T_std_lo90 (m/s)"].to_numpy(float),
                                            g["v_T_std_hi90 (m/s)"].to_numpy(float))[:, ok],
                         fmt=marker, color=colour, ms=4, capsize=2, lw=0.8, label=period)
    ax1.set_xticks(range(len(names)), names, rotation=30, fontsize=_SMALL + 1)
    ax1.set_ylabel("C_d A / m (m²/kg)")
    ax1.set_title("Drag characteristic, 90 % intervals")
    ax1.legend(fontsize=_SMALL)
    lim = drag[["v_T (m/s)", "v_T_std (m/s)"]].to_numpy(float)
    lim = lim[np.isfinite(lim)]
    if len(lim):
        lo, hi = float(lim.min()) * 0.95, float(lim.max()) * 1.05
        ax2.plot([lo, hi], [lo, hi], color="0.5", lw=0.8, ls=":", label="no change")
        ax2.legend(fontsize=_SMALL)
    else:
        no_data(ax2, "no environment log: no standard-air correction")
    ax2.set_xlabel("v_T in the run's air (m/s)")
    ax2.set_ylabel("v_T in standard air, 1.204 kg/m³ (m/s)")
    ax2.set_title("Standard-air correction")
    fig.suptitle(title or "Drag characteristic and standard air")
    return save_figure(fig, path, pdf)


def plot_phase_trends(trends: pd.DataFrame, comparison: pd.DataFrame, path: str | Path,
                      title: str | None = None, pdf: bool = False) -> Path:
    """Per phase, each sample's dv_T/dt (m/s^2) with its 90 % interval, the weighted mean
    across samples (band: its 90 % interval; the legend gives Cochran's p) and the
    Tarifa/Albini slope."""
    present = [p for p in PHASES if len(trends) and p in set(trends["phase"])]
    fig = new_figure(3.6 * max(len(present), 1) + 0.4, 4.0)
    axes = fig.subplots(1, max(len(present), 1), squeeze=False)[0]
    if not present:
        no_data(axes[0])
    for ax, p in zip(axes, present, strict=False):
        g = trends[trends["phase"] == p]
        y = np.arange(len(g))[::-1]
        s = g["dv_T/dt (m/s2)"].to_numpy(float)
        ax.errorbar(s, y, xerr=_err(s, g["dv_T/dt_lo90 (m/s2)"].to_numpy(float),
                                    g["dv_T/dt_hi90 (m/s2)"].to_numpy(float)),
                    fmt="o", color=PHASE_COLOURS[p], ms=4, capsize=2, lw=0.8)
        ax.set_yticks(y, list(g["experiment"]), fontsize=_SMALL + 1)
        ax.axvline(ALBINI_SLOPE, color="0.3", ls=":", lw=1.0,
                   label=f"Tarifa/Albini {ALBINI_SLOPE:.3f}")
        c = comparison[comparison["phase"] == p] if len(comparison) else comparison
        if len(c):
            r = c.iloc[0]
            ax.axvspan(r["weighted mean_lo90 (m/s2)"], r["weighted mean_hi90 (m/s2)"],
                       color=PHASE_COLOURS[p], alpha=0.15, lw=0)
            ax.axvline(r["weighted mean (m/s2)"], color=PHASE_COLOURS[p], lw=1.2,
                       label=f"weighted mean {r['weighted mean (m/s2)']:.3f} "
                             f"(Q p = {r['p (same trend)']:.2g})")
        ax.set_xlabel("dv_T/dt (m/s²)")
        ax.set_title(p)
        ax.legend(fontsize=_SMALL, loc="lower right")
    fig.suptitle(title or "Linear trend of v_T(t) per phase, 90 % intervals")
    return save_figure(fig, path, pdf)


def plot_vt_time_across(results: Sequence[ExperimentResults], path: str | Path,
                        title: str | None = None, pdf: bool = False) -> Path:
    """v_T(t) of every sample (m/s against s since insertion), its per-frame 90 % band
    shaded."""
    fig = new_figure(8.0, 4.0)
    ax = fig.subplots()
    col = _colours([r.name for r in results])
    drawn = False
    for r in results:
        tr = r.trajectory
        if tr is None or not np.isfinite(tr["v_T"].to_numpy(float)).any():
            continue
        t = tr["time"].to_numpy(float)
        ax.fill_between(t, tr["v_T_lo90"].to_numpy(float), tr["v_T_hi90"].to_numpy(float),
                        color=col[r.name], alpha=0.15, lw=0)
        ax.plot(t, tr["v_T"].to_numpy(float), color=col[r.name], lw=1.0, label=r.name)
        drawn = True
    if drawn:
        ax.legend(fontsize=_SMALL, ncols=2 if len(results) > 6 else 1)
    else:
        no_data(ax)
    ax.set_xlabel("time since insertion (s)")
    ax.set_ylabel("v_T (m/s)")
    ax.set_title(title or "Terminal velocity of every sample, 90 % bands")
    return save_figure(fig, path, pdf)


def plot_cross_sample(cs: CrossSample, folder: str | Path) -> dict[str, Path]:
    """Every cross-sample figure of ``cs`` that has data, into ``folder``; returns caption ->
    PNG path (a figure without data is not drawn: its caption is absent)."""
    folder = Path(folder)
    has_vt = any(r.trajectory is not None and np.isfinite(r.trajectory["v_T"]).any()
                 for r in cs.results)
    figures = (
        ("Velocity-time distributions across samples (paper's Fig. 9)", len(cs.velocity_time),
         lambda: plot_velocity_time_across(cs.velocity_time, folder / "velocity_time_across")),
        ("Combustion phases across samples (Fig. 10)", len(cs.phases),
         lambda: plot_phases_across(cs.phases, folder / "phases_across", cs.phase_times)),
        ("Velocity components per sample (Fig. 8)", len(cs.velocity_box),
         lambda: plot_velocity_box_across(cs.velocity_box, folder / "velocity_box_across")),
        ("v_T against mass, size, aspect ratio and surface density", len(cs.size_points),
         lambda: plot_vt_against_sample(cs.size_points, cs.size_fits,
                                        folder / "vt_vs_sample")),
        ("Drag characteristic C_d A / m and v_T in standard air", len(cs.drag),
         lambda: plot_drag_characteristic(cs.drag, folder / "drag_characteristic")),
        ("Trend of v_T(t) per phase across samples", len(cs.trends),
         lambda: plot_phase_trends(cs.trends, cs.trend_comparison, folder / "vt_trends")),
        ("v_T(t) of every sample", has_vt,
         lambda: plot_vt_time_across(cs.results, folder / "vt_time_across")),
    )
    out = {}
    for caption, has_data, draw in figures:
        if has_data:
            out[caption] = draw()
    return out
