"""Trajectory figures: 2D per view (the paper's Fig. 5), 3D in one-second segments (Fig. 6), and
position errors of the baseline and the estimator against truth.

Colour is time since insertion (red at the start, blue at the end). In the 2D views, dashed
coloured lines mark frames seen by both side views (the paper's segments, numbered at their
start) and solid black lines frames seen by one side view only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.collections import LineCollection
from matplotlib.ticker import MaxNLocator

from fbtrack.analysis.segments import label_segments, time_segments
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.plots.style import (
    METHOD_COLOURS,
    add_time_colourbar,
    new_figure,
    no_data,
    save_figure,
    time_colours,
    time_norm,
    tunnel_outline,
)

#: Per-view columns (horizontal, vertical) of a baseline table, with fallbacks to the 3D path.
VIEW_COLUMNS = {"left": (("y_left", "z_left"), ("y", "z")),
                "front": (("x_front", "z_front"), ("x", "z")),
                "top": (("x_top", "y_top"), ("x", "y"))}


def _pieces(t: np.ndarray, a: np.ndarray, b: np.ndarray, max_step: float) -> tuple[np.ndarray,
                                                                                  np.ndarray]:
    """Line pieces (K, 2, 2) between consecutive finite points closer than ``max_step`` in time,
    and the index (K,) of each piece's first point."""
    p = np.c_[a, b]
    ok = np.all(np.isfinite(p), axis=1)
    join = ok[:-1] & ok[1:] & (np.diff(t) <= max_step)
    idx = np.flatnonzero(join)
    return np.stack([p[idx], p[idx + 1]], axis=1), idx


def _dash_mask(pieces: np.ndarray, dash: float) -> np.ndarray:
    """Which pieces (K,) to draw so that a chain of short pieces reads as a dashed line with
    dashes of ``dash`` (axis units) of path length: a real dash pattern coloured piece by piece,
    which LineCollection's own per-piece dashes cannot give for frame-length pieces."""
    if len(pieces) == 0 or dash <= 0:
        return np.ones(len(pieces), bool)
    lengths = np.linalg.norm(pieces[:, 1] - pieces[:, 0], axis=1)
    mid = np.cumsum(lengths) - 0.5 * lengths
    return (np.floor(mid / dash) % 2) == 0


def _view_xy(table: pd.DataFrame, view: str) -> tuple[np.ndarray, np.ndarray]:
    for cols in VIEW_COLUMNS[view]:
        if all(c in table for c in cols):
            a, b = (table[c].to_numpy(float) for c in cols)
            if np.isfinite(a).any():
                return a, b
    n = len(table)
    return np.full(n, np.nan), np.full(n, np.nan)


def _draw_view(ax, table: pd.DataFrame, view: str, both: np.ndarray, norm, tunnel: Tunnel,
               z_max: float, label_segments_at_start: bool = True) -> None:
    t = table["time"].to_numpy(float)
    a, b = _view_xy(table, view)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    tunnel_outline(ax, tunnel, "top" if view == "top" else view, z_max=z_max)
    pieces, idx = _pieces(t, a, b, 1.5 * dt)
    if len(pieces) == 0:
        no_data(ax, f"no {view}-view positions")
        return
    pair_both = both[idx] & both[idx + 1]
    span = max(np.nanmax(b) - np.nanmin(b), np.nanmax(a) - np.nanmin(a), z_max)
    col = pair_both
    draw = _dash_mask(pieces[col], 0.012 * span)
    ax.add_collection(LineCollection(pieces[col][draw],
                                     colors=time_colours(t[idx[col]][draw], norm),
                                     linewidths=1.6, zorder=3))
    ax.add_collection(LineCollection(pieces[~col], colors="black", linewidths=1.1, zorder=2,
                                     label="one side view only"))
    if label_segments_at_start:
        seg = label_segments(both)
        for k in np.unique(seg[seg >= 0]):
            i = int(np.flatnonzero(seg == k)[0])
            if np.isfinite(a[i]) and np.isfinite(b[i]):
                ax.annotate(str(k + 1), (a[i], b[i]), xytext=(3, 3), textcoords="offset points",
                            fontsize=7, color="0.15", zorder=4)
    ax.autoscale_view()


