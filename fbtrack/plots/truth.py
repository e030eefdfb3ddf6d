"""Figures of a synthetic run's ground truth (what the twin really did)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from fbtrack.analysis.phases import phase_runs
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.plots.phases import shade_phases
from fbtrack.plots.style import (
    add_time_colourbar,
    new_figure,
    save_figure,
    time_colours,
    time_norm,
    tunnel_outline,
)


def plot_truth(truth_dir: str | Path, out_path: str | Path, tunnel: Tunnel | None = None) -> Path:
    """Four panels of the twin's truth: height, velocities, v_T with the air speed and fan
    setting, and the path seen from above; shaded by combustion phase. Returns the PNG path."""
    from fbtrack.models import load_tunnel

    tunnel = tunnel or load_tunnel()
    df = pd.read_csv(Path(truth_dir) / "frames.csv")
    t = df["time"].to_numpy()
    runs = phase_runs(t, df["phase"].to_numpy())
    fig = new_figure(11, 7)
    axes = fig.subplots(2, 2)
    ax = axes[0, 0]
    ax.plot(t, df["z"], "k")
    ax.set(xlabel="time since insertion (s)", ylabel="height z (m)", title="height")
    ax = axes[0, 1]
    for c, col in (("vx", "tab:blue"), ("vy", "tab:green"), ("vz", "tab:red")):
        ax.plot(t, df[c], color=col, label=c.replace("v", "v_"))
    ax.set(xlabel="time since insertion (s)", ylabel="velocity (m/s)", title="velocity")
    ax.legend(loc="upper right")
    ax = axes[1, 0]
    ax.plot(t, df["v_T"], "k", label="terminal velocity v_T")
    ax.plot(t, df["air_speed"], "tab:blue", label="air speed at the sample")
    ax.set(xlabel="time since insertion (s)", ylabel="speed (m/s)", title="terminal velocity")
    ax.legend(loc="lower left")
    ax2 = ax.twinx()
    ax2.step(t, df["fan"], "tab:gray", where="post", lw=1)
    ax2.set_ylabel("fan setting (%)", color="tab:gray")
    ax2.grid(False)
    for a in (axes[0, 0], axes[0, 1], axes[1, 0]):
        shade_phases(a, runs)
    ax = axes[1, 1]
    norm = time_norm(t)
    ax.scatter(df["x"], df["y"], c=time_colours(t, norm), s=4)
    tunnel_outline(ax, tunnel, "top")
    ax.set(xlabel="x (m)", ylabel="y (m)", title="path seen from above")
    add_time_colourbar(fig, ax, norm)
    return save_figure(fig, out_path)
