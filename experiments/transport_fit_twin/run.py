"""The 3-DOF transport fit on twin flights: coverage of its 90 % intervals and the verdict.

For each seed the twin draws a standard run (:func:`fbtrack.synth.experiment.draw_run`: sample,
true air mapping, operator) and flies it; the measurement is the truth path at 30 fps plus
Gaussian noise of ``--sd`` m per axis (the estimator's level). The 3-DOF model
(:class:`fbtrack.transport.PointMass3DOF`, m0, size, shrink exponent and air density known) is
fitted from a start 20 % off in each drag and burning parameter in the run's true tunnel air
(:class:`fbtrack.transport.air.TunnelAir` from the operator's fan log, the true mapping and lag),
simulated, and compared with the measurement (:func:`fbtrack.transport.compare.verdict`).

Two twins (``--physics``):

- ``3dof``: the standard preset with the twin's non-3-DOF forces off: lift of the tilted slab
  (``lift_gain = 0``), random lateral forcing (``lateral_force_sd = 0``), the near-wall push
  (``wall_push = 0``) and axial turbulence (``turbulence_intensity = 0``). Left: the twin's
  ``|u_z - v_z|`` in its vertical drag where the model has ``|w|``, and wall bounces.
- ``standard``: the standard preset as it is.

The truth: the twin's drag force is ``C_d (S/4) rho |w| w / 2`` with ``S/4`` the orientation-
averaged projected area of its current box (Cauchy; ``tumble_modulation`` 0 in the preset), so
its tumbling does not enter the drag and the true C_d on ``area0 = S/4`` of the initial box is
the burning settings' C_d (1.2; :meth:`PointMass3DOF.from_twin_flight`); the true burning
parameters are the drawn schedule's.

    python experiments/transport_fit_twin/run.py --physics 3dof --seeds 20 > results_3dof.jsonl
    python experiments/transport_fit_twin/run.py --summary results_3dof.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

import numpy as np
import pandas as pd

from fbtrack.analysis.model_comparison import Z90, compare_with_model
from fbtrack.io.fanlog import FanLog
from fbtrack.models import load_tunnel
from fbtrack.synth.detections import truth_table
from fbtrack.synth.experiment import draw_run
from fbtrack.synth.physics import simulate_flight
from fbtrack.transport import PointMass3DOF
from fbtrack.transport.air import TunnelAir
from fbtrack.transport.compare import fit_with_restarts, model_table, verdict
from fbtrack.transport.fit import PARAMETERS, FlightData

FPS = 30.0


def twin_flight(seed: int, seconds: float, physics: str):
    """(run, flight, tunnel) of the seed: the standard preset; 3-DOF forces only for '3dof'."""
    tunnel = load_tunnel()
    run = draw_run("standard", seconds, seed, tunnel=tunnel, simulate=physics == "standard")
    if physics == "standard":
        return run, run.flight, tunnel
    settings = replace(run.settings, lift_gain=0.0, lateral_force_sd=0.0, wall_push=0.0)
    air = replace(run.air, turbulence_intensity=0.0)
    flight = simulate_flight(tunnel, run.sample, settings, air=air, seed=seed)
    return run, flight, tunnel


def fit_one(seed: int, seconds: float, physics: str, sd: float) -> dict:
    """One seed: fit, coverage of each parameter's 90 % interval, comparison and verdict."""
    t_start = time.time()
    run, flight, tunnel = twin_flight(seed, seconds, physics)
    truth = PointMass3DOF.from_twin_flight(flight)
    true = {"cd": float(truth.cd), "t_flame_out": float(truth.burn.t_flame_out),
            "t_burnout": float(truth.burn.t_burnout),
            "char_fraction": float(truth.burn.m_char / truth.burn.m0),
            "ash_fraction": float(truth.burn.m_ash / truth.burn.m0)}
    tab = truth_table(flight, FPS, seconds)
    t = tab["time"].to_numpy(float)
    pos = tab[["x", "y", "z"]].to_numpy(float)
    noisy = pos + np.random.default_rng([seed, 91]).normal(0.0, sd, pos.shape)
    coef = {k: getattr(run.air, k) for k in ("fan_gain", "fan_offset", "core_factor",
                                             "core_slope")}
    air = TunnelAir.from_fan_log(tunnel, FanLog.from_events(flight.fan_events),
                                 lag=run.air.flow_lag, t_end=seconds + 1.0, coefficients=coef)
    # Resampled onto one fixed grid (10 ms; the lagged setting is continuous, so linear between
    # these knots is within 1e-5 % of it): one knot count for every seed, one compilation.
    grid = np.arange(0.0, seconds + 1.0, 0.01)
    air = TunnelAir.from_tunnel(tunnel, grid, np.asarray(air.fan(grid)), coefficients=coef)
    guess = {"cd": true["cd"] * 0.8, "t_flame_out": true["t_flame_out"] * 1.2,
             "t_burnout": true["t_burnout"] * 0.8,
             "char_fraction": true["char_fraction"] * 1.2,
             "ash_fraction": true["ash_fraction"] * 0.8}
    fit = fit_with_restarts(FlightData.from_sd(t, noisy, sd), truth, air, guess=guess)
    out = {"seed": seed, "physics": physics, "sd_m": sd, "seconds": seconds,
           "converged": bool(fit.converged), "chi2_per_datum": float(fit.chi2) / fit.n_data,
           "wall_hits": len(flight.wall_hits)}
    for name in PARAMETERS:
        lo, hi = fit.interval(name, 0.90)
        out |= {f"{name}_true": true[name], f"{name}_est": fit.value(name),
                f"{name}_sd": float(fit.sd[fit.names.index(name)]), f"{name}_lo90": lo,
                f"{name}_hi90": hi, f"{name}_in90": bool(lo <= true[name] <= hi)}
    # The measurement as a trajectory table (median = the noisy path, 90 % band +- 1.645 sd).
    meas = pd.DataFrame({"time": t})
    for i, q in enumerate("xyz"):
        meas[q] = noisy[:, i]
        meas[f"{q}_lo90"], meas[f"{q}_hi90"] = noisy[:, i] - Z90 * sd, noisy[:, i] + Z90 * sd
    cmp = compare_with_model(meas, model_table(fit, t, air), quantities=("x", "y", "z"))
    word, evidence = verdict(cmp.summary)
    out |= {"verdict": word, "evidence": evidence}
    for r in cmp.summary.itertuples():
        out |= {f"{r.quantity}_z_rms": r.z_rms, f"{r.quantity}_inside90": r.inside90}
    v, v_sd = fit.terminal_velocity(t)
    out["v_T_rms_err_pct"] = 100 * float(np.sqrt(np.mean((np.asarray(v) / tab["v_T"] - 1)**2)))
    out["v_T_in_band90"] = float(np.mean(np.abs(np.asarray(v) - tab["v_T"])
                                         <= Z90 * np.asarray(v_sd)))
    out["seconds_wall"] = time.time() - t_start
    return out