def plot_views_2d(table: pd.DataFrame, tunnel: Tunnel, path: str | Path,
                  views: tuple[str, ...] = ("left", "front"), z_max: float | None = None,
                  title: str | None = None, pdf: bool = False) -> Path:
    """The paper's Fig. 5: the path in each view's own coordinates, inside the tunnel outline.

    ``table``: a :func:`fbtrack.baseline.reconstruct_baseline` table (per-view columns
    ``y_left, z_left, x_front, z_front, x_top, y_top`` and ``both_sides``) or any table with
    ``time, x, y, z`` (then ``both_sides`` defaults to frames with a finite position).
    Returns the PNG path.
    """
    t = table["time"].to_numpy(float)
    if "both_sides" in table:
        both = table["both_sides"].to_numpy(bool)
    else:
        both = np.all(np.isfinite(table[["x", "y", "z"]].to_numpy(float)), axis=1)
    norm = time_norm(t)
    if z_max is None:
        zs = [table[c].to_numpy(float) for c in ("z", "z_front", "z_left") if c in table]
        zmax_data = max((np.nanmax(z) for z in zs if np.isfinite(z).any()), default=2.0)
        z_max = min(tunnel.length, max(2.2, float(zmax_data) + 0.1))
    fig = new_figure(3.4 * len(views) + 1.2, 5.2)
    axes = fig.subplots(1, len(views), squeeze=False)[0]
    for ax, view in zip(axes, views, strict=True):
        _draw_view(ax, table, view, both, norm, tunnel, z_max)
        ax.set_title(f"{view} view")
    handles = [
        axes[0].plot([], [], ls="--", color="tab:red", label="both side views (by time)")[0],
        axes[0].plot([], [], ls="-", color="black", label="one side view only")[0],
    ]
    axes[0].legend(handles=handles, loc="upper left")
    add_time_colourbar(fig, list(axes), norm)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path, pdf)


