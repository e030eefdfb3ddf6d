"""Benchmark of the estimator (prints JSON): MAP time at 3000 and 6000 frames x 3 cameras
(compile time separately; median and min of ``--repeats`` solves, the two sizes interleaved),
their ratios, Laplace marginals, emcee to the target ESS, peak memory.

    python benchmarks/bench_estimate.py [--frames 3000] [--mcmc-seconds 20] [--ess 1000]
        [--model drag]

Synthetic flights from :mod:`fbtrack.estimate.simulate` (a brand in the tunnel, 1 px noise,
dropouts, occlusion gaps, outliers), fitted with ``--model`` (a registered motion model,
:mod:`fbtrack.estimate.models`; default drag). Timings are wall-clock on whatever machine runs
it.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np


def _case(frames: int, seed: int):
    from fbtrack.estimate.simulate import (
        calibration_with_errors,
        detections_from_flight,
        simulate_flight,
    )
    from fbtrack.models import load_rig, load_tunnel

    tunnel, rig = load_tunnel(), load_rig()
    flight = simulate_flight(tunnel, seconds=(frames - 1) / 30.0, seed=seed, substeps=4)
    det = detections_from_flight(flight, rig.cameras, seed=seed, tunnel=tunnel)
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.001, seed)
    return tunnel, flight, det, cal


def _map_setup(frames: int, seed: int, settings, model: str = "drag") -> dict:
    """Build one flight's problem and compile (first solve, timed with its compilation)."""
    from fbtrack.estimate.data import build_problem, initial_states, prepare_run
    from fbtrack.estimate.map import solve_map

    tunnel, flight, det, cal = _case(frames, seed)
    run = prepare_run(det, cal, tunnel, flight.fan_log, model)
    pb, y0, _ = build_problem([run], [initial_states(run, tunnel, model)], tunnel, model,
                              settings)
    t = time.perf_counter()
    res = solve_map(pb, y0, settings.solver, settings.rtol, settings.atol)
    return {"run": run, "flight": flight, "pb": pb, "y0": y0, "res": res,
            "first": time.perf_counter() - t, "times": []}


def _time_once(case: dict, settings) -> None:
    from fbtrack.estimate.map import solve_map

    t = time.perf_counter()
    case["res"] = solve_map(case["pb"], case["y0"], settings.solver, settings.rtol,
                            settings.atol)
    case["times"].append(time.perf_counter() - t)


def _map_report(case: dict) -> dict:
    import jax

    from fbtrack.estimate.laplace import laplace

    res, pb, run, flight = case["res"], case["pb"], case["run"], case["flight"]
    t = time.perf_counter()
    lap = laplace(res.y, pb)
    jax.block_until_ready(lap.marg.P)
    lap_first = time.perf_counter() - t
    t = time.perf_counter()
    lap = laplace(res.y, pb)
    jax.block_until_ready(lap.marg.P)
    lap_run = time.perf_counter() - t
    T = len(run.times)
    err = np.asarray(res.y["traj"])[:T, :3] - flight.position[run.frames]
    runs = case["times"]
    return {"frames": T, "padded": pb.T, "steps": res.steps, "ok": res.ok,
            "map_compile_plus_run_s": case["first"], "map_s": float(np.median(runs)),
            "map_min_s": float(np.min(runs)), "map_runs_s": [round(x, 4) for x in runs],
            "laplace_compile_plus_run_s": lap_first, "laplace_s": lap_run,
            "position_rms_mm": (1000 * np.sqrt((err ** 2).mean(0))).round(3).tolist()}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=3000)
    p.add_argument("--mcmc-frames", type=int, default=601, help="a 20 s standard flight")
    p.add_argument("--ess", type=int, default=1000)
    p.add_argument("--mcmc-seconds", type=float, default=120.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--solvers", default="lm,gn", help="comma-separated: lm, gn")
    p.add_argument("--skip-mcmc", action="store_true")
    p.add_argument("--repeats", type=int, default=5, help="timed MAP solves per size")
    p.add_argument("--centre-offset", choices=("auto", "on", "off"), default="auto",
                   help="the centre-offset states (auto: off here, point detections; on: "
                        "3 more states per frame, as for a blob detector's output)")
    p.add_argument("--model", default="drag", help="the motion model fitted (default drag)")
    a = p.parse_args(argv)
    from fbtrack._jax import enable_x64
    from fbtrack.estimate import FitSettings, fit

    enable_x64()

    out: dict = {"benchmark": "estimate", "centre_offset": a.centre_offset, "model": a.model}
    for solver in a.solvers.split(","):
        settings = FitSettings(pad_multiple=128, solver=solver, centre_offset=a.centre_offset)
        c1 = _map_setup(a.frames, a.seed, settings, a.model)
        c2 = _map_setup(2 * a.frames, a.seed + 1, settings, a.model)
        # Interleaved, so that both sizes see the same load on a shared machine.
        for _ in range(a.repeats):
            _time_once(c1, settings)
            _time_once(c2, settings)
        m1, m2 = _map_report(c1), _map_report(c2)
        pair = np.array(c2["times"]) / np.array(c1["times"])
        out[f"map_{solver}"] = {str(a.frames): m1, str(2 * a.frames): m2,
                                "ratio_2x_frames": m2["map_s"] / m1["map_s"],
                                "ratio_2x_frames_min": m2["map_min_s"] / m1["map_min_s"],
                                "ratio_2x_frames_median_of_pairs": float(np.median(pair)),
                                "laplace_over_map": m1["laplace_s"] / m1["map_s"]}
    if a.skip_mcmc:
        out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        json.dump(out, sys.stdout, indent=1, default=float)
        print()
        return
    tunnel, flight, det, cal = _case(a.mcmc_frames, a.seed + 2)
    t = time.perf_counter()
    res = fit(det, cal, tunnel, flight.fan_log, model=a.model, mcmc=True, progress=False,
              settings=FitSettings(target_ess=a.ess, max_seconds=a.mcmc_seconds,
                                   air_level="joint"))  # emcee over the air mapping
    out["fit_with_mcmc"] = {"frames": a.mcmc_frames, "total_s": time.perf_counter() - t,
                            "timings_s": res.timings, "diagnostics": res.diagnostics,
                            "evaluations": res.mcmc.evaluations,
                            "ess_per_s": res.mcmc.ess / res.mcmc.seconds}
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    json.dump(out, sys.stdout, indent=1, default=float)
    print()


if __name__ == "__main__":
    main()
