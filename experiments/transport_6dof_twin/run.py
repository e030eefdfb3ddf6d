"""A 6-DOF flight simulated by fbtrack.transport, rendered by the twin, detected and fitted
(issue 14's must-show): does the 6-DOF fit recover its coefficients within their 90 %
intervals, and does the 3-DOF model disagree where the data resolve it?

Per seed: the run's sample, true air mapping, cameras (scale 0.5) and burning schedule are drawn
from the seed (:func:`fbtrack.synth.experiment.draw_run`, ``standard`` preset); a
:class:`fbtrack.transport.RigidBody6DOF` slab of the sample's box and mass, burning by the
drawn schedule, with the cross-flow law (``TRUE``) is inserted tilted and spinning (seeded) in
the tunnel air of a constant fan set so that the brand stays in the working section
(:class:`fbtrack.transport.air.TunnelAir`, the true mapping); its flight on the twin's 1/240 s
grid is rendered by the twin (:func:`fbtrack.synth.external.synthesize_flight`: the slab drawn
at the simulated position and orientation); the oracle calibration and sync; ``fbtrack
detect``; :func:`fbtrack.estimate.fit_experiment` (Laplace). The measured path is
``results/trajectory.csv`` from insertion on, every ``--stride``-th frame, its 90 % intervals
as the data sd (:meth:`fbtrack.transport.fit.FlightData.from_trajectory`).

Fits (same data, same known mass, size, burning law, rho, air):

- 6-DOF (:func:`fbtrack.transport.fit6dof.fit_6dof_restarts`): ca0, cn90, cm1, damping_cd
  started at ``START`` (15-30 % off), the 12 initial-state nuisances from ``--starts`` starts:
  the measured first position and velocity, the true orientation at the first time rotated by
  a random 0.15 rad, the true body rate plus N(0, 1.5 rad/s) per axis (the orientation is not
  measured: the fit is told roughly how the brand was inserted).
- 3-DOF (:func:`fbtrack.transport.compare.fit_with_restarts`): C_d on S/4 and the burning
  parameters, as ``fbtrack compare --model 3dof``.

Scored: coefficient z-scores and 90 % coverage; chi^2 of each fit; the Laplace log evidence of
each (flat priors of width 1 on every fitted scale); the verdict
(:func:`fbtrack.transport.compare.verdict`) of each model's x, y, z against the measurement.

    python experiments/transport_6dof_twin/run.py --seeds 1 2 3 > results.jsonl
    python experiments/transport_6dof_twin/run.py --figure results.jsonl
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
FPS = 30.0
#: The true cross-flow coefficients (slab, reference axis its normal) and damping.
TRUE = {"ca0": 1.17, "cn90": 0.45, "cm1": 0.30, "damping_cd": 10.0}
#: Where the 6-DOF fit starts.
START = {"ca0": 1.0, "cn90": 0.6, "cm1": 0.22, "damping_cd": 7.0}
TILT = 0.3          # rad, initial tilt of the normal from the vertical
SPIN = 6.0          # rad/s, initial body rate about the slab's width axis (y)


def fbtrack_cli() -> list[str]:
    exe = Path(sys.executable).with_name("fbtrack")
    return [str(exe)] if exe.is_file() else ["fbtrack"]


def truth_model(run):
    """(RigidBody6DOF, BurnSchedule, rho) of the run's sample with the TRUE coefficients."""
    from fbtrack.synth.burning import draw_schedule
    from fbtrack.synth.physics import air_density
    from fbtrack.transport import BurnLaw, CrossFlow, RigidBody6DOF

    s = run.sample
    st = run.settings
    schedule = draw_schedule(s, st.burning, st.duration, np.random.default_rng([run.seed, 8102]))
    rho = air_density(st.temperature_c, st.pressure_pa, st.humidity)
    model = RigidBody6DOF(burn=BurnLaw.from_schedule(schedule), dims0=(s.L, s.W, s.D),
                          aero=CrossFlow(ca0=TRUE["ca0"], cn90=TRUE["cn90"], cm1=TRUE["cm1"]),
                          area_ref0=s.L * s.W, length_ref0=s.L, rho=rho,
                          damping_cd=TRUE["damping_cd"], shape="slab", axis=2)
    return model, schedule, rho


