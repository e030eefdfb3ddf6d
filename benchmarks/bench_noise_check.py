"""Benchmark of the noise-scale check (prints JSON): at T frames x 3 cameras (drag model), the
time of the noise EM alone and of the marginal-likelihood probes after it
(:func:`fbtrack.estimate.noise.check_noise_scales`), their ratio, the MAP solve for scale, and
how far the probes moved the log marginal likelihood.

    python benchmarks/bench_noise_check.py [--frames 3000] [--seed 0]

The probes cost two warm-started MAP solves and Laplace factorisations per process-noise scale
(five for the drag model), more where EM had stopped short. Wall-clock on whatever machine runs
it; run it on a quiet machine for numbers to compare.
"""

from __future__ import annotations

import argparse
import json
import time


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)

    from bench_estimate import _case  # the same synthetic flight as the MAP benchmark

    from fbtrack._jax import enable_x64
    from fbtrack.estimate.data import build_problem, initial_states, prepare_run
    from fbtrack.estimate.map import solve_map
    from fbtrack.estimate.noise import check_noise_scales, estimate_noise
    from fbtrack.estimate.settings import FitSettings

    enable_x64()
    st = FitSettings()
    tunnel, flight, det, cal = _case(a.frames, a.seed)
    run = prepare_run(det, cal, tunnel, flight.fan_log, "drag")
    pb, y0, _ = build_problem([run], [initial_states(run, tunnel, "drag")], tunnel, "drag", st)

    def solve(q, y):
        return solve_map(q, y, st.solver, 100 * st.rtol, 100 * st.atol, st.max_steps,
                         10 * st.gn_tol)

    t = time.perf_counter()
    res = solve_map(pb, y0, st.solver, st.rtol, st.atol)
    t_first = time.perf_counter() - t
    t = time.perf_counter()
    res = solve_map(pb, y0, st.solver, st.rtol, st.atol)
    t_map = time.perf_counter() - t
    t = time.perf_counter()
    nf = estimate_noise(pb, res.y, solve, st.noise_iterations)
    t_em = time.perf_counter() - t
    t = time.perf_counter()
    chk = check_noise_scales(nf, solve, list(run.cameras), max_em=st.noise_iterations)
    t_chk = time.perf_counter() - t
    print(json.dumps({"frames": len(run.times), "map_compile_plus_run_s": t_first,
                      "map_s": t_map, "em_s": t_em, "em_steps": nf.em_steps,
                      "check_s": t_chk, "check_over_em": t_chk / t_em,
                      "check_over_map": t_chk / t_map,
                      "log_marginal_em": nf.history[-1] if nf.history else None,
                      "log_marginal_checked": chk.log_marginal, "status": chk.status,
                      "converged": chk.converged}, indent=1))


if __name__ == "__main__":
    main()
