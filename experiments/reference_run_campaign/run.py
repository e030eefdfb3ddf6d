"""Air-mapping identifiability: a campaign with and without a reference run, prior fan law off.

For each seed the twin draws a burning standard run and a reference run (a non-burning sphere
of known v_T) in one tunnel whose true air mapping is shared; the experimenter's prior fan gain
is deliberately ``--gain-error`` (5 %) off the truth. Both campaigns (brand + reference, brand
alone) are fitted with :func:`fbtrack.estimate.fit_campaign` on detections made from the truth.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.errors import FbtrackError
from fbtrack.estimate import FitSettings, RunData, fit_campaign
from fbtrack.estimate.model import AIR_NAMES
from fbtrack.estimate.simulate import calibration_with_errors
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.io.fanlog import FanLog
from fbtrack.models import load_rig, load_tunnel
from fbtrack.physics import air_density, reference_sphere_v_T
from fbtrack.synth.detections import detections_from_truth, truth_table
from fbtrack.synth.experiment import TwinRun, draw_run
from fbtrack.synth.physics import simulate_flight

#: Seed offset of the reference run (its own cameras, insertion and turbulence draws).
REFERENCE_SEED_OFFSET = 5000


def believed_tunnel(tunnel: Tunnel, true_air, gain_error: float, prior_sd: float,
                    sign: float) -> Tunnel:
    """The tunnel the experimenter believes: the fan gain ``sign * gain_error`` (fraction) off
    the truth, stated with a 1-sigma of ``prior_sd`` (fraction of the prior mean); the other
    coefficients keep the tunnel model's prior (the truth was drawn from it)."""
    gain = true_air.fan_gain * (1.0 + sign * gain_error)
    return replace(tunnel, air=replace(tunnel.air, fan_gain=gain, fan_gain_sd=prior_sd * gain))


def simulate(run: TwinRun, believed: Tunnel, true_air, seed: int) -> TwinRun:
    """The run's flight in the campaign's true air (shared by every run); the operator sets the
    fan from the believed fan law, as a real operator would."""
    sample = None if run.preset == "reference" else run.sample
    flight = simulate_flight(believed, sample, run.settings, air=true_air, seed=seed)
    return replace(run, air=true_air, flight=flight)


def run_data(run: TwinRun, tunnel: Tunnel, seconds: float, seed: int, name: str,
             known_v_T: tuple[float, float] | None = None) -> RunData:
    """Detections from the run's truth (1 px noise, dropouts, outliers, tunnel occlusion) and a
    calibration of its true cameras off by 0.05 deg / 2 mm (stating that uncertainty)."""
    rng = np.random.default_rng(seed)
    ins = {c: int(rng.integers(90, 140)) for c in run.rig.names}
    det = detections_from_truth(run.flight, run.rig, tunnel, seconds, seed=seed,
                                insertion_frames=ins)
    cal = calibration_with_errors(dict(run.rig.cameras), np.deg2rad(0.05), 0.002, seed)
    return RunData(det, cal, FanLog.from_events(run.flight.fan_events), name, known_v_T)


def sphere_v_T(settings) -> float:
    """The reference sphere's terminal velocity (m/s) from its mass, diameter and C_d(Re)."""
    rho = air_density(settings.temperature_c, settings.pressure_pa, settings.humidity)
    return reference_sphere_v_T(settings.sphere_mass, settings.sphere_diameter, rho)


