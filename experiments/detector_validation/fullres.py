"""The detector alone on rendered twin folders, at any resolution, against the truth.

Question: how well does ``fbtrack detect`` find the sample per camera (median / p95 centre error,
false and miss rates, detections in frames where the camera cannot see the sample) and classify
the combustion phase, when calibration and synchronisation are exact? (``run.py`` runs the whole
chain; this isolates the detector, so its numbers are the detector's own.)

Method: for each folder (made by ``fbtrack synth``, boards not needed), write
``results/calibration.json`` and ``results/sync.json`` from ``truth/`` (the oracle), run
:func:`fbtrack.detect.detect_experiment` and score ``results/detections.csv`` against
``reference_from_truth`` (a detection is false when more than one sample size, the median truth
box side, from the truth; a miss is a visible frame without a correct detection; medians and
p95 are over correct detections) and the phase series (top view first) against
``truth/frames.csv``: accuracy over frames more than 0.5 s from a true transition, and the
error of each phase's total duration.

Run: ``python experiments/detector_validation/fullres.py FOLDER... [--out FILE.json]``; one
JSON line per folder on stdout, the list in ``--out``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.synth.experiment import write_oracle_inputs

CAMERAS = ("front", "left", "top")


def score_2d(folder: Path, det: pd.DataFrame, ts: dict) -> dict:
    from fbtrack.analysis.validation import reference_from_truth, sample_size_from_reference

    ref = reference_from_truth(folder / "truth")
    full = pd.concat([pd.read_csv(folder / "truth" / f"{c}.csv").assign(camera=c)
                      for c in CAMERAS])
    sizes = sample_size_from_reference(full)
    out = {}
    for cam in CAMERAS:
        r = ref[(ref.camera == cam) & (ref.frame >= ts["cameras"][cam]["insertion_frame"])]
        d = det[det.camera == cam]
        m = r.merge(d[["frame", "u_raw", "v_raw", "occluded"]], on="frame", how="left")
        vis = m.visible.to_numpy(bool)
        found = np.isfinite(m.u_raw.to_numpy(float))
        err = np.hypot(m.u_raw - m.u, m.v_raw - m.v).to_numpy(float)
        ok = vis & found & (err <= sizes[cam])
        n_vis = max(int(vis.sum()), 1)
        occl = m.occluded.fillna(False).astype(bool).to_numpy()
        out[cam] = {
            "size_px": round(float(sizes[cam]), 1), "visible": int(vis.sum()),
            "median_px": round(float(np.median(err[ok])), 2) if ok.any() else None,
            "p95_px": round(float(np.percentile(err[ok], 95)), 2) if ok.any() else None,
            "false_pct": round(100 * float(np.sum(vis & found & (err > sizes[cam]))) / n_vis, 2),
            "miss_pct": round(100 * float(np.sum(vis & ~ok)) / n_vis, 2),
            "detections_in_occluded": int((~vis & found).sum()),
            "occluded_flagged": f"{int((~vis & occl).sum())}/{int((~vis).sum())}"}
    return out


def score_phase(folder: Path, det: pd.DataFrame, fps: float) -> dict:
    from fbtrack.analysis.phases import (
        PHASES,
        phase_durations,
        phase_runs,
        phase_series_from_detections,
    )

    truth = pd.read_csv(folder / "truth" / "frames.csv")
    truth = truth[truth.time >= 0]
    series = phase_series_from_detections(det)
    key_t = np.round(truth.time.to_numpy(float) * fps).astype(int)
    key_d = np.round(series.time.to_numpy(float) * fps).astype(int)
    pred = pd.Series(series.phase.to_numpy(object), index=key_d)
    pred = pred[~pred.index.duplicated()]
    lab = truth.phase.astype(str).to_numpy(object)
    change = np.nonzero(lab[1:] != lab[:-1])[0] + 1
    t = truth.time.to_numpy(float)
    far = np.ones(len(t), bool)
    for i in change:
        far &= np.abs(t - 0.5 * (t[i] + t[i - 1])) > 0.5
    got = pred.reindex(key_t).to_numpy(object)
    known = np.array([isinstance(g, str) and g in PHASES for g in got])
    acc = float(np.mean(got[far] == lab[far])) if far.any() else float("nan")
    dt = pd.Series(series.phase.to_numpy(object), index=series.time.to_numpy(float))
    runs_p = phase_runs(dt.index.to_numpy(float), dt.to_numpy(object), min_duration=0.0,
                        frame_interval=1.0 / fps)
    runs_t = phase_runs(t, lab, frame_interval=1.0 / fps)
    dp, dtru = phase_durations(runs_p), phase_durations(runs_t)
    return {"accuracy_outside_0.5s": round(acc, 3),
            "labelled_fraction": round(float(known.mean()), 3),
            "duration_error_s": {p: round(dp[p] - dtru[p], 2) for p in PHASES},
            "true_durations_s": {p: round(dtru[p], 2) for p in PHASES}}


def run(folder: Path) -> dict:
    from fbtrack.detect import detect_experiment

    ts = write_oracle_inputs(folder)
    shutil.rmtree(folder / "results" / ".detect_chunks", ignore_errors=True)
    t = time.perf_counter()
    csv = detect_experiment(folder / "experiment.toml", progress=False)
    dt = time.perf_counter() - t
    det = pd.read_csv(csv)
    return {"folder": str(folder), "seconds": round(dt, 1), **score_2d(folder, det, ts),
            "phase": score_phase(folder, det, float(ts["fps"]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    warnings.filterwarnings("ignore")
    results = []
    for f in a.folders:
        r = run(f)
        print(json.dumps(r), flush=True)
        results.append(r)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = a.out.with_name(a.out.name + ".tmp")
        tmp.write_text(json.dumps(results, indent=1))
        tmp.replace(a.out)


if __name__ == "__main__":
    main()