def initial_state(seed: int):
    from fbtrack.transport import initial_state_6dof
    from fbtrack.transport.dynamics6dof import quaternion_from_rotvec

    rng = np.random.default_rng([seed, 8103])
    ang = rng.uniform(0, 2 * np.pi)
    r = rng.uniform(0.03, 0.08)
    tilt_axis = rng.uniform(0, 2 * np.pi)
    q0 = quaternion_from_rotvec(TILT * np.array([np.cos(tilt_axis), np.sin(tilt_axis), 0.0]))
    om = np.array([0.0, SPIN, 0.0]) + rng.normal(0.0, 0.5, 3)
    return initial_state_6dof([r * np.cos(ang), r * np.sin(ang), 0.5], [0, 0, 0], q0, om)


def tunnel_air(tunnel, run, fan: float):
    from fbtrack.transport.air import TunnelAir

    coef = {k: getattr(run.air, k) for k in ("fan_gain", "fan_offset", "core_factor",
                                             "core_slope")}
    return TunnelAir.from_tunnel(tunnel, fan, coefficients=coef)


def hover_fan(tunnel, run, model, y0, seconds: float) -> float:
    """The constant fan (%) that brings the tumbling brand back to its start height at the end
    (bisection on the end height)."""
    from fbtrack.transport import simulate

    g = 9.80665
    m0, a = float(model.burn.m0), float(model.area_ref0)
    u = np.sqrt(2 * m0 * g / (float(model.rho) * TRUE["ca0"] * a))
    f_face = (u / run.air.core_factor - run.air.fan_offset) / run.air.fan_gain
    ts = np.linspace(0.0, seconds, 31)
    lo, hi = 0.95 * f_face, 1.4 * f_face
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        z = float(simulate(model, y0, ts, tunnel_air(tunnel, run, mid), solver="rk4",
                           dt=0.004).position[-1, 2])
        lo, hi = (mid, hi) if z < float(y0[2]) else (lo, mid)
    return 0.5 * (lo + hi)


def render(folder: Path, seed: int, seconds: float) -> dict:
    """Simulate and render the run (skipped where it exists); returns the truth's facts."""
    from fbtrack.models import load_tunnel
    from fbtrack.synth.experiment import draw_run
    from fbtrack.synth.external import synthesize_flight
    from fbtrack.transport.twin import simulate_on_grid, twin_flight

    tunnel = load_tunnel()
    run = draw_run("standard", seconds, seed, tunnel, scale=0.5, simulate=False)
    model, schedule, rho = truth_model(run)
    y0 = initial_state(seed)
    fan = hover_fan(tunnel, run, model, y0, seconds)
    air = tunnel_air(tunnel, run, fan)
    res = simulate_on_grid(model, y0, air, seconds, run.settings.dt_store)
    facts = {"fan": fan, "rho": rho, "m0": float(model.burn.m0),
             "dims": [run.sample.L, run.sample.W, run.sample.D]}
    if not (folder / "experiment.toml").is_file():
        flight = twin_flight(res, schedule, run.settings, tunnel, run.air, [(0.0, fan)],
                             seed=seed)
        t = time.perf_counter()
        synthesize_flight(folder, flight, run, tunnel, scale=0.5, overwrite=True)
        facts["render_s"] = time.perf_counter() - t
    return {**facts, "model": model, "air": air, "result": res, "run": run}


def detect_and_estimate(folder: Path) -> dict:
    from fbtrack.estimate import fit_experiment
    from fbtrack.synth.experiment import write_oracle_inputs

    out = {}
    if not (folder / "results" / "detections.csv").is_file():
        write_oracle_inputs(folder)
        shutil.rmtree(folder / "results" / ".detect_chunks", ignore_errors=True)
        t = time.perf_counter()
        subprocess.run(fbtrack_cli() + ["detect", str(folder / "experiment.toml"), "-q"],
                       check=True)
        out["detect_s"] = time.perf_counter() - t
    if not (folder / "results" / "trajectory.csv").is_file():
        t = time.perf_counter()
        fit_experiment(folder / "experiment.toml", mcmc=False, progress=False)
        out["estimate_s"] = time.perf_counter() - t
    return out


def measurement_table(traj: pd.DataFrame) -> pd.DataFrame:
    return traj[traj["time"] >= 0.0].reset_index(drop=True)


