"""The 6-DOF fit on simulated (not rendered) paths of the twin experiment's slab: (1) do starts
that do not know the orientation (:func:`fbtrack.transport.fit6dof.fit_6dof_search`) recover the
coefficients as well as starts told the orientation to 0.15 rad (as ``run.py``'s)? (2) is
``cm1``'s bias on the rendered runs the estimator's smoothing: a fit to the estimator's path of
a simulated (truth-projected, not rendered) flight against a fit to the true path plus white
noise of the same size?

    python experiments/transport_6dof_twin/simulated.py starts --seeds 1 2 3 4 > starts.jsonl
    python experiments/transport_6dof_twin/simulated.py smoother --seeds 2 1 > smoother.jsonl
    python experiments/transport_6dof_twin/simulated.py pixels --seeds 2 1 > pixels.jsonl
    python experiments/transport_6dof_twin/simulated.py gain --seeds 2 1 > gain.jsonl
    python experiments/transport_6dof_twin/simulated.py horizon --seeds 2 --case white_small
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
TRUE = {"ca0": 1.17, "cn90": 0.45, "cm1": 0.30, "damping_cd": 10.0}
START = {"ca0": 1.0, "cn90": 0.6, "cm1": 0.22, "damping_cd": 7.0}


def slab_case(seed: int, seconds: float, sd: float):
    """A slab (the slow test's: 15.6 g, 10 x 6 x 2.5 cm, burning) in 7 m/s uniform upflow,
    inserted at rest tilted 0.3 rad about a random horizontal axis, spinning 6 rad/s about body
    y (+ N(0, 0.5) per axis); its path at 30 fps plus white noise ``sd`` m."""
    from fbtrack.transport import BurnLaw, CrossFlow, RigidBody6DOF, initial_state_6dof, simulate
    from fbtrack.transport.air import UniformAir
    from fbtrack.transport.dynamics6dof import quaternion_from_rotvec
    from fbtrack.transport.fit import FlightData

    m0, dims = 0.0156, (0.10, 0.06, 0.025)
    model = RigidBody6DOF(burn=BurnLaw.from_phases(m0, 0.24 * m0, 0.05 * m0, 7.0, 28.0),
                          dims0=dims, aero=CrossFlow(ca0=TRUE["ca0"], cn90=TRUE["cn90"],
                                                     cm1=TRUE["cm1"]),
                          area_ref0=dims[0] * dims[1], length_ref0=dims[0], rho=1.12,
                          damping_cd=TRUE["damping_cd"])
    air = UniformAir((0.0, 0.0, 7.0))
    rng = np.random.default_rng([seed, 7201])
    ax = rng.uniform(0, 2 * np.pi)
    y0 = initial_state_6dof([0.05, 0.0, 0.5], [0.0, 0.0, 0.0],
                            quaternion_from_rotvec(0.3 * np.array([np.cos(ax), np.sin(ax), 0])),
                            np.array([0.0, 6.0, 0.0]) + rng.normal(0, 0.5, 3))
    t = np.arange(0.0, seconds, 1 / 30)
    path = np.asarray(simulate(model, y0, t, air, solver="rk4", dt=0.004).position)
    noisy = path + rng.normal(0.0, sd, path.shape)
    return model, air, np.asarray(y0), FlightData.from_sd(t, noisy, sd)


def informed_starts(data, y_true0, seed: int, n: int = 4):
    """run.py's starts: the true orientation turned by a random 0.15 rad, the true body rate
    + N(0, 1.5 rad/s), the data's first position and finite-difference velocity."""
    from fbtrack.transport.dynamics6dof import quaternion_from_rotvec, quaternion_multiply

    rng = np.random.default_rng([seed, 8104])
    v0 = (data.positions[1] - data.positions[0]) / (data.times[1] - data.times[0])
    out = []
    for _ in range(n):
        q = quaternion_multiply(y_true0[6:10],
                                quaternion_from_rotvec(rng.normal(0.0, 0.15 / np.sqrt(3), 3)))
        out.append(np.concatenate([data.positions[0], v0, np.asarray(q),
                                   y_true0[10:13] + rng.normal(0.0, 1.5, 3)]))
    return out


def score(fit, tag: str) -> dict:
    out = {f"chi2_{tag}": float(fit.chi2), "n_data": fit.n_data,
           f"converged_{tag}": bool(fit.converged)}
    for name in fit.free:
        lo, hi = fit.interval(name, 0.90)
        out |= {f"{name}_{tag}": fit.value(name), f"{name}_lo_{tag}": lo,
                f"{name}_hi_{tag}": hi, f"{name}_in90_{tag}": bool(lo <= TRUE[name] <= hi)}
    return out


def starts_case(seed: int, seconds: float, sd: float, n_orientations: int, keep: int) -> dict:
    from fbtrack.transport.fit6dof import fit_6dof_restarts, fit_6dof_search, with_aero

    model, air, y0, data = slab_case(seed, seconds, sd)
    start = with_aero(model, START)
    out: dict = {"seed": seed, "seconds": seconds, "sd": sd, "n_orientations": n_orientations,
                 "keep": keep}
    t = time.perf_counter()
    fit = fit_6dof_restarts(data, start, air, starts=informed_starts(data, y0, seed),
                            dt=0.004, max_steps=400)
    out |= score(fit, "informed") | {"informed_s": time.perf_counter() - t}
    t = time.perf_counter()
    fit = fit_6dof_search(data, start, air, n_orientations=n_orientations, keep=keep,
                          seed=seed, dt=0.004, max_steps=400)
    out |= score(fit, "search") | {"search_s": time.perf_counter() - t,
                                   "search_kept_chi2": fit.starts_chi2}
    return out


def simulated_folder(seed: int, rendered: Path, work: Path, pixel_sd: float) -> tuple[Path, dict]:
    """The rendered run's folder with its detections replaced by the truth's
    (:func:`fbtrack.synth.detections.detections_from_truth`: the true centre projected through
    the true cameras, ``pixel_sd`` px noise, the default dropouts and outliers), estimated by
    :func:`fbtrack.estimate.fit_experiment` (Laplace). Returns (folder, truth facts of
    ``run.render``)."""
    import json
    import shutil

    from run import render, truth_model

    from fbtrack.estimate import fit_experiment
    from fbtrack.models import load_tunnel
    from fbtrack.synth.detections import detections_from_truth
    from fbtrack.synth.experiment import write_oracle_inputs
    from fbtrack.transport.twin import twin_flight

    truth = render(rendered, seed, 5.0)            # the rendered run exists: simulated only
    folder = work / f"sim_s{seed}"
    if not (folder / "results" / "trajectory.csv").is_file():
        shutil.rmtree(folder, ignore_errors=True)
        shutil.copytree(rendered, folder, ignore=shutil.ignore_patterns(
            "results", "calibration", "videos", "model_*.csv"))
        write_oracle_inputs(folder)
        run = truth["run"]
        _, schedule, _ = truth_model(run)
        tunnel = load_tunnel()
        flight = twin_flight(truth["result"], schedule, run.settings, tunnel, run.air,
                             [(0.0, truth["fan"])], seed=seed)
        sync = json.loads((folder / "truth" / "sync.json").read_text())
        ins = {c: v["insertion_frame"] for c, v in sync["cameras"].items()}
        det = detections_from_truth(flight, run.rig, tunnel, seed=seed, pixel_sd=pixel_sd,
                                    insertion_frames=ins)
        det.to_csv(folder / "results" / "detections.csv", index=False)
        t = time.perf_counter()
        fit_experiment(folder / "experiment.toml", mcmc=False, progress=False)
        truth["estimate_s"] = time.perf_counter() - t
    return folder, truth


def smoother_case(seed: int, rendered_root: Path, work: Path, stride: int,
                  pixel_sd: float) -> dict:
    """cm1 (and the other coefficients) from three measured paths of one flight, each fitted
    as run.py fits (informed starts, stride 3, the trajectory's 90 % widths / 3.29 as sd):
    ``sim``: the estimator's path from the truth's detections (no rendering: the smoother and
    the camera geometry only); ``white``: the true path at the same times plus white noise of
    the estimator's sd; ``white_small``: the same with the estimator's sd / 3 (its actual
    error level on these runs)."""
    import pandas as pd
    from run import START as RUN_START

    from fbtrack.transport.fit import FlightData
    from fbtrack.transport.fit6dof import fit_6dof_restarts, with_aero

    folder, truth = simulated_folder(seed, rendered_root / f"s{seed}", work, pixel_sd)
    model, air, res = truth["model"], truth["air"], truth["result"]
    ts, ys = np.asarray(res.ts), np.asarray(res.ys)
    out: dict = {"seed": seed, "stride": stride, "pixel_sd": pixel_sd,
                 "estimate_s": truth.get("estimate_s", 0.0)}
    traj = pd.read_csv(folder / "results" / "trajectory.csv")
    traj = traj[traj["time"] >= 0.0].reset_index(drop=True)
    sim = FlightData.from_trajectory(traj, stride=stride)
    true_at = np.stack([np.interp(sim.times, ts, ys[:, i]) for i in range(3)], 1)
    sd = np.sqrt(np.stack([sim.covariance[:, i, i] for i in range(3)], 1))
    err = traj[["x", "y", "z"]].to_numpy() - np.stack(
        [np.interp(traj["time"], ts, ys[:, i]) for i in range(3)], 1)
    out["sim_rms_mm"] = [float(1000 * np.sqrt(np.mean(err[:, i] ** 2))) for i in range(3)]
    out["sim_sd_mm"] = [float(1000 * np.median(sd[:, i])) for i in range(3)]
    rng = np.random.default_rng([seed, 7301])
    cases = {"sim": sim,
             "white": FlightData.from_sd(sim.times, true_at + rng.normal(0, 1, sd.shape) * sd,
                                         sd),
             "white_small": FlightData.from_sd(sim.times, true_at + rng.normal(0, 1, sd.shape)
                                               * sd / 3, sd / 3)}
    for tag, data in cases.items():
        k0 = int(np.argmin(np.abs(ts - data.times[0])))
        t = time.perf_counter()
        fit = fit_6dof_restarts(data, with_aero(model, RUN_START), air,
                                starts=informed_starts(data, ys[k0], seed), max_steps=400)
        out |= score(fit, tag) | {f"{tag}_s": time.perf_counter() - t}
    return out


def pixels_case(seed: int, rendered_root: Path, work: Path, stride: int,
                pixel_sd: float) -> dict:
    """cm1 from the 2D detections through the (oracle) cameras instead of the estimator's
    path (:class:`fbtrack.transport.fit6dof.PixelData`, every ``stride``-th frame, gross errors
    gated at 10 px from the estimator path's projection, informed starts as run.py's):
    ``pix_sim`` the truth's detections (``pixel_sd`` px, the sd they were made with),
    ``pix_rendered`` the detector's on the rendered run (sd ``pixel_sd`` assumed; its chi^2
    says how far off)."""
    import pandas as pd
    from run import START as RUN_START

    from fbtrack.io.calibration import read_calibration
    from fbtrack.transport.fit6dof import PixelData, fit_6dof_restarts, with_aero

    sim_folder, truth = simulated_folder(seed, rendered_root / f"s{seed}", work, pixel_sd)
    model, air, res = truth["model"], truth["air"], truth["result"]
    ts, ys = np.asarray(res.ts), np.asarray(res.ys)
    out: dict = {"seed": seed, "stride": stride, "pixel_sd": pixel_sd}
    for tag, folder in (("pix_sim", sim_folder), ("pix_rendered", rendered_root / f"s{seed}")):
        r = folder / "results"
        traj = pd.read_csv(r / "trajectory.csv")
        traj = traj[traj["time"] >= 0.0].reset_index(drop=True)
        det = pd.read_csv(r / "detections.csv")
        data = PixelData.from_detections(det, read_calibration(r / "calibration.json"),
                                         sd_px=pixel_sd, t_min=float(traj["time"].iloc[0]),
                                         path=traj, stride=stride)
        k0 = int(np.argmin(np.abs(ts - data.times[0])))
        t = time.perf_counter()
        fit = fit_6dof_restarts(data, with_aero(model, RUN_START), air,
                                starts=informed_starts(data, ys[k0], seed), max_steps=400)
        out |= score(fit, tag) | {f"{tag}_s": time.perf_counter() - t,
                                  f"{tag}_detections": len(data.uv)}
    return out


def gain_case(seed: int, rendered_root: Path, work: Path) -> dict:
    """How much of the flight's fast motion the estimator's path keeps: per axis, the truth's
    high-pass part ``h`` (minus a 0.5 s quadratic Savitzky-Golay smooth of itself) and the
    gain ``<e - s, h> / <h, h>`` of the estimate ``e`` (same smooth ``s`` removed), on the
    rendered run and on the simulated-detections run (``simulated_folder``, if made)."""
    import pandas as pd
    from run import render
    from scipy.signal import savgol_filter

    truth = render(rendered_root / f"s{seed}", seed, 5.0)
    res = truth["result"]
    ts, pos = np.asarray(res.ts), np.asarray(res.position)
    out: dict = {"seed": seed}
    for tag, folder in (("rendered", rendered_root / f"s{seed}"), ("sim", work / f"sim_s{seed}")):
        f = folder / "results" / "trajectory.csv"
        if not f.is_file():
            continue
        traj = pd.read_csv(f)
        traj = traj[traj["time"] >= 0.0]
        tt = traj["time"].to_numpy(float)
        for i, q in enumerate("xyz"):
            tr = np.interp(tt, ts, pos[:, i])
            smooth = savgol_filter(tr, 15, 2)
            h, he = tr - smooth, traj[q].to_numpy(float) - smooth
            out |= {f"{q}_hp_rms_mm": float(1000 * h.std()),
                    f"{q}_gain_{tag}": float(he @ h / (h @ h)),
                    f"{q}_err_rms_mm_{tag}": float(1000 * np.sqrt(np.mean((he - h) ** 2)))}
    return out


def horizon_case(seed: int, rendered_root: Path, work: Path, stride: int, pixel_sd: float,
                 case: str) -> dict:
    """One of smoother_case's data sets (``sim``, ``white``, ``white_small``: the same noise
    draws) fitted with a growing horizon (:func:`fit_6dof_search` from run.py's informed
    starts, prefixes 15, 30, 50, 75 % of the flight, 60 LM steps each, keep 2), and the chi^2
    of the truth itself on it (the fit's model, RK4 at 4 ms: within 0.3 mm of the truth's
    1 ms path over the 5 s)."""
    import pandas as pd
    from run import START as RUN_START

    from fbtrack.transport.fit import FlightData
    from fbtrack.transport.fit6dof import AERO, _residuals, _starts, fit_6dof_search, with_aero

    folder, truth = simulated_folder(seed, rendered_root / f"s{seed}", work, pixel_sd)
    model, air, res = truth["model"], truth["air"], truth["result"]
    ts, ys = np.asarray(res.ts), np.asarray(res.ys)
    traj = pd.read_csv(folder / "results" / "trajectory.csv")
    traj = traj[traj["time"] >= 0.0].reset_index(drop=True)
    sim = FlightData.from_trajectory(traj, stride=stride)
    true_at = np.stack([np.interp(sim.times, ts, ys[:, i]) for i in range(3)], 1)
    sd = np.sqrt(np.stack([sim.covariance[:, i, i] for i in range(3)], 1))
    rng = np.random.default_rng([seed, 7301])
    white = FlightData.from_sd(sim.times, true_at + rng.normal(0, 1, sd.shape) * sd, sd)
    small = FlightData.from_sd(sim.times, true_at + rng.normal(0, 1, sd.shape) * sd / 3,
                               sd / 3)
    if case in ("pixels", "pixels_rendered"):   # detections through the oracle cameras:
        from fbtrack.io.calibration import read_calibration  # truth-made or the detector's
        from fbtrack.transport.fit6dof import PixelData

        r_dir = (folder if case == "pixels" else rendered_root / f"s{seed}") / "results"
        traj = pd.read_csv(r_dir / "trajectory.csv")
        traj = traj[traj["time"] >= 0.0].reset_index(drop=True)
        data = PixelData.from_detections(pd.read_csv(r_dir / "detections.csv"),
                                         read_calibration(r_dir / "calibration.json"),
                                         sd_px=pixel_sd, t_min=float(traj["time"].iloc[0]),
                                         path=traj, stride=stride)
    else:
        data = {"sim": sim, "white": white, "white_small": small}[case]
    k0 = int(np.argmin(np.abs(ts - data.times[0])))
    th, pbs = _starts(data, model, air, [ys[k0]], None, AERO, 0.004)
    r = np.asarray(_residuals(th[0], pbs[0]))
    out = {"seed": seed, "case": case, "chi2_at_truth": float(r @ r), "n_data": int(r.size)}
    t = time.perf_counter()
    fit = fit_6dof_search(data, with_aero(model, RUN_START), air,
                          starts=informed_starts(data, ys[k0], seed),
                          screen=(0.15, 0.3, 0.5, 0.75), keep=2, screen_steps=60,
                          max_steps=400)
    return out | score(fit, "horizon") | {"horizon_s": time.perf_counter() - t,
                                          "kept_chi2": fit.starts_chi2}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=["starts", "smoother", "pixels", "gain", "horizon"])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--sd", type=float, default=0.002)
    p.add_argument("--orientations", type=int, default=24)
    p.add_argument("--keep", type=int, default=3)
    p.add_argument("--stride", type=int, default=3)
    p.add_argument("--case", default="white_small",
                   choices=["sim", "white", "white_small", "pixels", "pixels_rendered"])
    p.add_argument("--pixel-sd", type=float, default=1.0)
    p.add_argument("--rendered", type=Path, default=Path("/tmp/transport_6dof_twin"))
    p.add_argument("--work", type=Path, default=Path("/tmp/transport_6dof_sim"))
    a = p.parse_args(argv)
    warnings.filterwarnings("ignore")
    from fbtrack.transport.integrate import enable_x64

    enable_x64()
    for seed in a.seeds:
        if a.what == "starts":
            row = starts_case(seed, a.seconds, a.sd, a.orientations, a.keep)
        elif a.what == "horizon":
            row = horizon_case(seed, a.rendered, a.work, a.stride, a.pixel_sd, a.case)
        elif a.what == "gain":
            row = gain_case(seed, a.rendered, a.work)
        elif a.what == "smoother":
            row = smoother_case(seed, a.rendered, a.work, a.stride, a.pixel_sd)
        else:
            row = pixels_case(seed, a.rendered, a.work, a.stride, a.pixel_sd)
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
