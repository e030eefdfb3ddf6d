"""Benchmark of the AR(1) pixel-error model against white errors (prints JSON): MAP and Laplace
time at ``--frames`` (default 3000) x 3 cameras, the two problems solved alternately so that
both see the same load on a shared machine, and their ratio (issue 12's limit: AR(1) at most
1.3x the white model's MAP time).

    python benchmarks/bench_error_model.py [--frames 3000] [--repeats 5] [--rho 0.6]

One synthetic flight (:mod:`fbtrack.estimate.simulate`: the drag model's brand, 1 px errors,
AR(1) with coefficient ``--rho`` from frame to frame, dropouts, occlusion gaps, outliers); both
problems are built from the same detections, the AR(1) one with its coefficients at the true
value (the noise EM is not timed: it is the same number of MAP solves either way, each of the
cost timed here).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def _problem(frames: int, seed: int, rho: float, error_model: str):
    import equinox as eqx
    import jax.numpy as jnp

    from fbtrack.estimate import FitSettings
    from fbtrack.estimate.data import build_problem, initial_states, prepare_run
    from fbtrack.estimate.simulate import (
        calibration_with_errors,
        detections_from_flight,
        simulate_flight,
    )
    from fbtrack.models import load_rig, load_tunnel

    tunnel, rig = load_tunnel(), load_rig()
    flight = simulate_flight(tunnel, seconds=(frames - 1) / 30.0, seed=seed, substeps=4)
    det = detections_from_flight(flight, rig.cameras, seed=seed, tunnel=tunnel, pixel_rho=rho)
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.001, seed)
    settings = FitSettings(pad_multiple=128, error_model=error_model, pixel_rho=rho)
    run = prepare_run(det, cal, tunnel, flight.fan_log, "drag")
    pb, y0, _ = build_problem([run], [initial_states(run, tunnel, "drag")], tunnel, "drag",
                              settings)
    pb = eqx.tree_at(lambda p: p.robust, pb, jnp.asarray(1.0))  # Cauchy, as fit's final solve
    return pb, y0, settings


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=3000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--rho", type=float, default=0.6)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    import jax

    from fbtrack._jax import enable_x64
    from fbtrack.estimate.laplace import laplace
    from fbtrack.estimate.map import solve_map

    enable_x64()
    cases = {m: _problem(a.frames, a.seed, a.rho, m) for m in ("white", "ar1")}
    out: dict = {"benchmark": "error_model", "frames": a.frames, "rho": a.rho}
    times: dict = {m: {"map": [], "laplace": [], "steps": None} for m in cases}
    first: dict = {}
    for m, (pb, y0, s) in cases.items():  # compile (timed with the first run)
        t = time.perf_counter()
        res = solve_map(pb, y0, s.solver, s.rtol, s.atol)
        first[m] = time.perf_counter() - t
        times[m]["steps"] = int(res.steps)
        jax.block_until_ready(laplace(res.y, pb).marg.P)
    for _ in range(a.repeats):  # alternate: the same load on both
        for m, (pb, y0, s) in cases.items():
            t = time.perf_counter()
            res = solve_map(pb, y0, s.solver, s.rtol, s.atol)
            times[m]["map"].append(time.perf_counter() - t)
            t = time.perf_counter()
            jax.block_until_ready(laplace(res.y, pb).marg.P)
            times[m]["laplace"].append(time.perf_counter() - t)
    for m in cases:
        out[m] = {"map_s": float(np.median(times[m]["map"])),
                  "map_per_step_s": float(np.median(times[m]["map"])) / times[m]["steps"],
                  "steps": times[m]["steps"],
                  "laplace_s": float(np.median(times[m]["laplace"])),
                  "compile_plus_first_s": first[m]}
    pair = np.array(times["ar1"]["map"]) / np.array(times["white"]["map"])
    out["ratio_map"] = out["ar1"]["map_s"] / out["white"]["map_s"]
    out["ratio_map_median_of_pairs"] = float(np.median(pair))
    out["ratio_map_per_step"] = out["ar1"]["map_per_step_s"] / out["white"]["map_per_step_s"]
    out["ratio_laplace"] = out["ar1"]["laplace_s"] / out["white"]["laplace_s"]
    out["limit"] = 1.3
    json.dump(out, sys.stdout, indent=1, default=float)
    print()


if __name__ == "__main__":
    main()