def fit_one(seed: int, seconds: float, work: Path, stride: int, n_starts: int) -> dict:
    from fbtrack.analysis.model_comparison import compare_with_model
    from fbtrack.transport import PointMass3DOF
    from fbtrack.transport.compare import fit_with_restarts, model_table, verdict
    from fbtrack.transport.dynamics3dof import mean_projected_area
    from fbtrack.transport.dynamics6dof import quaternion_from_rotvec, quaternion_multiply
    from fbtrack.transport.fit import FlightData
    from fbtrack.transport.fit6dof import fit_6dof_restarts, model_table_6dof, with_aero

    t_all = time.perf_counter()
    folder = work / f"s{seed}"
    work.mkdir(parents=True, exist_ok=True)
    truth = render(folder, seed, seconds)
    times = detect_and_estimate(folder)
    traj = measurement_table(pd.read_csv(folder / "results" / "trajectory.csv"))
    data = FlightData.from_trajectory(traj, stride=stride)
    model, air, res = truth["model"], truth["air"], truth["result"]
    # The truth at the measured times: position error of the estimator, and the state at t0.
    ts = np.asarray(res.ts)
    true_pos = np.stack([np.interp(traj["time"], ts, np.asarray(res.position)[:, i])
                         for i in range(3)], 1)
    err = traj[["x", "y", "z"]].to_numpy() - true_pos
    k0 = int(np.argmin(np.abs(ts - data.times[0])))
    y_true0 = np.asarray(res.ys)[k0]
    rng = np.random.default_rng([seed, 8104])
    starts = []
    for _ in range(n_starts):
        q = quaternion_multiply(y_true0[6:10],
                                quaternion_from_rotvec(rng.normal(0.0, 0.15 / np.sqrt(3), 3)))
        v0 = (data.positions[1] - data.positions[0]) / (data.times[1] - data.times[0])
        starts.append(np.concatenate([data.positions[0], v0, np.asarray(q),
                                      y_true0[10:13] + rng.normal(0.0, 1.5, 3)]))
    t6 = time.perf_counter()
    fit6 = fit_6dof_restarts(data, with_aero(model, START), air, starts=starts, max_steps=400)
    t6 = time.perf_counter() - t6
    out: dict = {"seed": seed, "seconds": seconds, "stride": stride, "fan": truth["fan"],
                 "m0": truth["m0"], "dims": truth["dims"], "frames": len(traj),
                 "fit_points": len(data.times), **times,
                 "render_s": truth.get("render_s", 0.0), "fit6_s": t6,
                 "est_rms_mm": [float(1000 * np.sqrt(np.mean(err[:, i] ** 2))) for i in range(3)],
                 "lateral_range_mm": float(1000 * np.ptp(np.hypot(*true_pos[:, :2].T))),
                 "z_range_m": [float(true_pos[:, 2].min()), float(true_pos[:, 2].max())],
                 "chi2_6dof": float(fit6.chi2), "n_data": fit6.n_data,
                 "converged_6dof": bool(fit6.converged), "starts_chi2_6dof": fit6.starts_chi2}
    for name in fit6.free:
        lo, hi = fit6.interval(name, 0.90)
        i = fit6.names.index(name)
        sd_log = float(np.sqrt(fit6.theta_covariance[i, i]))
        out |= {f"{name}_true": TRUE[name], f"{name}_est": fit6.value(name),
                f"{name}_lo90": lo, f"{name}_hi90": hi,
                f"{name}_in90": bool(lo <= TRUE[name] <= hi),
                f"{name}_z": float((np.log(fit6.value(name)) - np.log(TRUE[name])) / sd_log)}
    # 3-DOF on the same data.
    s = truth["run"].sample
    m3 = PointMass3DOF(burn=model.burn, cd=1.2, area0=float(mean_projected_area((s.L, s.W, s.D))),
                       rho=float(model.rho))
    t3 = time.perf_counter()
    fit3 = fit_with_restarts(data, m3, air, guess={
        "cd": 1.2, "t_flame_out": min(float(model.burn.t_flame_out), 0.9 * seconds + 1),
        "t_burnout": float(model.burn.t_burnout), "char_fraction": 0.24, "ash_fraction": 0.05})
    out["fit3_s"] = time.perf_counter() - t3
    out |= {"chi2_3dof": float(fit3.chi2), "cd_3dof": fit3.value("cd"),
            "converged_3dof": bool(fit3.converged)}
    # Laplace log evidence, flat priors of width 1 on every fitted scale.
    logdet3 = -float(np.linalg.slogdet(np.asarray(fit3.theta_covariance))[1])
    p3 = len(fit3.names)
    out["log_evidence_3dof"] = float(-0.5 * fit3.chi2 + 0.5 * p3 * np.log(2 * np.pi)
                                     - 0.5 * logdet3)
    out["log_evidence_6dof"] = fit6.log_evidence(1.0)
    t = traj["time"].to_numpy(float)
    t = t[t >= data.times[0]]
    for tag, table in (("6dof", model_table_6dof(fit6, t, air)),
                       ("3dof", model_table(fit3, t, air))):
        cmp = compare_with_model(traj, table, quantities=("x", "y", "z"))
        word, evidence = verdict(cmp.summary)
        out[f"verdict_{tag}"] = word
        out[f"evidence_{tag}"] = evidence
        for r in cmp.summary.itertuples():
            out[f"{r.quantity}_z_rms_{tag}"] = float(r.z_rms)
            out[f"{r.quantity}_inside90_{tag}"] = float(r.inside90)
        table.to_csv(folder / f"model_{tag}.csv", index=False)
    out["wall_s"] = time.perf_counter() - t_all
    return out


