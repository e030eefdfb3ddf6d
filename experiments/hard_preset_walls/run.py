"""Hard-preset x error: ablations of one twin folder, scored against its truth.

``python experiments/hard_preset_walls/run.py FOLDER CASE...`` with CASE one of ``default``,
``cut6`` (detections before 6 s only), ``nolen`` (no exit wall: tunnel length 50 m),
``two_stage`` (cameras refined on the longest multi-view stretch, then held for the full fit)
or ``kw:{...}`` (FitSettings fields, e.g. ``kw:{"walls":False}``). Prints one JSON line per
case, then the refined camera deltas (mrad, mm) and pixel sigmas.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.estimate import FitSettings, fit
from fbtrack.io.calibration import read_calibration
from fbtrack.io.fanlog import read_fan_log
from fbtrack.models import load_tunnel

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "estimator_end_to_end"))
from run import score, view_counts  # noqa: E402

KEYS = ("frames", "x_rms", "x_cover90", "y_rms", "y_cover90", "z_rms", "z_cover90",
        "vz_cover90", "v_T_cover90")


def multi_view_stretch(det: pd.DataFrame, gap: int = 3) -> pd.DataFrame:
    """Detections of the longest stretch of frames seen by >= 2 cameras (gaps <= ``gap``)."""
    good = det[np.isfinite(det["u_raw"])]
    nv = good.groupby("frame")["camera"].nunique()
    fr = np.sort(nv.index[nv >= 2].to_numpy())
    br = np.flatnonzero(np.diff(fr) > gap)
    starts, ends = np.r_[0, br + 1], np.r_[br, len(fr) - 1]
    k = int(np.argmax(ends - starts))
    return det[(det["frame"] >= fr[starts[k]]) & (det["frame"] <= fr[ends[k]])]


def main() -> None:
    folder = Path(sys.argv[1])
    det0 = pd.read_csv(folder / "results" / "detections.csv")
    cal = read_calibration(folder / "results" / "calibration.json")
    tunnel0 = load_tunnel(folder / "models" / "tunnel.toml")
    fan = read_fan_log(folder / "logs" / "fan.csv")
    truth = pd.read_csv(folder / "truth" / "frames.csv")
    _, true = view_counts(det0, folder)
    for case in sys.argv[2:]:
        det, tunnel, kw = det0, tunnel0, {}
        if case == "mv_only":  # detections of frames seen by >= 2 cameras only
            good = det0[np.isfinite(det0["u_raw"])]
            nv = good.groupby("frame")["camera"].nunique()
            det = det0[det0["frame"].isin(nv.index[nv >= 2])]
            kw = {"single_view_cut": False}
        elif case == "cut6":
            det = det0[det0["time"] < 6.0]
        elif case == "nolen":
            tunnel = dataclasses.replace(tunnel0, length=50.0)
        elif case.startswith("kw:"):
            kw = json.loads(case[3:])
        if case == "two_stage":
            r1 = fit(multi_view_stretch(det0), cal, tunnel, fan, mcmc=False, progress=False)
            res = fit(det0, r1.calibration, tunnel, fan, mcmc=False, progress=False,
                      settings=FitSettings(refine_cameras=False))
            diag = r1.calibration.diagnostics
        else:
            res = fit(det, cal, tunnel, fan, mcmc=False, progress=False,
                      settings=FitSettings(**kw))
            diag = res.calibration.diagnostics
        s = score(res.trajectory, truth, true, intervals=True)
        print(json.dumps({"folder": folder.name, "case": case, **{k: s[k] for k in KEYS}}),
              flush=True)
        for name, ex in diag.items():
            print("  ", name, np.round(np.array(ex["refined_delta"]) * 1e3, 1).tolist(),
                  "sigma", round(ex["sigma_px"], 2))


if __name__ == "__main__":
    main()