def score_brand(res, brand: RunData, truth: pd.DataFrame) -> dict[str, float]:
    """v_T of the brand against its truth over frames seen by two or more cameras."""
    det = brand.detections
    views = det.assign(seen=np.isfinite(det["u_raw"])).groupby("time")["seen"].sum()
    est = res.runs[0].trajectory
    m = pd.merge_asof(est.sort_values("time"), truth, on="time", suffixes=("", "_true"),
                      direction="nearest", tolerance=1e-3).dropna(subset=["v_T_true"])
    m = m[views.reindex(m["time"].to_numpy(), method="nearest").to_numpy() >= 2]
    t = m["v_T_true"].to_numpy()
    rel = m["v_T"].to_numpy() / t - 1
    out = {"v_T_rms_pct": 100 * float(np.sqrt(np.mean(rel**2))),
           "v_T_bias_pct": 100 * float(np.mean(rel)),
           "v_T_lo95_pct": 100 * float(np.median(m["v_T_lo95"].to_numpy() / t - 1)),
           "v_T_hi95_pct": 100 * float(np.median(m["v_T_hi95"].to_numpy() / t - 1)),
           "v_T_width95_pct": 100 * float(np.median((m["v_T_hi95"] - m["v_T_lo95"]) / m["v_T"])),
           "frames": len(m)}
    for lvl in (90, 95):
        inside = (m[f"v_T_lo{lvl}"] <= m["v_T_true"]) & (m["v_T_true"] <= m[f"v_T_hi{lvl}"])
        out[f"v_T_cover{lvl}"] = float(inside.mean())
    # Every other per-frame quantity too: an interval that always holds the truth (coverage
    # near 1) is as wrong as one that misses (issue 12: none above 0.98 on average).
    for q in ("x", "y", "z", "vx", "vy", "vz"):
        if f"{q}_lo90" in m and f"{q}_true" in m:
            tq = m[f"{q}_true"]
            out[f"{q}_cover90"] = float(((m[f"{q}_lo90"] <= tq) & (tq <= m[f"{q}_hi90"])).mean())
            out[f"{q}_rms_mm"] = 1e3 * float(np.sqrt(np.mean((m[q] - tq) ** 2)))
            # The run's mean standardised error: calibration errors are one draw per run, so
            # per-frame coverage is nearly 0 or 1 per run and a few runs say little; this
            # z-score is ~N(0, 1) over runs where the intervals are honest.
            sd = (m[f"{q}_hi90"] - m[f"{q}_lo90"]) / (2 * 1.6448536269514722)
            out[f"{q}_zbar"] = float(np.mean((m[q] - tq) / sd))
    return out


def score_globals(res, true_air, mcmc: bool) -> dict[str, float]:
    """Each coefficient: estimate, 95 % interval (MCMC quantiles or MAP +- 1.96 sd), truth."""
    g = res.globals.set_index("name")
    out = {}
    for n in AIR_NAMES:
        row = g.loc[n]
        if mcmc and "q025" in g.columns and np.isfinite(row.get("q025", np.nan)):
            est, lo, hi = row["median"], row["q025"], row["q975"]
            sd = row["mcmc_sd"]
        else:
            est, sd = row["map"], row["sd"]
            lo, hi = est - 1.96 * sd, est + 1.96 * sd
        truth = float(getattr(true_air, n))
        out |= {f"{n}_est": float(est), f"{n}_sd": float(sd), f"{n}_lo95": float(lo),
                f"{n}_hi95": float(hi), f"{n}_true": truth,
                f"{n}_prior": float(row["prior_mean"]), f"{n}_prior_sd": float(row["prior_sd"]),
                f"{n}_covered": bool(lo <= truth <= hi),
                f"{n}_z": float((est - truth) / sd) if sd > 0 else float("nan")}
    return out