def plot_trajectory_3d(table: pd.DataFrame, tunnel: Tunnel, path: str | Path,
                       period: float = 1.0, z_max: float | None = None,
                       title: str | None = None, pdf: bool = False) -> Path:
    """The paper's Fig. 6: the 3D path cut into segments of ``period`` s, dashed, coloured by
    time and numbered at their start, inside the tunnel's corner edges. ``table``: ``time, x,
    y, z`` (m). Returns the PNG path."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    t = table["time"].to_numpy(float)
    p = table[["x", "y", "z"]].to_numpy(float)
    fig = new_figure(6.5, 6.0)
    ax = fig.add_subplot(projection="3d")
    ok = np.all(np.isfinite(p), axis=1)
    zmax = z_max if z_max is not None else (
        min(tunnel.length, max(2.2, float(np.nanmax(p[ok, 2])) + 0.1)) if ok.any() else 2.2)
    for sx, sy in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
        zz = np.array([0.0, zmax])
        h = tunnel.half_width(zz)
        ax.plot(sx * h, sy * h, zz, color="0.6", lw=0.8)
    for zz in (0.0, zmax):
        h = float(tunnel.half_width(zz))
        ax.plot([-h, h, h, -h, -h], [-h, -h, h, h, -h], [zz] * 5, color="0.6", lw=0.8)
    if ok.sum() >= 2:
        norm = time_norm(t[ok])
        dt = float(np.median(np.diff(t)))
        seg = time_segments(t, period, t0=float(np.nanmin(t)))
        join = ok[:-1] & ok[1:] & (np.diff(t) <= 1.5 * dt)
        idx = np.flatnonzero(join)
        pieces = np.stack([p[idx], p[idx + 1]], axis=1)
        span = max(float(np.nanmax(np.ptp(p[ok], axis=0))), zmax)
        draw = _dash_mask(pieces, 0.012 * span)
        ax.add_collection3d(Line3DCollection(pieces[draw], colors=time_colours(t[idx[draw]],
                                                                                norm),
                                             linewidths=1.5))
        firsts = [int(np.flatnonzero((seg == k) & ok)[0]) for k in np.unique(seg[ok])]
        step = max(1, int(np.ceil(len(firsts) / 25)))
        for n, i in enumerate(firsts):
            if n % step == 0:
                ax.text(p[i, 0], p[i, 1], p[i, 2], str(seg[i] + 1), fontsize=8, color="0.15")
        add_time_colourbar(fig, ax, norm)
        h = float(tunnel.half_width(zmax))
        ax.set_xlim(-h, h)
        ax.set_ylim(-h, h)
        ax.set_zlim(0, zmax)
    else:
        ax.text2D(0.5, 0.5, "no 3D positions", transform=ax.transAxes, ha="center")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    # The horizontal axes are short beside z (box aspect 1:1:2): a few ticks each, or their
    # labels run into one another.
    ax.xaxis.set_major_locator(MaxNLocator(4))
    ax.yaxis.set_major_locator(MaxNLocator(4))
    ax.zaxis.labelpad = 8       # clear of the z tick labels
    ax.set_box_aspect((1, 1, 2), zoom=0.95)     # room below for the x label
    ax.set_title(title or f"3D trajectory, {period:g} s segments")
    return save_figure(fig, path, pdf)


def _sig(value: float, digits: int = 3) -> str:
    """``value`` to ``digits`` significant digits, in fixed notation (24.8, 3.02, 0.0301)."""
    if not np.isfinite(value) or value == 0:
        return f"{value:g}"
    decimals = max(0, digits - 1 - int(np.floor(np.log10(abs(value)))))
    return f"{value:.{decimals}f}"


def _matched_errors(table: pd.DataFrame, truth: pd.DataFrame, q: str,
                    tolerance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None,
                                               np.ndarray | None]:
    """(time, error, lo error, hi error) of column ``q`` of ``table`` against the nearest truth
    row within ``tolerance`` s."""
    from fbtrack.baseline import match_truth

    m = match_truth(table[[c for c in table.columns
                           if c == "time" or c.startswith(q)]], truth[["time", q]], tolerance)
    err = m[q].to_numpy(float) - m[f"{q}_truth"].to_numpy(float)
    lo = hi = None
    if f"{q}_lo90" in m and f"{q}_hi90" in m:
        lo = m[f"{q}_lo90"].to_numpy(float) - m[f"{q}_truth"].to_numpy(float)
        hi = m[f"{q}_hi90"].to_numpy(float) - m[f"{q}_truth"].to_numpy(float)
    return m["time"].to_numpy(float), err, lo, hi


def plot_position_errors(truth: pd.DataFrame, path: str | Path,
                         estimate: pd.DataFrame | None = None,
                         baseline: pd.DataFrame | None = None,
                         quantities: tuple[str, ...] = ("x", "y", "z"),
                         pdf: bool = False) -> Path:
    """Baseline vs estimator: error against truth over time per axis (mm for positions, mm/s
    for velocities: errors of a few hundredths of a m/s read as tens of mm/s, not "0.0 m/s"),
    the estimator's 90 % band as an error band, RMS in the legend (3 significant digits).

    ``truth``: ``time`` plus the quantities; ``estimate``: a ``trajectory.csv`` table;
    ``baseline``: a :func:`fbtrack.baseline.reconstruct_baseline` table.
    """
    tt = truth["time"].to_numpy(float)
    tol = 0.5 * float(np.median(np.diff(tt))) if len(tt) > 1 else 1e-3
    fig = new_figure(8.0, 1.9 * len(quantities) + 0.6)
    axes = fig.subplots(len(quantities), 1, sharex=True, squeeze=False)[:, 0]
    for ax, q in zip(axes, quantities, strict=True):
        scale, unit = (1e3, "mm") if q in ("x", "y", "z") else (1e3, "mm/s")
        for name, table in (("baseline", baseline), ("estimate", estimate)):
            if table is None or q not in table:
                continue
            t, err, lo, hi = _matched_errors(table, truth, q, tol)
            ok = np.isfinite(err)
            if not ok.any():
                continue
            rms = float(np.sqrt(np.mean(err[ok] ** 2))) * scale
            colour = METHOD_COLOURS[name]
            if name == "baseline":
                ax.plot(t, err * scale, ".", ms=2.0, color=colour,
                        label=f"baseline (paper), RMS {_sig(rms)} {unit}")
            else:
                if lo is not None and np.isfinite(lo).any():
                    ax.fill_between(t, lo * scale, hi * scale, color=colour, alpha=0.25, lw=0,
                                    label="estimator 90 % interval")
                ax.plot(t, err * scale, "-", color=colour, lw=1.0,
                        label=f"estimator, RMS {_sig(rms)} {unit}")
        ax.axhline(0.0, color="black", lw=0.6)
        ax.set_ylabel(f"{q} error ({unit})")
        if ax.get_legend_handles_labels()[0]:
            # Above the panel, not on it: inside, it covered the errors and the tick labels.
            ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncols=3, frameon=False,
                      borderaxespad=0.1)
        else:
            no_data(ax)
    axes[-1].set_xlabel("time since insertion (s)")
    fig.suptitle("Error against truth: baseline (paper's method) vs estimator")
    return save_figure(fig, path, pdf)
