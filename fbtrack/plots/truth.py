"""Figures of a synthetic run's ground truth (what the twin really did)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

PHASE_COLOURS = {"flaming": "#f28e2b", "glowing": "#b22222", "burnout": "#555555"}


def shade_phases(ax, time: np.ndarray, phase: np.ndarray) -> None:
    """Shade an axis by combustion phase (flaming orange, glowing red, burnout grey)."""
    phase = np.asarray(phase)
    if len(phase) == 0:
        return
    edges = np.r_[0, np.nonzero(phase[1:] != phase[:-1])[0] + 1, len(phase)]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        ax.axvspan(time[a], time[min(b, len(time) - 1)], color=PHASE_COLOURS.get(phase[a], "w"),
                   alpha=0.12, lw=0)


def plot_truth(truth_dir: str | Path, out_path: str | Path) -> Path:
    """Four panels of the twin's truth: height, velocities, v_T with the air speed and fan
    setting, and the path seen from above; shaded by combustion phase. Returns the PNG path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = pd.read_csv(Path(truth_dir) / "frames.csv")
    t, ph = df["time"].to_numpy(), df["phase"].to_numpy()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    ax = axes[0, 0]
    ax.plot(t, df["z"], "k")
    ax.set(xlabel="time since insertion (s)", ylabel="height z (m)", title="height")
    shade_phases(ax, t, ph)
    ax = axes[0, 1]
    for c, col in (("vx", "tab:blue"), ("vy", "tab:green"), ("vz", "tab:red")):
        ax.plot(t, df[c], color=col, label=c.replace("v", "v_"))
    ax.set(xlabel="time since insertion (s)", ylabel="velocity (m/s)", title="velocity")
    ax.legend(loc="upper right")
    shade_phases(ax, t, ph)
    ax = axes[1, 0]
    ax.plot(t, df["v_T"], "k", label="terminal velocity v_T")
    ax.plot(t, df["air_speed"], "tab:blue", label="air speed at the sample")
    ax.set(xlabel="time since insertion (s)", ylabel="speed (m/s)", title="terminal velocity")
    ax2 = ax.twinx()
    ax2.step(t, df["fan"], "tab:gray", where="post", lw=1)
    ax2.set_ylabel("fan setting (%)", color="tab:gray")
    ax.legend(loc="lower left")
    shade_phases(ax, t, ph)
    ax = axes[1, 1]
    sc = ax.scatter(df["x"], df["y"], c=t, cmap="coolwarm_r", s=4)
    h = 0.385
    ax.plot([-h, h, h, -h, -h], [-h, -h, h, h, -h], "k-", lw=1)
    ax.set(xlabel="x (m)", ylabel="y (m)", title="path seen from above", aspect="equal")
    fig.colorbar(sc, ax=ax, label="time (s)")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(out_path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out_path)
    return out_path