def one_seed(seed: int, seconds: float, gain_error: float, prior_sd: float, ref_sd: float,
             mcmc: bool, settings: FitSettings, nominal_prior: bool = False,
             air_level: str = "joint") -> list[dict]:
    """Both campaigns of one seed; one row each (``reference`` True / False)."""
    tunnel, design = load_tunnel(), load_rig()
    brand = draw_run("standard", seconds, seed, tunnel, design, simulate=False)
    ref = draw_run("reference", seconds, seed + REFERENCE_SEED_OFFSET, tunnel, design,
                   simulate=False)
    true_air = brand.air  # the campaign's tunnel: drawn from the tunnel model's prior
    sign = 1.0 if seed % 2 == 0 else -1.0
    # nominal_prior: the experimenter believes the tunnel file as it stands (the truth is a
    # draw from its prior); else the fan gain is deliberately off the truth.
    believed = tunnel if nominal_prior else believed_tunnel(tunnel, true_air, gain_error,
                                                            prior_sd, sign)
    brand = simulate(brand, believed, true_air, seed)
    ref = simulate(ref, believed, true_air, seed + REFERENCE_SEED_OFFSET)
    # What the experimenter computes from the ball's mass, diameter and C_d(Re); the twin's
    # ball departs from it by its drawn drag factor (``sphere_drag_sd``: 1 % in v_T, as stated).
    vt_ref = sphere_v_T(ref.settings)
    ref_departure_pct = 100 * (float(ref.flight.v_T[0]) / vt_ref - 1)
    b = run_data(brand, tunnel, seconds, seed, "brand")
    r = run_data(ref, tunnel, seconds, seed + REFERENCE_SEED_OFFSET, "reference",
                 known_v_T=(vt_ref, ref_sd * vt_ref))
    truth = truth_table(brand.flight, brand.rig.fps, seconds)
    rows = []
    for with_ref in (True, False):
        t0 = time.perf_counter()
        row = {"seed": seed, "reference": with_ref,
               "gain_error_pct": 100 * (believed.air.fan_gain / true_air.fan_gain - 1),
               "sphere_v_T_departure_pct": ref_departure_pct}
        try:
            res = fit_campaign([b, r] if with_ref else [b], believed, mcmc=mcmc,
                               settings=settings, progress=False, air_level=air_level)
        except FbtrackError as exc:  # a failed fit is a result of the study: record it
            rows.append(row | {"error": f"{type(exc).__name__}: {exc}",
                               "fit_s": time.perf_counter() - t0})
            continue
        row |= {
                "brand_v_T_mean": float(np.mean(truth["v_T"])), "reference_v_T": vt_ref,
                "brand_fan_mean": float(np.mean(truth["fan"])),
                "reference_fan_mean": float(np.mean(ref.flight.fan)),
                **score_globals(res, true_air, mcmc), **score_brand(res, b, truth),
                "fit_s": time.perf_counter() - t0}
        if res.mcmc is not None:
            row["mcmc_converged"] = bool(res.mcmc.converged)
            row["mcmc_ess"] = float(res.mcmc.ess)
        rows.append(row)
    return rows


