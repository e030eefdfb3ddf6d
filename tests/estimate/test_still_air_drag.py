"""``still_air_drag``: a throw with quadratic drag in a lab whose "down" is not -z, fitted from its
detections through ``fbtrack fit`` (emcee) and ``fbtrack report``: g, the drag coefficient and
v_T within their intervals. Truth from :mod:`fbtrack.estimate.simulate_throw`."""

import json

import numpy as np
import pandas as pd
import pytest

from fbtrack.cli import main
from fbtrack.estimate.simulate import calibration_about_centres
from fbtrack.estimate.simulate_throw import (
    detections_from_rig,
    random_rig,
    rotated_frame,
    thrown_flight,
)
from fbtrack.io.calibration import write_calibration

# Compile-bound (the still-air model's fit, its noise EM and emcee's inner model are compiled
# by this file alone): XLA's passes off (tests/conftest.py), cold CPU 46 -> 36 s.
pytestmark = pytest.mark.xla_fast_compile

V_T = 12.0  # m/s: a light ball; at 5 m/s its drag is ~1.7 m/s^2


def test_still_air_drag_recovers_g_and_drag_of_a_throw(tmp_path, capsys):
    throw = thrown_flight(seconds=1.0, fps=60.0, seed=21, v_T=V_T, speed=5.0)
    cams = random_rig(throw, 4, seed=21, names=["cam_A", "east", "north-west", "overhead"])
    throw, cams = rotated_frame(throw, cams, seed=21)
    write_calibration(calibration_about_centres(cams, np.deg2rad(0.05), 0.002, 21),
                      tmp_path / "calibration.json")
    detections_from_rig(throw, cams, pixel_sd=1.0, seed=21).to_csv(tmp_path / "det.csv",
                                                                    index=False)
    out = tmp_path / "fit"
    gravity = ",".join(f"{x:.12f}" for x in throw.down)
    assert main(["fit", "--detections", str(tmp_path / "det.csv"), "--calibration",
                 str(tmp_path / "calibration.json"), "--model", "still_air_drag", "--gravity",
                 gravity, "--out", str(out), "--quiet"]) == 0
    assert "fbtrack fit: drag_k = " in capsys.readouterr().err
    summary = json.loads((out / "fit_summary.json").read_text())
    assert summary["model"] == "still_air_drag" and summary["diagnostics"]["converged"]
    g, k = summary["globals"]["g"], summary["globals"]["drag_k"]
    k_true = throw.g / V_T ** 2
    assert g["q025"] <= throw.g <= g["q975"] and g["q975"] - g["q025"] < 0.2, g
    assert k["q025"] <= k_true <= k["q975"] and k["q975"] - k["q025"] < 0.2 * k_true, k
    traj = pd.read_csv(out / "trajectory.csv")
    assert traj["v_T_lo95"].iloc[0] <= V_T <= traj["v_T_hi95"].iloc[0]
    assert np.ptp(traj["v_T"]) == 0 and (traj["air_speed"] == 0).all()  # still air
    idx = np.searchsorted(throw.times, traj["time"].to_numpy() - 1e-9)
    err = traj[["x", "y", "z"]].to_numpy() - throw.position[idx]
    assert np.sqrt(np.mean(err ** 2, axis=0)).max() < 0.004
    assert main(["report", str(out)]) == 0
    page = (out / "report.html").read_text()
    assert "g = " in page and "drag_k" in page and "v<sub>T</sub> = " in page
