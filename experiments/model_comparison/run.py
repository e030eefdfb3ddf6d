"""Flight models against a measured flight: is the Albini linear v_T decay good enough?

For each seed the twin draws a standard run (its physics -- tumbling slab, burning mass law,
lateral forcing -- is the "6-DOF" reference model here) and fbtrack fits it from detections made
from its truth. Two model trajectories are then scored against the fit with
:func:`fbtrack.analysis.model_comparison.compare_with_model`:

* ``twin``: the twin's own truth (the right model: should sit inside the 90 % band ~90 % of the
  time, standardized RMS ~1);
* ``albini``: a 3-DOF quasi-steady model a spotting code would use -- vertical drag in the
  tunnel's air (the same air mapping and fan log), v_T decaying linearly from its fitted value
  at the first two-view frame with Albini's slope (``--slope``, -0.041 m/s^2, physics.md 4.1),
  started from the fitted state there; x, y held (no lateral forcing).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.analysis.model_comparison import compare_with_model
from fbtrack.estimate import FitSettings, fit
from fbtrack.estimate.simulate import calibration_with_errors
from fbtrack.io.fanlog import FanLog
from fbtrack.models import load_rig, load_tunnel
from fbtrack.plots.model_comparison import plot_model_comparison
from fbtrack.plots.style import save_figure
from fbtrack.synth.detections import detections_from_truth, truth_table
from fbtrack.synth.experiment import draw_run

G = 9.80665


def albini_model(fit_traj: pd.DataFrame, fan: FanLog, tunnel, slope: float, t0: float,
                 seconds: float, lag: float) -> pd.DataFrame:
    """3-DOF quasi-steady vertical flight with v_T(t) = v_T(t0) + slope (t - t0), RK4 at 240 Hz,
    in the tunnel's (prior) air mapping and the logged fan through the flow lag."""
    from fbtrack.estimate.dynamics import lagged_fan

    row = fit_traj.iloc[int(np.argmin(np.abs(fit_traj["time"].to_numpy() - t0)))]
    h = 1.0 / 240.0
    t = np.arange(t0, seconds + h / 2, h)
    f_eff = lagged_fan(t, fan.times, fan.settings, lag)
    vt0 = float(row["v_T"])
    z, vz = float(row["z"]), float(row["vz"])
    out = np.zeros((len(t), 3))

    def acc(k, zz, ww):
        u = float(tunnel.air_speed(zz, f_eff[min(k, len(t) - 1)]))
        vt = max(vt0 + slope * (t[min(k, len(t) - 1)] - t0), 0.3)
        rel = u - ww
        return G * (rel * abs(rel) / vt ** 2 - 1.0)

    for k in range(len(t)):
        out[k] = (z, vz, max(vt0 + slope * (t[k] - t0), 0.3))
        # RK4 on (z, vz); the fan and v_T are taken at the step's start (240 Hz: fine).
        k1 = (vz, acc(k, z, vz))
        k2 = (vz + 0.5 * h * k1[1], acc(k, z + 0.5 * h * k1[0], vz + 0.5 * h * k1[1]))
        k3 = (vz + 0.5 * h * k2[1], acc(k, z + 0.5 * h * k2[0], vz + 0.5 * h * k2[1]))
        k4 = (vz + h * k3[1], acc(k, z + h * k3[0], vz + h * k3[1]))
        z += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        vz += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    df = pd.DataFrame({"time": t, "x": float(row["x"]), "y": float(row["y"]), "z": out[:, 0],
                       "vz": out[:, 1], "v_T": out[:, 2]})
    below = np.flatnonzero((df["z"] < 0.0).to_numpy())
    return df.iloc[: below[0]] if len(below) else df   # the model brand lands on the screen


def one_seed(seed: int, seconds: float, slope: float, out: Path) -> list[dict]:
    tunnel, design = load_tunnel(), load_rig()
    run = draw_run("standard", seconds, seed, tunnel, design)
    rng = np.random.default_rng(seed)
    ins = {c: int(rng.integers(90, 140)) for c in run.rig.names}
    det = detections_from_truth(run.flight, run.rig, tunnel, seconds, seed=seed,
                                insertion_frames=ins)
    cal = calibration_with_errors(dict(run.rig.cameras), np.deg2rad(0.05), 0.002, seed)
    fan = FanLog.from_events(run.flight.fan_events)
    res = fit(det, cal, tunnel, fan, mcmc=False, progress=False,
              settings=FitSettings(air_level="cut"))
    traj = res.trajectory
    views = det.assign(seen=np.isfinite(det["u_raw"])).groupby("time")["seen"].sum()
    two = views.reindex(traj["time"].to_numpy(), method="nearest").to_numpy() >= 2
    traj2 = traj[two]                       # score where two or more cameras see the brand
    truth = truth_table(run.flight, run.rig.fps, seconds)
    models = {"twin": truth[["time", "x", "y", "z", "vx", "vy", "vz", "v_T"]],
              "albini": albini_model(traj, fan, tunnel, slope, float(traj2["time"].iloc[0]),
                                     seconds, tunnel.air.flow_lag)}
    rows = []
    for name, m in models.items():
        qs = ["z", "vz", "v_T"] if name == "albini" else ["x", "y", "z", "vz", "v_T"]
        cmp = compare_with_model(traj2, m, quantities=qs)
        for r in cmp.summary.to_dict("records"):
            rows.append({"seed": seed, "model": name, **r})
        if seed == SEED_FIGURE[0]:
            save_figure(plot_model_comparison(cmp, f"seed {seed}: {name} model vs fbtrack "
                                              "(frames seen by >= 2 cameras)", name),
                        out / f"{name}_seed{seed}.png")
    return rows


SEED_FIGURE = [0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--first-seed", type=int, default=400)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--slope", type=float, default=-0.041, help="Albini dv_T/dt, m/s^2")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "output")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    SEED_FIGURE[0] = args.first_seed
    rows = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        rows += one_seed(seed, args.seconds, args.slope, args.out)
        print(json.dumps([r for r in rows if r["seed"] == seed]), flush=True)
    df = pd.DataFrame(rows)
    df.to_csv(args.out / "per_seed.csv", index=False)
    summary = df.groupby(["model", "quantity"]).agg(
        inside90=("inside90", "mean"), z_rms=("z_rms", "median"), bias=("bias", "mean"),
        rms=("rms", "median")).reset_index()
    tmp = args.out / "summary.csv.tmp"
    summary.to_csv(tmp, index=False)
    tmp.replace(args.out / "summary.csv")
    print(summary.to_string(index=False))


if __name__ == "__main__":
    main()