def summarise(df: pd.DataFrame) -> dict:
    """Over seeds, for each campaign kind (failed fits listed, not scored)."""
    out = {"failed_fits": df[df["error"].notna()][["seed", "reference", "error"]].to_dict(
        "records") if "error" in df else []}
    if "error" in df:
        ok = df.groupby("seed")["error"].transform(lambda e: e.isna().all())
        df = df[ok]  # a seed is compared only where both campaigns were fitted
    if df.empty:
        return out
    for with_ref, g in df.groupby("reference"):
        key = "with_reference" if with_ref else "without_reference"
        s = {f"{n}_covered": float(g[f"{n}_covered"].mean()) for n in AIR_NAMES}
        s |= {f"{n}_abs_z_max": float(g[f"{n}_z"].abs().max()) for n in AIR_NAMES}
        s |= {f"{n}_sd_over_prior": float(np.median(g[f"{n}_sd"] / g[f"{n}_prior_sd"]))
              for n in AIR_NAMES}
        s |= {"v_T_rms_pct": float(np.sqrt(np.mean(g["v_T_rms_pct"] ** 2))),
              "v_T_rms_pct_max": float(g["v_T_rms_pct"].max()),
              "v_T_within_2pct": float((g["v_T_rms_pct"] <= 2.0).mean()),
              "v_T_width95_pct": float(g["v_T_width95_pct"].median()),
              "v_T_cover90": float(np.average(g["v_T_cover90"], weights=g["frames"])),
              "v_T_cover95": float(np.average(g["v_T_cover95"], weights=g["frames"])),
              **{f"{q}_cover90": float(np.average(g[f"{q}_cover90"], weights=g["frames"]))
                 for q in ("x", "y", "z", "vx", "vy", "vz") if f"{q}_cover90" in g},
              # Over runs: the rms of the runs' mean z-scores (1 where honest; the standard
              # error of that rms is about 1 / sqrt(2 n) for n runs) and the share of runs whose
              # mean error lies within +-1.645 (0.90 where honest).
              **{f"{q}_zbar_rms": float(np.sqrt(np.mean(g[f"{q}_zbar"] ** 2)))
                 for q in ("x", "y", "z", "vx", "vy", "vz") if f"{q}_zbar" in g},
              **{f"{q}_runs_within90": float((g[f"{q}_zbar"].abs() <= 1.6448536269514722).mean())
                 for q in ("x", "y", "z", "vx", "vy", "vz") if f"{q}_zbar" in g},
              "fit_s_mean": float(g["fit_s"].mean())}
        out[key] = s
    w, wo = (df[df["reference"] == k].set_index("seed") for k in (True, False))
    out["width_ratio_without_over_with"] = {
        **{n: float(np.median(wo[f"{n}_sd"] / w[f"{n}_sd"])) for n in AIR_NAMES},
        "v_T_width95": float(np.median(wo["v_T_width95_pct"] / w["v_T_width95_pct"]))}
    return out


