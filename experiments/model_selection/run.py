"""Which drag law do the twin's flights support? ``drag`` against ``drag_lateral_lift`` by the
Laplace marginal likelihood, per run.

Per seed the twin draws a run (``fbtrack.synth.experiment.draw_run``: a tumbling bark slab in
the tunnel's air, its lift, lateral drag, OU forcing, turbulence and fan operator) and fbtrack
fits it from detections made from the truth (1 px, dropouts, outliers, occlusion; calibration
0.05 deg / 2 mm off, stating it), once with each model, the same settings (``air_level =
"joint"``: the air mapping's prior integrated over, as part of the evidence). Reported per run:
each model's log marginal likelihood at its own maximum-likelihood noise scales
(``map_info["noise"]["log_marginal_best"]``, Laplace), the log Bayes factor ``ln B =
ln p(D | drag_lateral_lift) - ln p(D | drag)``, the fitted lift coefficient c_L with its sd,
and against the truth: position, v_z and v_T errors and 90 % coverage of v_z and v_T on the
frames seen by two or more cameras.

    python experiments/model_selection/run.py [--seeds 6] [--first-seed 500] [--seconds 20]
        [--no-outflow]

Writes ``output/per_seed.csv``, ``output/summary.json`` and ``evidence.png``. ``--no-outflow``
(an ablation, into ``output/no_outflow/``): the lift model with the air's lateral part set to
zero, to tell what the evidence says about the lateral air from what it says about the lateral
drag and lift.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.estimate import FitSettings, fit
from fbtrack.estimate.simulate import calibration_with_errors
from fbtrack.io.fanlog import FanLog
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth.detections import detections_from_truth, truth_table
from fbtrack.synth.experiment import draw_run

HERE = Path(__file__).resolve().parent
MODELS = ("drag", "drag_lateral_lift")


def one_seed(seed: int, seconds: float, preset: str) -> list[dict]:
    """Fit one twin run with both models; one row per model."""
    tunnel, design = load_tunnel(), load_rig()
    run = draw_run(preset, seconds, seed, tunnel, design)
    det = detections_from_truth(run.flight, run.rig, tunnel, seconds, seed=seed)
    truth = truth_table(run.flight, run.rig.fps, seconds)
    cal = calibration_with_errors(dict(run.rig.cameras), np.deg2rad(0.05), 0.002, seed)
    fan = FanLog.from_events(run.flight.fan_events)
    views = det.assign(seen=np.isfinite(det["u_raw"])).groupby("time")["seen"].sum()
    rows = []
    for model in MODELS:
        t0 = time.perf_counter()
        res = fit(det, cal, tunnel, fan, model=model, mcmc=False, progress=False,
                  settings=FitSettings(air_level="joint", seed=seed))
        noise = res.map_info["noise"]
        m = pd.merge_asof(res.trajectory.sort_values("time"), truth, on="time",
                          suffixes=("", "_true"), direction="nearest",
                          tolerance=1e-3).dropna(subset=["x_true"])
        m = m[views.reindex(m["time"].to_numpy(), method="nearest").to_numpy() >= 2]
        row = {"seed": seed, "model": model, "seconds": time.perf_counter() - t0,
               "log_marginal_best": float(noise["log_marginal_best"]),
               "log_marginal_reported": float(noise["log_marginal"]),
               "noise_converged": bool(noise["converged"]),
               "assumed": ",".join(k for k, v in noise["status"].items() if v == "assumed"),
               "frames": int(len(m))}
        g = res.globals.set_index("name")
        if "lift" in g.index:
            row["c_L"], row["c_L_sd"] = float(g.loc["lift", "map"]), float(g.loc["lift", "sd"])
        for a in "xyz":
            row[f"rms_{a}_mm"] = 1000 * float(np.sqrt(np.mean((m[a] - m[f"{a}_true"]) ** 2)))
        for q in ("vx", "vy", "vz"):
            row[f"rms_{q}_mm_s"] = 1000 * float(np.sqrt(np.mean((m[q] - m[f"{q}_true"]) ** 2)))
        rel = m["v_T"] / m["v_T_true"] - 1
        row["v_T_rms_pct"] = 100 * float(np.sqrt(np.mean(rel ** 2)))
        for q in ("vx", "vy", "vz", "v_T"):
            inside = (m[f"{q}_lo90"] <= m[f"{q}_true"]) & (m[f"{q}_true"] <= m[f"{q}_hi90"])
            row[f"{q}_cover90"] = float(inside.mean())
        rows.append(row)
    return rows


def summarise(df: pd.DataFrame) -> dict:
    """Per seed ln B and the models' scores side by side; their means over seeds."""
    piv = df.pivot(index="seed", columns="model")
    lnB = piv["log_marginal_best"][MODELS[1]] - piv["log_marginal_best"][MODELS[0]]
    out = {"ln_B_per_seed": {int(k): float(v) for k, v in lnB.items()},
           "ln_B_median": float(lnB.median()), "ln_B_min": float(lnB.min()),
           "ln_B_max": float(lnB.max()), "n_seeds": int(len(lnB))}
    for model in MODELS:
        sub = df[df["model"] == model]
        out[model] = {c: float(sub[c].mean()) for c in sub.columns
                      if c not in ("seed", "model", "assumed") and sub[c].dtype.kind in "fib"}
    return out