def figure(path: str, work: Path, out: str) -> None:
    """Per seed: measured x, y (posterior median and 90 % band), the 6-DOF and 3-DOF fits, the
    truth; bottom: z."""
    from fbtrack.plots.style import new_figure, save_figure

    rows = [json.loads(line) for line in open(path) if line.strip()]
    fig = new_figure(11.0, 2.6 * len(rows))
    axes = np.atleast_2d(fig.subplots(len(rows), 3))
    for ax_row, r in zip(axes, rows, strict=True):
        folder = work / f"s{r['seed']}"
        traj = measurement_table(pd.read_csv(folder / "results" / "trajectory.csv"))
        m6 = pd.read_csv(folder / "model_6dof.csv")
        m3 = pd.read_csv(folder / "model_3dof.csv")
        for ax, q in zip(ax_row, "xyz", strict=True):
            scale = 1000.0 if q != "z" else 1.0
            ax.fill_between(traj.time, traj[f"{q}_lo90"] * scale, traj[f"{q}_hi90"] * scale,
                            color="0.8", label="measured 90 %")
            ax.plot(traj.time, traj[q] * scale, "k", lw=0.8, label="measured")
            ax.plot(m6.time, m6[q] * scale, "C0", lw=1.0, label="6-DOF fit")
            ax.plot(m3.time, m3[q] * scale, "C3--", lw=1.0, label="3-DOF fit")
            ax.set(xlabel="t (s)", ylabel=f"{q} ({'mm' if q != 'z' else 'm'})")
            ax.set_title(f"seed {r['seed']}: {q} z_rms 6-DOF {r[f'{q}_z_rms_6dof']:.2f}, "
                         f"3-DOF {r[f'{q}_z_rms_3dof']:.1f}", fontsize=8, loc="left")
        ax_row[0].legend(fontsize=6)
    save_figure(fig, out)


def table(rows: list[dict]) -> str:
    from fbtrack.transport.fit6dof import AERO

    lines = ["| seed | " + " | ".join(f"{n} est [90 %]" for n in AERO) +
             " | chi2/n 6-DOF | chi2/n 3-DOF | ln B (6 vs 3) | verdict 6-DOF / 3-DOF |",
             "|---" * (len(AERO) + 5) + "|"]
    for r in rows:
        cells = [f"{r[f'{n}_est']:.3f} [{r[f'{n}_lo90']:.3f}, {r[f'{n}_hi90']:.3f}]"
                 + ("" if r[f"{n}_in90"] else " **out**") for n in AERO]
        lines.append(f"| {r['seed']} | " + " | ".join(cells) +
                     f" | {r['chi2_6dof'] / r['n_data']:.2f} | {r['chi2_3dof'] / r['n_data']:.1f}"
                     f" | {r['log_evidence_6dof'] - r['log_evidence_3dof']:.0f} | "
                     f"{r['verdict_6dof']} / {r['verdict_3dof']} |")
    return "\n".join(lines)


