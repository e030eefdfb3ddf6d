"""End to end: twin runs rendered and run through the real detector, fitted, scored against truth.

For each twin folder (``results/detections.csv`` from ``fbtrack detect``, ``results/
calibration.json``, ``logs/fan.csv``, ``truth/``): ``fit`` with the given centre-offset settings
and the paper's reconstruction on the same detections, both scored against ``truth/frames.csv``.
Frames are scored where two or more cameras see the brand, counted two ways: ``raw`` (any
detection) and ``true`` (a detection in a camera whose truth says the brand is in view: a false
detection of a brand out of view does not make a second view). Prints one JSON line per folder
and variant.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.baseline import reconstruct_baseline
from fbtrack.estimate import FitSettings, fit
from fbtrack.io.calibration import read_calibration
from fbtrack.io.fanlog import read_fan_log
from fbtrack.models import load_tunnel

QS = ("x", "y", "z", "vz", "v_T")


def view_counts(det: pd.DataFrame, folder: Path) -> tuple[pd.Series, pd.Series]:
    """Cameras with a detection per time: any (raw) and where the truth has the brand in view."""
    good = det[np.isfinite(det["u_raw"])].copy()
    vis = []
    for cam, sub in good.groupby("camera"):
        t = pd.read_csv(folder / "truth" / f"{cam}.csv").set_index("frame")["visible"]
        vis.append(pd.Series(t.reindex(sub["frame"]).fillna(False).astype(bool).to_numpy(),
                             sub.index))
    good["in_view"] = pd.concat(vis)
    raw = good.groupby("time")["camera"].nunique()
    true = good[good["in_view"]].groupby("time")["camera"].nunique()
    return raw, true.reindex(raw.index).fillna(0)


def score(tab: pd.DataFrame, truth: pd.DataFrame, views: pd.Series, intervals: bool) -> dict:
    m = pd.merge_asof(tab.sort_values("time"), truth.sort_values("time"), on="time",
                      suffixes=("", "_true"), direction="nearest", tolerance=2e-3)
    m = m.dropna(subset=["x", "x_true"])
    n = views.reindex(m["time"].to_numpy(), method="nearest", tolerance=2e-3).fillna(0)
    m = m[n.to_numpy() >= 2]
    out = {"frames": len(m)}
    for q in (QS if intervals else "xyz"):
        err = m[q] - m[f"{q}_true"]
        scale = 1000.0 if q in ("x", "y", "z", "vz") else 1.0
        out[f"{q}_rms"] = round(float(np.sqrt(np.mean(err ** 2))) * scale, 2)
        if intervals:
            inside = (m[f"{q}_lo90"] <= m[f"{q}_true"]) & (m[f"{q}_true"] <= m[f"{q}_hi90"])
            out[f"{q}_cover90"] = round(float(inside.mean()), 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--variants", default="off,auto",
                    help="centre_offset settings to fit, comma separated (off, auto, on)")
    ap.add_argument("--offset-sd", type=float, nargs=2, default=None, metavar=("ACROSS", "ALONG"),
                    help="centre_offset_sd (m), default FitSettings'")
    ap.add_argument("--offset-time", type=float, default=None, help="centre_offset_time (s)")
    ap.add_argument("--kw", type=json.loads, default={},
                    help='more FitSettings fields as JSON, e.g. \'{"single_view_cut": false}\'')
    ap.add_argument("--save", type=Path, default=None, help="write trajectories here")
    args = ap.parse_args()
    extra = dict(args.kw)
    if args.offset_sd:
        extra["centre_offset_sd"] = tuple(args.offset_sd)
    if args.offset_time:
        extra["centre_offset_time"] = args.offset_time
    for folder in args.folders:
        det = pd.read_csv(folder / "results" / "detections.csv")
        cal = read_calibration(folder / "results" / "calibration.json")
        tp = folder / "models" / "tunnel.toml"
        tunnel = load_tunnel(tp) if tp.exists() else load_tunnel()
        fan = read_fan_log(folder / "logs" / "fan.csv")
        truth = pd.read_csv(folder / "truth" / "frames.csv")
        raw, true = view_counts(det, folder)
        base = reconstruct_baseline(det, dict(cal.cameras))
        row = {"folder": folder.name, "variant": "baseline"}
        for label, views in (("raw", raw), ("true", true)):
            row[label] = score(base, truth, views, intervals=False)
        print(json.dumps(row), flush=True)
        for variant in args.variants.split(","):
            t0 = time.perf_counter()
            res = fit(det, cal, tunnel, fan, mcmc=False, progress=False,
                      settings=FitSettings(centre_offset=variant, **extra))
            tab = res.trajectory
            if args.save:
                args.save.mkdir(parents=True, exist_ok=True)
                tab.to_csv(args.save / f"{folder.name}_{variant}.csv", index=False)
            row = {"folder": folder.name, "variant": variant,
                   "seconds": round(time.perf_counter() - t0, 1)}
            for label, views in (("raw", raw), ("true", true)):
                row[label] = score(tab, truth, views, intervals=True)
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
