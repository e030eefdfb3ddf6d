"""Velocity figures: components over time with 90 % bands (the paper's Fig. 7), box plot
(Fig. 8) and velocity-time distributions (Fig. 9)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.analysis.velocity import VELOCITY_COLUMNS, box_stats
from fbtrack.plots.style import COMPONENT_COLOURS, METHOD_COLOURS, new_figure, no_data, save_figure

_LABELS = {"vx": "$v_x$", "vy": "$v_y$", "vz": "$v_z$", "speed": "$|v|$"}


def plot_velocity_components(trajectory: pd.DataFrame, path: str | Path,
                             truth: pd.DataFrame | None = None,
                             baseline: pd.DataFrame | None = None,
                             components: tuple[str, ...] = VELOCITY_COLUMNS,
                             title: str | None = None, pdf: bool = False,
                             xlabel: str = "time since insertion (s)") -> Path:
    """Fig. 7: each velocity component (m/s) over time, the estimate's median with its 90 %
    band (``<name>_lo90``, ``<name>_hi90`` of a ``trajectory.csv`` table), the truth dashed and
    the baseline's finite differences as grey dots when given; ``xlabel`` names the time axis
    (a fit without a tunnel has no insertion). Returns the PNG path."""
    fig = new_figure(8.0, 1.7 * len(components) + 0.6)
    axes = fig.subplots(len(components), 1, sharex=True, squeeze=False)[:, 0]
    t = trajectory["time"].to_numpy(float)
    for ax, c in zip(axes, components, strict=True):
        colour = COMPONENT_COLOURS[c]
        if baseline is not None and c in baseline:
            ax.plot(baseline["time"], baseline[c], ".", ms=1.5, color="0.6",
                    label="baseline (finite differences)", zorder=1)
        if c in trajectory and np.isfinite(trajectory[c].to_numpy(float)).any():
            lo, hi = f"{c}_lo90", f"{c}_hi90"
            if lo in trajectory and np.isfinite(trajectory[lo].to_numpy(float)).any():
                ax.fill_between(t, trajectory[lo], trajectory[hi], color=colour, alpha=0.25,
                                lw=0, label="90 % interval", zorder=2)
            ax.plot(t, trajectory[c], color=colour, lw=1.1, label="estimate (median)", zorder=3)
        else:
            no_data(ax)
        if truth is not None and c in truth:
            ax.plot(truth["time"], truth[c], "--", color=METHOD_COLOURS["truth"], lw=0.9,
                    label="truth", zorder=4)
        ax.set_ylabel(f"{_LABELS.get(c, c)} (m/s)")
        if c != "speed":
            ax.axhline(0.0, color="black", lw=0.5)
        _limit_to_estimate(ax, trajectory, truth, c)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=4)
    axes[-1].set_xlabel(xlabel)
    fig.suptitle(title or "Velocity components")
    return save_figure(fig, path, pdf)


def speed_limit(centres: np.ndarray, times: np.ndarray, share: float = 0.005,
                margin: float = 0.15) -> float | None:
    """The right end (m/s) of a velocity-time figure's speed axis: the fastest bin centre
    ``centres`` (N,) whose time ``times`` (N,) is above ``share`` of the largest (a smoothed
    curve's far tail is not data), plus ``margin`` of that speed and one bin; None without
    any time."""
    c, t = np.asarray(centres, float), np.asarray(times, float)
    ok = np.isfinite(c) & np.isfinite(t)
    if not ok.any() or np.nanmax(t[ok]) <= 0:
        return None
    top = float(np.max(c[ok][t[ok] > share * np.max(t[ok])]))
    width = float(np.min(np.diff(np.unique(c[ok])))) if len(np.unique(c[ok])) > 1 else 0.0
    return top * (1 + margin) + width


def _limit_to_estimate(ax, trajectory: pd.DataFrame, truth: pd.DataFrame | None, c: str) -> None:
    """Y limits from the estimate's 95 % band and the truth, so that the baseline's noisy finite
    differences (often +-1 m/s) do not flatten the estimate; baseline points beyond are cut."""
    vals = [trajectory[k].to_numpy(float) for k in (c, f"{c}_lo95", f"{c}_hi95", f"{c}_lo90",
                                                    f"{c}_hi90") if k in trajectory]
    if truth is not None and c in truth:
        vals.append(truth[c].to_numpy(float))
    v = np.concatenate(vals) if vals else np.array([])
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return
    lo, hi = float(v.min()), float(v.max())
    pad = 0.15 * max(hi - lo, 0.05)
    ax.set_ylim(lo - pad, hi + pad)


def plot_velocity_boxplot(tables: dict[str, pd.DataFrame] | pd.DataFrame, path: str | Path,
                          components: tuple[str, ...] = VELOCITY_COLUMNS,
                          title: str | None = None, pdf: bool = False) -> Path:
    """Fig. 8: box plot of each velocity component (m/s), box 25-75 %, median line, whiskers to
    the most extreme values within 1.5 IQR, outliers as points; numbers from
    :func:`fbtrack.analysis.velocity.box_stats`. ``tables``: one table or several by name
    (e.g. ``{"estimate": ..., "baseline": ...}``), drawn side by side."""
    if isinstance(tables, pd.DataFrame):
        tables = {"": tables}
    fig = new_figure(1.6 + 1.4 * len(components) * max(1, len(tables)) / 1.5, 4.0)
    ax = fig.subplots()
    n = len(tables)
    width = 0.7 / n
    any_data = False
    for j, (name, table) in enumerate(tables.items()):
        stats, positions, colours = [], [], []
        for i, c in enumerate(components):
            if c not in table:
                continue
            s = box_stats(table[c].to_numpy(float))
            if s["n"] == 0:
                continue
            stats.append({"med": s["median"], "q1": s["q1"], "q3": s["q3"],
                          "whislo": s["whisker_lo"], "whishi": s["whisker_hi"],
                          "fliers": s["outliers"], "label": _LABELS.get(c, c)})
            positions.append(i + (j - (n - 1) / 2) * width)
            colours.append(COMPONENT_COLOURS[c])
        if not stats:
            continue
        any_data = True
        art = ax.bxp(stats, positions=positions, widths=width * 0.9, patch_artist=True,
                     showfliers=True, flierprops={"markersize": 2, "alpha": 0.5},
                     medianprops={"color": "tab:orange", "lw": 1.5})
        for patch, colour in zip(art["boxes"], colours, strict=True):
            patch.set_facecolor(colour)
            patch.set_alpha(0.35 if j else 0.55)
            if j:
                patch.set_hatch("//")
        if name:
            art["boxes"][0].set_label(name)
    if not any_data:
        no_data(ax)
    ax.set_xticks(range(len(components)), [_LABELS.get(c, c) for c in components])
    ax.axhline(0.0, color="black", lw=0.5)
    ax.set_ylabel("velocity (m/s)")
    if n > 1 and any_data:
        ax.legend(loc="upper left")
    ax.set_title(title or "Velocity distribution")
    return save_figure(fig, path, pdf)


def plot_velocity_time_distributions(distributions: pd.DataFrame, path: str | Path,
                                     smoothed: bool = True, title: str | None = None,
                                     pdf: bool = False) -> Path:
    """Fig. 9: time spent (s) in each speed bin per run, the mean over runs as a broad grey
    line beneath them (drawn first and light, so that it hides no run); the speed axis from 0
    to a little past the fastest bin with time in it. ``distributions``:
    :func:`fbtrack.analysis.velocity.velocity_time_distributions` output (``run, bin_centre,
    time, time_smoothed, visible_time``)."""
    fig = new_figure(7.0, 4.0)
    ax = fig.subplots()
    col = "time_smoothed" if smoothed else "time"
    if len(distributions) == 0:
        no_data(ax)
    else:
        m = distributions[distributions["run"] == "mean"]
        if len(m) and distributions["run"].nunique() > 2:
            ax.plot(m["bin_centre"], m[col], color="0.55", lw=5.0, alpha=0.45,
                    solid_capstyle="round", label="mean", zorder=1)
        styles = ("-", "--", "-.", ":")
        for k, (run, d) in enumerate(distributions.groupby("run", sort=False)):
            if run == "mean":
                continue
            ax.plot(d["bin_centre"], d[col], lw=1.4, ls=styles[k % len(styles)],
                    color=METHOD_COLOURS.get(str(run)), zorder=2,
                    label=f"{run} ({float(d['visible_time'].iloc[0]):.0f} s)")
        ax.legend(loc="upper right", title="run (time counted)")
        hi = speed_limit(distributions["bin_centre"].to_numpy(float),
                         distributions[col].to_numpy(float))
        if hi is not None:
            ax.set_xlim(0, hi)
    ax.set_xlabel("speed |v| (m/s)")
    ax.set_ylabel("time (s)")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.set_title(title or "Velocity-time distribution (frames seen by both side views)")
    return save_figure(fig, path, pdf)