def third_pass(seed: int, seconds: float, work: Path, stride: int, path_evidence: bool) -> dict:
    """Third pass: the run through ``fbtrack compare`` itself
    (:func:`fbtrack.compare.compare_transport_model`, as ``fbtrack compare EXP --model 6dof
    --stride N`` runs it: the detections through the cameras, the orientation search over a
    growing horizon, compare's own start, the built-in ``bark_slab_6dof`` coefficients;
    then ``--model 3dof``), scored against ``TRUE``. ``chi2_px_3dof``: the 3-DOF fitted
    flight through the cameras on the same pixel residuals (the same data as the 6-DOF fit's
    chi^2, not a fit to them). ``path_evidence``: also ``--model 6dof --data path``, for the
    Laplace log evidence of both models on the same data (the path; flat priors of width 1
    on every fitted scale)."""
    from fbtrack.compare import compare_transport_model
    from fbtrack.io.calibration import read_calibration
    from fbtrack.transport.compare import fit_to_trajectory
    from fbtrack.transport.fit6dof import PixelData

    folder = work / f"s{seed}"
    work.mkdir(parents=True, exist_ok=True)
    truth = render(folder, seed, seconds)
    times = detect_and_estimate(folder)
    exp = folder / "experiment.toml"
    out: dict = {"seed": seed, "seconds": seconds, "stride": stride, **times,
                 "render_s": truth.get("render_s", 0.0)}
    t = time.perf_counter()
    compare_transport_model(exp, "6dof", out_dir=folder / "compare_6dof", stride=stride)
    out["fit6_s"] = time.perf_counter() - t
    rep = json.loads((folder / "compare_6dof" / "transport_fit_6dof.json").read_text())
    out |= {"data": rep["data"]["fitted"], "n_data": rep["n_data"], "chi2_6dof": rep["chi2"],
            "converged_6dof": rep["converged"], "num_steps_6dof": rep["num_steps"],
            "verdict_6dof": rep["verdict"], "evidence_6dof": rep["evidence"],
            "starts_tried": rep["search"]["starts_tried"],
            "kept_chi2": [k["chi2"] for k in rep["search"]["kept_starts"]],
            "kept_same_valley": [k["same_valley"] for k in rep["search"]["kept_starts"]],
            "search_agree": rep["search"]["agree"], "warnings": rep["warnings"],
            "sd_px_median": rep["data"].get("sd_px_median")}
    for name, c in rep["coefficients"].items():
        out |= {f"{name}_true": TRUE[name], f"{name}_est": c["value"], f"{name}_lo90": c["lo90"],
                f"{name}_hi90": c["hi90"], f"{name}_in90": bool(c["lo90"] <= TRUE[name]
                                                                 <= c["hi90"])}
    t = time.perf_counter()
    three = compare_transport_model(exp, "3dof", out_dir=folder / "compare_3dof", stride=stride)
    out["fit3_s"] = time.perf_counter() - t
    out["verdict_3dof"] = three.verdict.split(":")[0].split()[1]
    out["evidence_3dof"] = three.verdict
    # The 3-DOF flight through the cameras: the 6-DOF fit's pixel data, as compare built them.
    res = folder / "results"
    traj = measurement_table(pd.read_csv(res / "trajectory.csv"))
    pix = PixelData.from_detections(pd.read_csv(res / "detections.csv"),
                                    read_calibration(res / "calibration.json"),
                                    t_min=float(traj["time"].iloc[0]), path=traj,
                                    stride=stride, stated_sd=True)
    m3 = pd.read_csv(folder / "compare_3dof" / "model_trajectory_3dof.csv")
    p3 = np.stack([np.interp(pix.times, m3["time"], m3[q]) for q in "xyz"], 1)
    out["chi2_px_3dof"] = float(np.sum(pix.whitened_residuals(p3) ** 2))
    # Laplace evidence on the path (the only data both models are fitted to).
    fit3 = fit_to_trajectory(traj, _start3(exp, traj), truth_air(exp, traj), stride=stride)
    logdet3 = -float(np.linalg.slogdet(np.asarray(fit3.theta_covariance))[1])
    p3n = len(fit3.names)
    out["chi2_3dof_path"] = float(fit3.chi2)
    out["n_path"] = int(fit3.n_data)
    out["log_evidence_3dof_path"] = float(-0.5 * fit3.chi2 + 0.5 * p3n * np.log(2 * np.pi)
                                          - 0.5 * logdet3)
    if path_evidence:
        t = time.perf_counter()
        compare_transport_model(exp, "6dof", out_dir=folder / "compare_6dof_path",
                                stride=stride, data="path")
        out["fit6_path_s"] = time.perf_counter() - t
        rp = json.loads((folder / "compare_6dof_path" / "transport_fit_6dof.json").read_text())
        out |= {"chi2_6dof_path": rp["chi2"], "log_evidence_6dof_path": rp["log_evidence_flat1"],
                "verdict_6dof_path": rp["verdict"],
                **{f"{n}_path": c["value"] for n, c in rp["coefficients"].items()},
                **{f"{n}_in90_path": bool(c["lo90"] <= TRUE[n] <= c["hi90"])
                   for n, c in rp["coefficients"].items()}}
    return out


