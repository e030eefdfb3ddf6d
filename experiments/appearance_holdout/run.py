"""Side-view centre error against the body's centre on appearance models the detector was not
built beside (issue 12), before and after the body-centre check, flaming and glowing apart.

Question: where a flame of another look than the twin's rises above the body, how far do the
side views' centres sit from the body's centre (truth: the body's centre projected), with the
committed detector (``[detect] body_model = "waist"``) and with the check against the blob's
upstream edge and the sample's size (``"edge"``, the default)?

Method: for each appearance (``twin``, ``splat``, ``splat-cylinder``, and last the held-out
``plume``) and seed, render the standard preset at scale 0.5 (``fbtrack synth --appearance``),
write the oracle calibration and sync from the truth, run :func:`fbtrack.detect.detect_experiment`
with each body model and score every side-view detection within one sample size of the truth
(median and 95th percentile of the 2D error, px; the median signed error along v, px, negative =
above the body; the median ``v_sd``), per phase from ``truth/<camera>.csv``, with the counts of
detections farther than one sample size and of visible frames without a detection.

Run: ``python experiments/appearance_holdout/run.py OUT_DIR [--seeds 11 12 13] [--seconds 6]``;
prints one JSON object and writes ``OUT_DIR/summary.json`` and ``OUT_DIR/appearance_holdout.png``.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

# The appearance this study held out and reported on (now a tuning one). The current hold-out
# (fbtrack.synth.appearance.HELD_OUT_APPEARANCE, 'soot') must not be scored here.
HELD_OUT_APPEARANCE = "plume"

APPEARANCES = ("twin", "splat", "splat-cylinder", HELD_OUT_APPEARANCE)   # held out last
SIDES = ("front", "left")
MODELS = ("waist", "edge")


def render(folder: Path, appearance: str, seed: int, seconds: float) -> None:
    from fbtrack.synth.experiment import synthesize

    if not (folder / "experiment.toml").is_file():
        synthesize(folder, preset="standard", seconds=seconds, scale=0.5, seed=seed,
                   progress=False, appearance=appearance)


def detect(folder: Path, model: str) -> pd.DataFrame:
    """The detections of ``folder`` with ``[detect] body_model = model`` (oracle inputs)."""
    from fbtrack.detect import detect_experiment
    from fbtrack.synth.experiment import write_oracle_inputs

    write_oracle_inputs(folder)
    toml = folder / "experiment.toml"
    text = re.sub(r'\n\[detect\]\nbody_model = "\w+"\n', "\n", toml.read_text())
    toml.write_text(text + f'\n[detect]\nbody_model = "{model}"\n')
    for sub in (folder / "results").iterdir():
        if sub.is_dir():
            shutil.rmtree(sub)
    return pd.read_csv(detect_experiment(toml, progress=False))


def errors(folder: Path, det: pd.DataFrame) -> pd.DataFrame:
    """One row per side-view detection within one sample size of the truth: camera, phase,
    err (px), dv (px, detection minus truth along v), v_sd (px)."""
    rows = []
    for cam in SIDES:
        tr = pd.read_csv(folder / "truth" / f"{cam}.csv")
        size = float(np.nanmedian(np.maximum(tr.xmax - tr.xmin, tr.ymax - tr.ymin)))
        m = tr.merge(det[det.camera == cam][["frame", "u_raw", "v_raw", "v_sd"]], on="frame")
        m = m[m.visible.astype(bool) & np.isfinite(m.u_raw)]
        err = np.hypot(m.u_raw - m.u, m.v_raw - m.v)
        rows.append(pd.DataFrame({"camera": cam, "phase": m.phase, "err": err,
                                  "dv": m.v_raw - m.v, "v_sd": m.v_sd, "far": err > size}))
    return pd.concat(rows, ignore_index=True)


def visible_counts(folder: Path) -> dict[str, int]:
    """Side-view frames per true phase where the body's centre is visible."""
    n: dict[str, int] = {}
    for cam in SIDES:
        tr = pd.read_csv(folder / "truth" / f"{cam}.csv")
        for phase, k in tr[tr.visible.astype(bool)].phase.value_counts().items():
            n[phase] = n.get(phase, 0) + int(k)
    return n


def stats(e: pd.DataFrame, visible: dict[str, int]) -> dict:
    """Per phase: ``n`` detections within one sample size of the truth (the error statistics
    are over these), ``far`` detections farther (wrong blob: an ember, the smoke), ``missed``
    visible frames without a detection."""
    out = {}
    for phase in ("flaming", "glowing"):
        a = e[e.phase == phase]
        s = a[~a.far]
        if len(s):
            out[phase] = {"n": int(len(s)), "far": int(a.far.sum()),
                          "missed": int(visible.get(phase, 0) - len(a)),
                          "median_px": round(float(s.err.median()), 2),
                          "p95_px": round(float(np.percentile(s.err, 95)), 2),
                          "median_dv_px": round(float(s.dv.median()), 2),
                          "median_v_sd_px": round(float(s.v_sd.median()), 2)}
    return out


def plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, phase in zip(axes, ("flaming", "glowing"), strict=True):
        x = np.arange(len(summary))
        for j, model in enumerate(MODELS):
            med = [summary[a][model].get(phase, {}).get("median_px", np.nan) for a in summary]
            p95 = [summary[a][model].get(phase, {}).get("p95_px", np.nan) for a in summary]
            ax.bar(x + (j - 0.5) * 0.38, med, 0.36, label=f"{model} median")
            ax.scatter(x + (j - 0.5) * 0.38, p95, marker="_", s=200, color="k",
                       label="p95" if j == 0 else None)
        ax.axhline(3.0, ls=":", color="grey")
        ax.set_xticks(x, [a + (" (held out)" if a == HELD_OUT_APPEARANCE else "")
                          for a in summary], rotation=15)
        ax.set_title(f"side views, {phase}")
    axes[0].set_ylabel("2D error against the body centre, px (scale 0.5)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13])
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--appearances", nargs="+", default=list(APPEARANCES))
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    summary = {}
    for app in a.appearances:
        per_model: dict[str, list[pd.DataFrame]] = {m: [] for m in MODELS}
        visible: dict[str, int] = {}
        for seed in a.seeds:
            folder = a.out / f"{app}_s{seed}"
            render(folder, app, seed, a.seconds)
            for phase, k in visible_counts(folder).items():
                visible[phase] = visible.get(phase, 0) + k
            for model in MODELS:
                per_model[model].append(errors(folder, detect(folder, model)))
        summary[app] = {m: stats(pd.concat(v, ignore_index=True), visible)
                        for m, v in per_model.items()}
    result = {"preset": "standard", "scale": 0.5, "seconds": a.seconds, "seeds": a.seeds,
              "held_out": HELD_OUT_APPEARANCE, "before": "waist", "after": "edge",
              "appearances": summary}
    (a.out / "summary.json").write_text(json.dumps(result, indent=1))
    plot(summary, a.out / "appearance_holdout.png")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
