"""Position, v_T and interval coverage of the smoother against the twin's truth, many seeds."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.baseline import reconstruct_baseline
from fbtrack.estimate import FitSettings, fit
from fbtrack.estimate.simulate import calibration_with_errors
from fbtrack.io.fanlog import FanLog
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth.detections import detections_from_truth, truth_table
from fbtrack.synth.experiment import draw_run


def one_seed(seed: int, preset: str, seconds: float, mcmc: bool,
             air_level: str = "cut", accel_white: bool | None = None,
             centre_offset: str = "auto", extra: dict | None = None) -> dict[str, float]:
    """Fit one twin run; errors against its truth."""
    tunnel, design = load_tunnel(), load_rig()
    run = draw_run(preset, seconds, seed, tunnel, design)
    rng = np.random.default_rng(seed)
    ins = {c: int(rng.integers(90, 140)) for c in run.rig.names}
    det = detections_from_truth(run.flight, run.rig, tunnel, seconds, seed=seed,
                                insertion_frames=ins)
    truth = truth_table(run.flight, run.rig.fps, seconds)
    # What the experimenter knows: a calibration of the true cameras, off by errors of the size
    # `fbtrack calibrate` achieves on the twin (0.05 deg, 2 mm) and stating that uncertainty.
    calibration = calibration_with_errors(dict(run.rig.cameras), np.deg2rad(0.05), 0.002, seed)
    fan = FanLog.from_events(run.flight.fan_events)
    res = fit(det, calibration, tunnel, fan, model="drag", mcmc=mcmc, progress=False,
              settings=FitSettings(air_level=air_level, centre_offset=centre_offset,
                                   **({} if accel_white is None else
                                      {"accel_white": accel_white}), **(extra or {})))
    est = res.trajectory
    # Score the frames seen by two or more cameras (elsewhere the path is extrapolated).
    views = det.assign(seen=np.isfinite(det["u_raw"])).groupby("time")["seen"].sum()
    m = pd.merge_asof(est.sort_values("time"), truth, on="time", suffixes=("", "_true"),
                      direction="nearest", tolerance=1e-3).dropna(subset=["x_true"])
    m = m[views.reindex(m["time"].to_numpy(), method="nearest").to_numpy() >= 2]
    base = reconstruct_baseline(det, dict(calibration.cameras))
    b = pd.merge_asof(base.sort_values("time"), truth, on="time", suffixes=("", "_true"),
                      direction="nearest", tolerance=1e-3).dropna(subset=["x", "x_true"])
    b = b[views.reindex(b["time"].to_numpy(), method="nearest").to_numpy() >= 2]
    out = {"seed": seed}
    for a in "xyz":
        out[f"rms_{a}_mm"] = 1000 * float(np.sqrt(np.mean((m[a] - m[f"{a}_true"]) ** 2)))
        out[f"baseline_rms_{a}_mm"] = 1000 * float(np.sqrt(np.mean((b[a] - b[f"{a}_true"]) ** 2)))
    rel = (m["v_T"] - m["v_T_true"]) / m["v_T_true"]
    out["v_T_rms_pct"] = 100 * float(np.sqrt(np.mean(rel**2)))
    for q in ("v_T", "vz"):
        inside = (m[f"{q}_lo90"] <= m[f"{q}_true"]) & (m[f"{q}_true"] <= m[f"{q}_hi90"])
        out[f"{q}_cover90"] = float(inside.mean())
    out["frames"] = len(m)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--preset", default="standard")
    ap.add_argument("--mcmc", action="store_true")
    ap.add_argument("--accel-white", choices=("default", "on", "off"), default="default",
                    help="the estimated white-noise acceleration on top of the OU one")
    ap.add_argument("--air-level", choices=("cut", "joint"), default="cut",
                    help="cut (the default of FitSettings): the tunnel prior propagated to v_T; "
                         "joint: the brand's dynamics inform the air mapping too")
    ap.add_argument("--centre-offset", choices=("auto", "on", "off"), default="auto",
                    help="the centre-offset state (auto: off here, point detections)")
    ap.add_argument("--kw", type=json.loads, default={},
                    help='more FitSettings fields as JSON, e.g. \'{"single_view_cut": false}\'')
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "output")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        white = None if args.accel_white == "default" else args.accel_white == "on"
        rows.append(one_seed(seed, args.preset, args.seconds, args.mcmc, args.air_level, white,
                             args.centre_offset, args.kw))
        print(json.dumps(rows[-1]), flush=True)
    df = pd.DataFrame(rows)
    df.to_csv(args.out / "per_seed.csv", index=False)
    summary = {
        "preset": args.preset, "seeds": args.seeds, "seconds": args.seconds, "mcmc": args.mcmc,
        "air_level": args.air_level, "accel_white": args.accel_white,
        "centre_offset": args.centre_offset,
        **{f"rms_{a}_mm": float(np.sqrt(np.mean(df[f"rms_{a}_mm"] ** 2))) for a in "xyz"},
        **{f"baseline_rms_{a}_mm": float(np.sqrt(np.mean(df[f"baseline_rms_{a}_mm"] ** 2)))
           for a in "xyz"},
        "v_T_rms_pct": float(np.sqrt(np.mean(df["v_T_rms_pct"] ** 2))),
        "v_T_cover90": float(np.average(df["v_T_cover90"], weights=df["frames"])),
        "vz_cover90": float(np.average(df["vz_cover90"], weights=df["frames"])),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary))

    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), constrained_layout=True)
    ax1, ax2 = fig.subplots(1, 2)
    w = 0.35
    xs = np.arange(3)
    ax1.bar(xs - w / 2, [summary[f"baseline_rms_{a}_mm"] for a in "xyz"], w,
            label="paper's reconstruction")
    ax1.bar(xs + w / 2, [summary[f"rms_{a}_mm"] for a in "xyz"], w, label="fbtrack smoother")
    ax1.set(xticks=xs, xticklabels=["x", "y", "z"], ylabel="position RMS error (mm)",
            title=f"{args.seeds} seeds, {args.preset} preset")
    ax1.legend()
    ax2.hist(df["v_T_cover90"], bins=10, range=(0, 1), alpha=0.7, label="v_T")
    ax2.hist(df["vz_cover90"], bins=10, range=(0, 1), alpha=0.7, label="v_z")
    ax2.axvline(0.9, color="k", ls="--")
    ax2.set(xlabel="fraction of frames inside the 90 % interval", ylabel="seeds",
            title="interval coverage per seed")
    ax2.legend()
    fig.savefig(args.out / "errors.png", dpi=110)


if __name__ == "__main__":
    main()