def _start3(exp: Path, traj: pd.DataFrame):
    """compare's own 3-DOF start for the experiment (its sample, air density, phases)."""
    from fbtrack.compare import _start_model
    from fbtrack.config import load_experiment

    return _start_model(load_experiment(exp), float(traj["time"].max()))


def truth_air(exp: Path, traj: pd.DataFrame):
    """compare's tunnel air for the experiment (fan log, the fit's mapping)."""
    from fbtrack.compare import _tunnel_air
    from fbtrack.config import load_experiment

    return _tunnel_air(load_experiment(exp), float(traj["time"].max()))


def third_table(rows: list[dict]) -> str:
    from fbtrack.transport.fit6dof import AERO

    lines = ["| seed | " + " | ".join(f"{n} [90 %] (true {TRUE[n]:g})" for n in AERO) +
             " | inside | chi2 / n (pixels) | 3-DOF flight chi2 (pixels) | ln B 6 vs 3 (path) |"
             " search: tried, kept chi2 | verdict 6-DOF / 3-DOF |",
             "|---" * (len(AERO) + 7) + "|"]
    for r in rows:
        cells = [f"{r[f'{n}_est']:.3f} [{r[f'{n}_lo90']:.3f}, {r[f'{n}_hi90']:.3f}]"
                 + ("" if r[f"{n}_in90"] else " **out**") for n in AERO]
        inside = sum(bool(r[f"{n}_in90"]) for n in AERO)
        lnb = (f"{r['log_evidence_6dof_path'] - r['log_evidence_3dof_path']:.0f}"
               if "log_evidence_6dof_path" in r else "-")
        kept = ", ".join(f"{c:.1f}" for c in r["kept_chi2"])
        lines.append(f"| {r['seed']} | " + " | ".join(cells) + f" | {inside}/4 | "
                     f"{r['chi2_6dof']:.0f} / {r['n_data']} | {r['chi2_px_3dof']:.0f} | {lnb} | "
                     f"{r['starts_tried']}, [{kept}] | {r['verdict_6dof']} / "
                     f"{r['verdict_3dof']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--stride", type=int, default=3)
    p.add_argument("--starts", type=int, default=4)
    p.add_argument("--work", type=Path, default=Path("/tmp/transport_6dof_twin"))
    p.add_argument("--figure", default=None, help="results JSONL -> figure.png, and stop")
    p.add_argument("--table", default=None, help="results JSONL -> markdown table, and stop")
    p.add_argument("--third", action="store_true",
                   help="third pass: through fbtrack compare (pixels, orientation search)")
    p.add_argument("--path-evidence", action="store_true",
                   help="--third: also fit the 6-DOF model to the path (ln B on the path)")
    p.add_argument("--third-table", default=None,
                   help="third-pass JSONL -> markdown table, and stop")
    a = p.parse_args(argv)
    warnings.filterwarnings("ignore")
    if a.figure:
        figure(a.figure, a.work, str(HERE / "figure.png"))
        return 0
    if a.table:
        print(table([json.loads(line) for line in open(a.table) if line.strip()]))
        return 0
    if a.third_table:
        print(third_table([json.loads(line) for line in open(a.third_table) if line.strip()]))
        return 0
    if a.third:
        for seed in a.seeds:
            print(json.dumps(third_pass(seed, a.seconds, a.work, a.stride, a.path_evidence)),
                  flush=True)
        return 0
    for seed in a.seeds:
        print(json.dumps(fit_one(seed, a.seconds, a.work, a.stride, a.starts)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