def plot(df: pd.DataFrame, path: Path, title: str) -> None:
    """Coefficient posteriors against the truth, and the brand's v_T error with intervals."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 7), constrained_layout=True)
    axes = fig.subplots(2, 3).ravel()
    seeds = np.sort(df["seed"].unique())
    x = np.arange(len(seeds))
    styles = {True: ("C0", -0.15, "with reference run"), False: ("C1", 0.15, "brand alone")}
    units = {"fan_gain": ("m/s per %", 1.0), "fan_offset": ("m/s", 1.0),
             "core_factor": ("", 1.0), "core_slope": ("1/m", 1.0)}
    for ax, n in zip(axes[:4], AIR_NAMES, strict=True):
        # Everything relative to the truth, in units of the prior sd: 0 is right.
        first = df[df["reference"]].set_index("seed").loc[seeds]
        psd = first[f"{n}_prior_sd"].to_numpy()
        ax.errorbar(x - 0.3, (first[f"{n}_prior"] - first[f"{n}_true"]) / psd, yerr=1.96,
                    fmt="s", color="0.6", label="prior (95 %)")
        for with_ref, (color, dx, label) in styles.items():
            g = df[df["reference"] == with_ref].set_index("seed").loc[seeds]
            est = (g[f"{n}_est"] - g[f"{n}_true"]) / psd
            lo = (g[f"{n}_lo95"] - g[f"{n}_true"]) / psd
            hi = (g[f"{n}_hi95"] - g[f"{n}_true"]) / psd
            ax.errorbar(x + dx, est, yerr=[est - lo, hi - est], fmt="o", color=color,
                        label=label)
        ax.axhline(0, color="k", lw=0.8)
        ax.set(xticks=x, xticklabels=[str(s) for s in seeds], xlabel="seed",
               ylabel="(estimate - truth) / prior sd", title=f"{n} ({units[n][0]})".replace(
                   " ()", ""))
    axes[0].legend(fontsize=8)
    ax = axes[4]
    for with_ref, (color, dx, label) in styles.items():
        g = df[df["reference"] == with_ref].set_index("seed").loc[seeds]
        b = g["v_T_bias_pct"].to_numpy()
        ax.errorbar(x + dx, b, yerr=[b - g["v_T_lo95_pct"], g["v_T_hi95_pct"] - b], fmt="o",
                    color=color, label=label)
    ax.axhspan(-2, 2, color="0.9", zorder=0, label="+-2 %")
    ax.axhline(0, color="k", lw=0.8)
    ax.set(xticks=x, xticklabels=[str(s) for s in seeds], xlabel="seed",
           ylabel="brand v_T error (%), median 95 % interval", title="brand terminal velocity")
    ax.legend(fontsize=8)
    ax = axes[5]
    for with_ref, (color, dx, label) in styles.items():
        g = df[df["reference"] == with_ref].set_index("seed").loc[seeds]
        ax.bar(x + dx, g["v_T_width95_pct"], 0.3, color=color, label=label)
    ax.set(xticks=x, xticklabels=[str(s) for s in seeds], xlabel="seed",
           ylabel="95 % interval width (% of v_T)", title="how wide v_T is allowed to be")
    ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--first-seed", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--gain-error", type=float, default=0.05,
                    help="prior fan gain off the truth by this fraction (sign alternates)")
    ap.add_argument("--prior-sd", type=float, default=0.05,
                    help="1-sigma of the prior fan gain, fraction (0.05: an honest prior)")
    ap.add_argument("--reference-sd", type=float, default=0.01,
                    help="stated 1-sigma of the reference sphere's v_T, fraction")
    ap.add_argument("--nominal-prior", action="store_true",
                    help="believe the tunnel file's prior as it stands (the truth a draw from "
                         "it) instead of a deliberately wrong fan gain")
    ap.add_argument("--air-level", choices=("joint", "cut"), default="joint",
                    help="joint: the brand informs the air mapping too; cut: only the prior "
                         "and the reference run do (fbtrack.estimate.fit_campaign)")
    ap.add_argument("--mcmc", action="store_true", help="emcee intervals (slower)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "output")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    settings = FitSettings(max_seconds=60.0)
    rows = []
    t0 = time.perf_counter()
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for row in one_seed(seed, args.seconds, args.gain_error, args.prior_sd,
                            args.reference_sd, args.mcmc, settings, args.nominal_prior,
                            args.air_level):
            rows.append(row)
            brief = {k: row[k] for k in ("seed", "reference", "v_T_rms_pct", "v_T_width95_pct",
                                         "v_T_cover95", "fit_s", "error") if k in row}
            brief |= {f"{n}_covered": row[f"{n}_covered"] for n in AIR_NAMES
                      if f"{n}_covered" in row}
            print(json.dumps(brief), file=sys.stderr, flush=True)
    df = pd.DataFrame(rows)
    df.to_csv(args.out / "per_seed.csv", index=False)
    summary = {"seeds": args.seeds, "first_seed": args.first_seed, "seconds": args.seconds,
               "gain_error": args.gain_error, "prior_sd": args.prior_sd,
               "reference_sd": args.reference_sd, "nominal_prior": args.nominal_prior,
               "air_level": args.air_level,
               "mcmc": args.mcmc,
               "intervals": "emcee 2.5-97.5 %" if args.mcmc else "Laplace MAP +- 1.96 sd",
               **summarise(df), "runtime_s": time.perf_counter() - t0}
    tmp = args.out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1))
    tmp.replace(args.out / "summary.json")
    print(json.dumps(summary, indent=1))
    scored = df[df["error"].isna()] if "error" in df else df
    if scored.empty or scored["reference"].nunique() < 2:
        return
    both = scored.groupby("seed")["reference"].transform("nunique") == 2
    prior = ("the tunnel file's prior (truth drawn from it)" if args.nominal_prior else
             f"a {100 * args.gain_error:g} % wrong prior fan gain (prior sd "
             f"{100 * args.prior_sd:g} %)")
    plot(scored[both], args.out / "campaign.png",
         f"Air mapping with {prior}, {args.seeds} seeds x {args.seconds:g} s")


if __name__ == "__main__":
    main()
