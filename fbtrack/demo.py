"""``fbtrack demo``: render a short twin scene and run the whole pipeline on it.

It prints the terminal velocity with its interval beside the twin's truth, and where the report
and figures are. Rerunning it on the same folder resumes (finished stages are kept).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd


def summarise(folder: Path) -> str:
    """Lines comparing the fitted run with the truth of the twin."""
    lines = []
    traj_path = folder / "results" / "trajectory.csv"
    truth = pd.read_csv(folder / "truth" / "frames.csv")
    if traj_path.is_file():
        traj = pd.read_csv(traj_path)
        merged = pd.merge_asof(traj.sort_values("time"), truth.sort_values("time"), on="time",
                               suffixes=("", "_true"), direction="nearest", tolerance=0.01)
        m = merged[merged["x_true"].notna()]
        det_path = folder / "results" / "detections.csv"
        if det_path.is_file():
            # Score where two or more cameras saw the sample; elsewhere the path is a prediction.
            det = pd.read_csv(det_path)
            views = det.assign(seen=np.isfinite(det["u_raw"])).groupby("time")["seen"].sum()
            n_views = views.reindex(m["time"].to_numpy(), method="nearest").to_numpy()
            lines.append(f"frames seen by >= 2 cameras: {np.mean(n_views >= 2):.0%} of "
                         f"{len(m)}")
            m = m[n_views >= 2]
        err = {a: 1000 * float(np.sqrt(np.mean((m[a] - m[f"{a}_true"]) ** 2))) for a in "xyz"}
        lines.append("position RMS error vs truth: " + ", ".join(f"{a} {e:.1f} mm"
                                                                   for a, e in err.items()))
        vt, lo, hi = m["v_T"].median(), m["v_T_lo90"].median(), m["v_T_hi90"].median()
        lines.append(f"terminal velocity (median over those frames): {vt:.3f} m/s, "
                     f"90 % interval [{lo:.3f}, {hi:.3f}]; truth {m['v_T_true'].median():.3f} m/s")
        cover = np.mean((m["v_T_lo90"] <= m["v_T_true"]) & (m["v_T_true"] <= m["v_T_hi90"]))
        lines.append(f"90 % intervals of v_T cover the truth on {100 * cover:.0f} % of frames")
    else:
        lines.append(f"truth: v_T from {truth['v_T'].iloc[0]:.2f} to "
                     f"{truth['v_T'].iloc[-1]:.2f} m/s over {truth['time'].iloc[-1]:.1f} s")
    return "\n".join(lines)


def run_demo(out_dir: str | Path = "fbtrack-demo", seconds: float = 20.0, scale: float = 0.5,
             seed: int = 1, progress: bool = True) -> Path:
    """Render (or reuse) a standard twin run in ``out_dir``, run every stage, print a summary.

    Returns the experiment folder.
    """
    from fbtrack.pipeline import run_pipeline
    from fbtrack.plots.truth import plot_truth
    from fbtrack.synth.experiment import synthesize

    folder = Path(out_dir)
    if not (folder / "experiment.toml").is_file():
        print(f"rendering a {seconds:g} s standard twin run at scale {scale:g} into {folder} ...",
              file=sys.stderr)
        synthesize(folder, preset="standard", seconds=seconds, scale=scale, seed=seed,
                   progress=progress)
    plot_truth(folder / "truth", folder / "results" / "truth.png")
    report = run_pipeline(folder / "experiment.toml", progress=progress)
    print(summarise(folder))
    print(f"report: {report}")
    return folder