def summarise(rows: list[dict]) -> dict:
    """Coverage per parameter and pooled, verdict counts."""
    df = pd.DataFrame(rows)
    cov = {n: float(df[f"{n}_in90"].mean()) for n in PARAMETERS}
    pooled = float(np.mean([df[f"{n}_in90"].mean() for n in PARAMETERS]))
    z = {n: float(((df[f"{n}_est"] - df[f"{n}_true"]) / df[f"{n}_sd"]).std())
         for n in PARAMETERS}
    return {"seeds": len(df), "coverage90": cov, "pooled90": pooled, "z_sd": z,
            "agrees": int((df["verdict"] == "agrees").sum()),
            "chi2_per_datum_median": float(df["chi2_per_datum"].median()),
            "converged": int(df["converged"].sum())}


def figure(paths: list[str], out: str) -> None:
    """Per results file (one twin): each seed's z-score (estimate - truth) / sd of the five
    parameters against the 90 % band, and each seed's standardized RMS per axis against the
    verdict's bound."""
    from fbtrack.plots.style import new_figure, save_figure

    fig = new_figure(10.0, 3.4 * len(paths))
    axes = np.atleast_2d(fig.subplots(len(paths), 2))
    for (az, av), path in zip(axes, paths, strict=True):
        df = pd.DataFrame([json.loads(line) for line in open(path) if line.strip()])
        s = summarise(df.to_dict("records"))
        for j, n in enumerate(PARAMETERS):
            z = (df[f"{n}_est"] - df[f"{n}_true"]) / df[f"{n}_sd"]
            az.plot(np.full(len(z), j) + np.linspace(-0.25, 0.25, len(z)), z, "o", ms=3)
        az.axhspan(-Z90, Z90, color="0.85", zorder=0)
        az.set_xticks(range(len(PARAMETERS)),
                      [f"{n}\n{100 * s['coverage90'][n]:.0f} %" for n in PARAMETERS], fontsize=7)
        az.set(ylabel="(estimate - truth) / sd")
        az.set_title(f"{df['physics'].iloc[0]} twin, {len(df)} seeds: 90 % intervals hold the "
                     f"truth on {100 * s['pooled90']:.0f} % (pooled)", fontsize=9, loc="left")
        for q in "xyz":
            av.plot(df["seed"], df[f"{q}_z_rms"], "o-", ms=3, lw=0.8, label=q)
        av.axhline(2.0, color="k", ls="--", lw=0.8, label="verdict bound")
        av.set_yscale("log")
        top = max(3.0, 1.3 * float(df[[f"{q}_z_rms" for q in "xyz"]].to_numpy().max()))
        av.set_ylim(0.5, top)
        av.set(xlabel="seed", ylabel="standardized RMS (model - data)")
        av.set_title(f"verdict: agrees on {s['agrees']} of {len(df)}", fontsize=9, loc="left")
        av.legend(fontsize=7)
    save_figure(fig, out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--physics", choices=("3dof", "standard"), default="3dof")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--seconds", type=float, default=40.0)
    p.add_argument("--sd", type=float, default=0.002, help="position noise sd per axis (m)")
    p.add_argument("--summary", default=None, help="summarise a results JSONL file and stop")
    p.add_argument("--figure", nargs="+", default=None,
                   help="results JSONL files -> figure.png beside this script, and stop")
    a = p.parse_args(argv)
    if a.figure:
        from pathlib import Path

        figure(a.figure, str(Path(__file__).with_name("figure.png")))
        return 0
    if a.summary:
        rows = [json.loads(line) for line in open(a.summary) if line.strip()]
        print(json.dumps(summarise(rows), indent=1))
        return 0
    for seed in range(a.first_seed, a.first_seed + a.seeds):
        print(json.dumps(fit_one(seed, a.seconds, a.physics, a.sd)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
