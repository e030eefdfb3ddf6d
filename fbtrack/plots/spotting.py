"""Spotting figure of one flight: v_T(t) with its linear fits and the Tarifa/Albini slope, the
viable fall height H(t) with its band, and the travel distance against the release height."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.analysis.phases import phase_runs
from fbtrack.analysis.spotting import SpottingResult
from fbtrack.plots.phases import shade_phases
from fbtrack.plots.style import METHOD_COLOURS, PHASE_COLOURS, new_figure, save_figure

__all__ = ["plot_spotting"]


def plot_spotting(result: SpottingResult, path: str | Path, title: str | None = None,
                  pdf: bool = False) -> Path:
    """Three panels from :func:`fbtrack.analysis.spotting.spotting_analysis`: (a) v_T (m/s)
    over time, median and 90 % band of the draws, each phase's least-squares line (labelled
    with its verdict) and the Albini slope through the same middle point, burnout marked;
    (b) the viable fall height H(t) (m) with its 90 % band; (c) the travel distance (m) of a
    brand released at each height (m) with its 90 % band, the viable fall height at release and
    the burnout-limited distance. Writes a PNG (and a PDF with ``pdf``); returns the PNG path.
    """
    fig = new_figure(12.0, 4.0)
    ax_v, ax_h, ax_d = fig.subplots(1, 3)
    d = result.draws
    t = d.time
    colour = METHOD_COLOURS["estimate"]
    if result.phase is not None:
        runs = phase_runs(t, result.phase)
        shade_phases(ax_v, runs[runs["phase"].notna()])
    lo, hi = np.quantile(d.samples, [0.05, 0.95], axis=0)
    ax_v.fill_between(t, lo, hi, color=colour, alpha=0.25, lw=0, label="$v_T$ 90 % interval")
    ax_v.plot(t, d.median, color=colour, lw=1.1, label="$v_T$ (median)")
    labels = np.array([str(p).lower() if isinstance(p, str) else "" for p in result.phase]) \
        if result.phase is not None else None
    shown_ref = False
    for _, row in result.decay.iterrows():
        if not np.isfinite(row["slope"]):
            continue
        phase = row["phase"]
        burning = t <= result.t_burnout
        if labels is None:
            sel = burning
        elif phase == "burning":
            sel = burning & np.isin(labels, ["flaming", "glowing"])
        else:
            sel = burning & (labels == phase)
        ts = t[sel]
        if len(ts) < 2:
            continue
        line = row["v0"] + row["slope"] * (ts - ts[0])
        ls = "-" if phase != "burning" else ":"
        ax_v.plot(ts, line, color=PHASE_COLOURS.get(phase, "black"), lw=1.6, ls=ls,
                  label=f"{phase}: {row['slope']:.3f} m/s$^2$ ({row['verdict']})")
        tm = 0.5 * (ts[0] + ts[-1])
        vm = row["v0"] + row["slope"] * (tm - ts[0])
        ax_v.plot(ts, vm + row["slope_ref"] * (ts - tm), color="0.3", lw=0.9, ls="--",
                  label=None if shown_ref else f"Tarifa/Albini {row['slope_ref']:.3f} m/s$^2$")
        shown_ref = True
    burn_label = "burnout" if result.burnout_observed else "end of record (no burnout)"
    for ax in (ax_v, ax_h):
        ax.axvline(result.t_burnout, color=PHASE_COLOURS["burnout"], lw=1.0, ls="-.",
                   label=burn_label if ax is ax_v else None)
    ax_v.set_xlabel("time since insertion (s)")
    ax_v.set_ylabel("$v_T$ (m/s)")
    ax_v.legend(loc="best", fontsize=7)
    ax_v.set_title("(a) terminal velocity")

    vh: pd.DataFrame = result.viable_height
    ax_h.fill_between(vh["time"], vh["H_lo90"], vh["H_hi90"], color=colour, alpha=0.25, lw=0,
                      label="90 % interval")
    ax_h.plot(vh["time"], vh["H"], color=colour, label="median")
    ax_h.set_xlabel("time since insertion (s)")
    ax_h.set_ylabel("viable fall height H (m)")
    ax_h.set_title("(b) " + ("remaining fall height while burning" if result.burnout_observed
                             else "fall height to end of record (lower bound)"))
    ax_h.legend(loc="best")

    dist: pd.DataFrame = result.distance
    ax_d.fill_between(dist["release_height"], dist["distance_lo90"], dist["distance_hi90"],
                      color=colour, alpha=0.25, lw=0, label="90 % interval")
    ax_d.plot(dist["release_height"], dist["distance"], "o-", ms=3, color=colour,
              label="median")
    tab = result.table.set_index("quantity")
    if "burnout-limited distance" in tab.index:
        r = tab.loc["burnout-limited distance"]
        ax_d.errorbar([r["release_height"]], [r["value"]],
                      yerr=[[r["value"] - r["lo90"]], [r["hi90"] - r["value"]]], fmt="s",
                      color="black", ms=5, capsize=3, label="burnout-limited (from H)")
        ax_d.axvline(r["release_height"], color="0.4", lw=0.8, ls="--")
    ax_d.set_xlabel("release height above ground (m)")
    ax_d.set_ylabel("downwind distance (m)")
    ax_d.set_title("(c) travel distance", fontsize=9)
    ax_d.legend(loc="upper left", title=result.wind, title_fontsize=6.5)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path, pdf=pdf)
