"""Terminal velocity over time with its band, the air speed at the sample and the fan setting."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.analysis.velocity import ALBINI_SLOPE
from fbtrack.plots.phases import shade_phases
from fbtrack.plots.style import METHOD_COLOURS, new_figure, no_data, save_figure


def _band(ax, t, table, name, colour, label):
    for level, alpha in (("95", 0.15), ("90", 0.3)):
        lo, hi = f"{name}_lo{level}", f"{name}_hi{level}"
        if lo in table and np.isfinite(table[lo].to_numpy(float)).any():
            ax.fill_between(t, table[lo], table[hi], color=colour, alpha=alpha, lw=0,
                            label=f"{label} {level} % interval")


def plot_terminal_velocity(trajectory: pd.DataFrame, path: str | Path,
                           truth: pd.DataFrame | None = None,
                           fan: pd.DataFrame | None = None,
                           phase_runs: pd.DataFrame | None = None,
                           vt_by_phase: pd.DataFrame | None = None,
                           title: str | None = None, pdf: bool = False) -> Path:
    """v_T(t) with its 90 / 95 % bands and the air speed at the sample (m/s), the height z (m),
    and the fan setting (%) as logged.

    ``trajectory``: a ``trajectory.csv`` table; ``truth``: ``time`` with ``v_T``, ``air_speed``,
    ``z``, ``fan`` (any present); ``fan``: the fan log (``time, fan``) drawn as steps;
    ``phase_runs``: shade the phases; ``vt_by_phase``: draw each phase's least-squares v_T
    trend (:func:`fbtrack.analysis.velocity.terminal_velocity_by_phase`), with the Albini
    slope for comparison.
    """
    fig = new_figure(8.0, 6.5)
    ax_v, ax_z, ax_f = fig.subplots(3, 1, sharex=True, height_ratios=[2.2, 1.0, 0.8])
    t = trajectory["time"].to_numpy(float)
    if phase_runs is not None:
        for ax in (ax_v, ax_z, ax_f):
            shade_phases(ax, phase_runs)
    has_vt = "v_T" in trajectory and np.isfinite(trajectory["v_T"].to_numpy(float)).any()
    if has_vt:
        _band(ax_v, t, trajectory, "v_T", METHOD_COLOURS["estimate"], "$v_T$")
        ax_v.plot(t, trajectory["v_T"], color=METHOD_COLOURS["estimate"], lw=1.2,
                  label="$v_T$ (median)")
    if "air_speed" in trajectory and np.isfinite(trajectory["air_speed"].to_numpy(float)).any():
        ax_v.plot(t, trajectory["air_speed"], color="tab:purple", lw=0.9, ls="-.",
                  label="air speed at sample")
    if truth is not None:
        if "v_T" in truth:
            ax_v.plot(truth["time"], truth["v_T"], "--", color="black", lw=0.9,
                      label="$v_T$ truth")
        if "air_speed" in truth:
            ax_v.plot(truth["time"], truth["air_speed"], ":", color="black", lw=0.8,
                      label="air speed truth")
    if vt_by_phase is not None and phase_runs is not None and has_vt:
        v = trajectory["v_T"].to_numpy(float)
        for _, row in vt_by_phase.iterrows():
            sel = phase_runs[phase_runs["phase"] == row["phase"]]
            if not len(sel) or not np.isfinite(row["slope"]):
                continue
            t0, t1 = float(sel["start"].min()), float(sel["end"].max())
            inside = (t >= t0) & (t <= t1) & np.isfinite(v)
            if inside.sum() < 2:
                continue
            tm, vm = float(np.mean(t[inside])), float(np.mean(v[inside]))
            tt = np.array([t0, t1])
            ax_v.plot(tt, vm + row["slope"] * (tt - tm), color="tab:green", lw=1.0,
                      label=None)
            ax_v.plot(tt, vm + ALBINI_SLOPE * (tt - tm), color="tab:gray", lw=0.8, ls="--",
                      label=None)
        ax_v.plot([], [], color="tab:green", lw=1.0, label="trend per phase")
        ax_v.plot([], [], color="tab:gray", lw=0.8, ls="--",
                  label=f"Albini {ALBINI_SLOPE:.3f} m/s$^2$")
    if not ax_v.get_legend_handles_labels()[0]:
        no_data(ax_v, "no terminal-velocity estimate (kinematic model?)")
    else:
        ax_v.legend(loc="upper right", ncols=2)
    ax_v.set_ylabel("speed (m/s)")
    ax_v.set_title(title or "Terminal velocity and air speed at the sample")

    _band(ax_z, t, trajectory, "z", METHOD_COLOURS["estimate"], "z")
    if "z" in trajectory:
        ax_z.plot(t, trajectory["z"], color=METHOD_COLOURS["estimate"], lw=1.0, label="z")
    if truth is not None and "z" in truth:
        ax_z.plot(truth["time"], truth["z"], "--", color="black", lw=0.8, label="truth")
    ax_z.set_ylabel("z (m)")

    if fan is not None and len(fan):
        ft = np.r_[fan["time"].to_numpy(float), t[-1] if len(t) else fan["time"].max()]
        fs = np.r_[fan["fan"].to_numpy(float), fan["fan"].to_numpy(float)[-1]]
        ax_f.step(ft, fs, where="post", color="tab:brown", lw=1.2, label="fan (logged)")
    elif truth is not None and "fan" in truth:
        ax_f.plot(truth["time"], truth["fan"], color="tab:brown", lw=1.2, label="fan (truth)")
    else:
        no_data(ax_f, "no fan log")
    ax_f.set_ylabel("fan (%)")
    ax_f.set_xlabel("time since insertion (s)")
    return save_figure(fig, path, pdf)