def figure(df: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    piv = df.pivot(index="seed", columns="model")
    lnB = piv["log_marginal_best"][MODELS[1]] - piv["log_marginal_best"][MODELS[0]]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    seeds = [str(s) for s in lnB.index]
    ax[0].bar(seeds, lnB.to_numpy(), color=["C2" if v > 0 else "C3" for v in lnB])
    for lev in (-4.6, -2.3, 2.3, 4.6):  # Jeffreys: "strong" (10:1), "decisive" (100:1)
        ax[0].axhline(lev, color="0.6", lw=0.8, ls="--")
    ax[0].axhline(0, color="k", lw=0.8)
    ax[0].set_xlabel("twin seed")
    ax[0].set_ylabel("ln B (drag_lateral_lift : drag)")
    ax[0].set_title("evidence per run (dashed: 10:1, 100:1)")
    lift = df[df["model"] == MODELS[1]]
    ax[1].errorbar([str(s) for s in lift["seed"]], lift["c_L"], yerr=1.96 * lift["c_L_sd"],
                   fmt="o", color="C0")
    ax[1].axhline(0, color="k", lw=0.8)
    ax[1].set_xlabel("twin seed")
    ax[1].set_ylabel("c_L (lift / cross-flow drag)")
    ax[1].set_title("fitted lift coefficient, 95 % (Laplace)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--first-seed", type=int, default=500)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--preset", default="standard")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--no-outflow", action="store_true",
                    help="ablation: the lift model without the air's lateral part")
    a = ap.parse_args(argv)
    if a.out is None:
        a.out = HERE / "output" / ("no_outflow" if a.no_outflow else "")
    if a.no_outflow:
        import jax.numpy as jnp

        from fbtrack.estimate.models import drag_lateral_lift as lift

        axial = lift.air_velocity
        lift.air_velocity = lambda p, f, c, k: axial(p, f, c, k) * jnp.array([0.0, 0.0, 1.0])
    a.out.mkdir(parents=True, exist_ok=True)
    log = a.out / "per_seed.csv"
    df = pd.read_csv(log) if log.is_file() else pd.DataFrame()
    for seed in range(a.first_seed, a.first_seed + a.seeds):
        if len(df) and seed in set(df["seed"]):
            continue
        rows = one_seed(seed, a.seconds, a.preset)
        df = pd.concat([df, pd.DataFrame(rows)], ignore_index=True)
        df.to_csv(log, index=False)
        lnb = rows[1]["log_marginal_best"] - rows[0]["log_marginal_best"]
        print(f"seed {seed}: ln B = {lnb:.1f}, c_L = {rows[1]['c_L']:.3f} +- "
              f"{rows[1]['c_L_sd']:.3f}", file=sys.stderr, flush=True)
    df = df[(df["seed"] >= a.first_seed) & (df["seed"] < a.first_seed + a.seeds)]
    summary = summarise(df)
    (a.out / "summary.json").write_text(json.dumps(summary, indent=1))
    figure(df, HERE / ("evidence_no_outflow.png" if a.no_outflow else "evidence.png"))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
