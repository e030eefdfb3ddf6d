"""Combustion-phase figures: timeline per run and the distribution across runs (Fig. 10)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.patches import Patch

from fbtrack.analysis.phases import PHASES
from fbtrack.plots.style import PHASE_COLOURS, box_plot, new_figure, no_data, save_figure

_NONE = np.empty(0)


def shade_phases(ax, runs: pd.DataFrame, alpha: float = 0.12) -> None:
    """Shade the background of a time axis by phase (``runs`` from
    :func:`fbtrack.analysis.phases.phase_runs`)."""
    for _, r in runs.iterrows():
        ax.axvspan(r["start"], r["end"], color=PHASE_COLOURS.get(r["phase"], "0.8"),
                   alpha=alpha, lw=0, zorder=0)


def plot_phase_timeline(runs: dict[str, pd.DataFrame] | pd.DataFrame, path: str | Path,
                        title: str | None = None, pdf: bool = False) -> Path:
    """One horizontal bar per run, coloured by phase over time since insertion, re-flaming runs
    marked; ``runs``: a :func:`fbtrack.analysis.phases.phase_runs` table or several by name
    (e.g. ``{"detected": ..., "truth": ...}``)."""
    if isinstance(runs, pd.DataFrame):
        runs = {"": runs}
    fig = new_figure(8.0, 1.3 + 0.45 * max(len(runs), 2))
    ax = fig.subplots()
    names = list(runs)
    for i, name in enumerate(names):
        table = runs[name]
        y = len(names) - 1 - i
        for _, r in table.iterrows():
            ax.broken_barh([(r["start"], r["duration"])], (y - 0.35, 0.7),
                           facecolors=PHASE_COLOURS.get(r["phase"], "0.8"), edgecolor="white",
                           lw=0.5)
            if r["phase"] == "flaming" and r["occurrence"] > 1:
                ax.text(r["start"] + 0.5 * r["duration"], y + 0.42, "re-flame", ha="center",
                        va="bottom", fontsize=6)
    if not any(len(t) for t in runs.values()):
        no_data(ax)
    ax.set_yticks(range(len(names)), names[::-1])
    ax.set_ylim(-0.6, len(names) - 0.2)
    ax.set_xlabel("time since insertion (s)")
    ax.grid(axis="y", visible=False)
    fig.legend(handles=[Patch(color=PHASE_COLOURS[p], label=p) for p in PHASES],
               loc="outside lower center", ncols=3, frameon=False)
    ax.set_title(title or "Combustion phases")
    return save_figure(fig, path, pdf)


def plot_phase_durations(summary: pd.DataFrame, path: str | Path,
                         frame_times: dict[str, np.ndarray] | None = None,
                         title: str | None = None, pdf: bool = False) -> Path:
    """Fig. 10: box plots across runs of each phase's duration (s; ``summary`` from
    :func:`fbtrack.analysis.phases.phase_summary`, each run a dot), and, when ``frame_times``
    (phase -> times since insertion of its frames, pooled over runs) is given, the box plot of
    those times that the paper's Fig. 10 draws."""
    n_panels = 2 if frame_times else 1
    fig = new_figure(4.0 * n_panels + 0.5, 4.0)
    axes = fig.subplots(1, n_panels, squeeze=False)[0]
    panels = [("duration (s)", {p: summary[p].to_numpy(float) for p in PHASES if p in summary},
               "Phase duration per run")]
    if frame_times:
        panels.append(("time since insertion (s)", frame_times, "Time of frames in each phase"))
    for ax, (ylabel, data, sub) in zip(axes, panels, strict=True):
        # Every phase keeps its place (an absent one is empty); dots on the per-run panel.
        if not box_plot(ax, {p: data.get(p, _NONE) for p in PHASES},
                        [PHASE_COLOURS[p] for p in PHASES], PHASES, dots=data is panels[0][1]):
            continue
        ax.set_ylabel(ylabel)
        ax.set_title(sub)
    fig.suptitle(title or "Combustion phases across runs")
    return save_figure(fig, path, pdf)
