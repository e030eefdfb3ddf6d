"""Figures of a fit of any rig (no tunnel, no videos): position components with their 90 %
bands, and the reprojection residuals of each camera (whatever its name)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.artist import Artist
from matplotlib.patches import Patch

from fbtrack.plots.style import COMPONENT_COLOURS, new_figure, no_data, save_figure


def plot_position_components(trajectory: pd.DataFrame, path: str | Path,
                             title: str | None = None) -> Path:
    """x, y, z (m) over time: the median with its 90 % band (``<name>_lo90``, ``_hi90`` of a
    ``trajectory.csv`` table), in the calibration's frame, each panel stating the band's
    median and largest width (mm). Returns the PNG path."""
    fig = new_figure(8.0, 5.7)
    axes = fig.subplots(3, 1, sharex=True)
    t = trajectory["time"].to_numpy(float)
    for ax, c in zip(axes, "xyz", strict=True):
        if c not in trajectory:
            no_data(ax)
            continue
        colour = COMPONENT_COLOURS[c]
        lo, hi = f"{c}_lo90", f"{c}_hi90"
        if lo in trajectory:
            ax.fill_between(t, trajectory[lo], trajectory[hi], color=colour, alpha=0.25, lw=0,
                            label="90 % interval")
            # Millimetre bands on a metre path are thinner than the line: their width in words.
            width = 1e3 * (trajectory[hi] - trajectory[lo]).to_numpy(float)
            if np.isfinite(width).any():   # a handle-less legend: placed off the line
                said = (f"90 % band {np.nanmedian(width):.2g} mm wide (median), "
                        f"{np.nanmax(width):.2g} mm at most")
                ax.add_artist(ax.legend([Patch(alpha=0.0)], [said], loc="best", fontsize=8,
                                        handlelength=0, handletextpad=0, framealpha=0.8))
        ax.plot(t, trajectory[c], color=colour, lw=1.1, label="estimate (median)")
        ax.set_ylabel(f"{c} (m)")
    axes[-1].set_xlabel("time (s)")
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=2)
    fig.suptitle(title or "Position components")
    return save_figure(fig, path)


def plot_residuals_by_camera(residuals: pd.DataFrame, path: str | Path,
                             sigma: dict[str, float] | None = None) -> Path:
    """Reprojection residuals ``du, dv`` (px) of each camera over time (outliers as crosses,
    named in the legend when there are any), with the camera's fitted (or assumed) pixel sigma
    as dashed lines at +-1 sigma."""
    cams = list(dict.fromkeys(residuals["camera"])) if len(residuals) else []
    fig = new_figure(8.0, 1.6 * max(len(cams), 1) + 0.6)
    axes = fig.subplots(max(len(cams), 1), 1, sharex=True, squeeze=False)[:, 0]
    if not cams:
        no_data(axes[0])
    for ax, cam in zip(axes, cams, strict=False):
        r = residuals[residuals["camera"] == cam]
        out = r["outlier"].to_numpy(bool) if "outlier" in r else np.zeros(len(r), bool)
        for col, colour in (("du", "tab:blue"), ("dv", "tab:red")):
            ax.plot(r["time"][~out], r[col][~out], ".", ms=2, color=colour, label=col)
            ax.plot(r["time"][out], r[col][out], "x", ms=4, color=colour,
                    label=f"{col} outlier" if out.any() else None)
        s = (sigma or {}).get(cam)
        if s is not None and np.isfinite(s):
            for sign in (-1, 1):
                ax.axhline(sign * s, color="0.4", lw=0.7, ls="--")
        ax.axhline(0.0, color="black", lw=0.5)
        ax.set_ylabel(f"{cam} (px)")
    axes[-1].set_xlabel("time (s)")
    # One legend for every panel: outliers of any camera are named (once).
    named: dict[str, Artist] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            named.setdefault(lab, h)
    order = sorted(named, key=lambda lab: ("outlier" in lab, lab))
    if order:
        fig.legend([named[lab] for lab in order], order, loc="outside lower center",
                   ncols=len(order))
    fig.suptitle("Reprojection residuals per camera (dashed: +-1 pixel sigma)")
    return save_figure(fig, path)
