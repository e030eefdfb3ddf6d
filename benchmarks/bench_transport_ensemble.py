"""Benchmark of the 6-DOF transport ensemble (prints JSON): N members (default 1000) of the
built-in burning bark slab (``models/transport/bark_slab_6dof.toml``) flying T s (default 100) in
a 5 m/s horizontal wind, RK4 at fixed dt (default 2 ms), in one vmapped diffrax solve (both
batch modes of :func:`fbtrack.transport.simulate_ensemble`: the stacked state, and ``jax.vmap``
of the whole solve); compile time apart from run time; against a Python loop of single solves,
timed on ``--loop`` members (default 20) and scaled to N (stated in the JSON).

    python benchmarks/bench_transport_ensemble.py [--members 1000] [--seconds 100] [--dt 0.002]

Members differ in their cross-flow coefficients (C_N90 +-15 %, C_A0 +-10 %, C_m1 in 0.05-0.15),
initial attitude (a random tilt of ~0.3 rad) and spin (2 rad/s per body axis), seed 0. Also
reported: the pathwise error of dt over the first 2 and 5 s against dt/4 (one member), and a few
ensemble statistics at T (so that the numbers describe a real flight). Timings are wall-clock on
whatever machine runs it; the load average is in the JSON (the machine may be shared).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np


def _members(n: int, seed: int):
    import jax.numpy as jnp

    from fbtrack.transport import builtin_transport, vary
    from fbtrack.transport.dynamics6dof import quaternion_from_rotvec

    f = builtin_transport("bark_slab_6dof")
    rng = np.random.default_rng(seed)
    base = f.model
    cn90 = float(base.aero.cn90) * rng.uniform(0.85, 1.15, n)
    ca0 = float(base.aero.ca0) * rng.uniform(0.9, 1.1, n)
    cm1 = rng.uniform(0.05, 0.15, n)
    models = vary(base, lambda m: (m.aero.cn90, m.aero.ca0, m.aero.cm1), (cn90, ca0, cm1))
    y0 = np.tile(np.asarray(f.y0), (n, 1))
    for i in range(n):
        y0[i, 6:10] = np.asarray(quaternion_from_rotvec(jnp.asarray(
            rng.normal(0.0, 0.3, 3))))
    y0[:, 10:13] = rng.normal(0.0, 2.0, (n, 3))
    return models, y0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=100.0)
    ap.add_argument("--dt", type=float, default=0.002)
    ap.add_argument("--loop", type=int, default=20, help="members timed in the Python loop")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    import jax
    import jax.numpy as jnp

    from fbtrack.transport import member, simulate, simulate_ensemble
    from fbtrack.transport.dynamics3dof import UniformAir
    from fbtrack.transport.ensemble import _stacked, _vmapped
    from fbtrack.transport.integrate import enable_x64

    enable_x64()
    n, t1, dt = args.members, args.seconds, args.dt
    models, y0 = _members(n, args.seed)
    air = UniformAir((5.0, 0.0, 0.0))
    ts = np.linspace(0.0, t1, int(round(t1)) + 1)
    n_steps = int(round(t1 / dt))
    # Enough for the flight and for the 5 s accuracy probe at dt/4 (one compiled single solve).
    max_steps = max(n_steps, int(np.ceil(20.0 / dt))) + 2
    opts = dict(solver="rk4", dt=dt, max_steps=max_steps)

    # --- the ensemble, both batch modes: compile (lower + XLA) apart from the run ----------
    f64 = jnp.float64
    call = (models, jnp.asarray(y0), jnp.asarray(ts), jnp.asarray(0.0, f64), air,
            jnp.asarray(dt, f64), jnp.asarray(1e-8, f64), jnp.asarray(1e-10, f64), "rk4",
            max_steps, "reverse")
    timings, results = {}, {}
    for mode, fn in (("state", _stacked), ("solver", _vmapped)):
        t = time.perf_counter()
        compiled = fn.lower(*call).compile()
        compile_s = time.perf_counter() - t
        t = time.perf_counter()
        res = compiled(*call)
        jax.block_until_ready(res.ys)
        run_s = time.perf_counter() - t
        timings[mode] = {"compile_s": round(compile_s, 3), "run_s": round(run_s, 3),
                         "us_per_member_step": round(run_s / (n * n_steps) * 1e6, 4)}
        results[mode] = res
    res = results["state"]
    run_s = timings["state"]["run_s"]
    # Tumbling flights are chaotic: round-off differences between two equivalent programs grow
    # ~x10 per second, so equality is checked over the first 5 s (save times 0..5 s).
    early = int(np.searchsorted(ts, 5.0)) + 1

    def pos_diff(a, b) -> float:
        return float(jnp.max(jnp.abs(a[:, :early, :3] - b[:, :early, :3])))

    modes_diff = pos_diff(results["state"].ys, results["solver"].ys)
    # The public entry point gives the same numbers (a fresh trace, 2 members).
    check = simulate_ensemble(member_slice(models, 2), y0[:2], ts, air, **opts)
    same = pos_diff(check.ys, res.ys[:2])

    # --- Python loop of single solves -------------------------------------------------------
    k = min(args.loop, n)
    t = time.perf_counter()
    one = simulate(member(models, 0), y0[0], ts, air, **opts)
    jax.block_until_ready(one.ys)
    loop_first_s = time.perf_counter() - t
    t = time.perf_counter()
    loop_ys = []
    for i in range(k):
        r = simulate(member(models, i), y0[i], ts, air, **opts)
        loop_ys.append(r.ys)
    jax.block_until_ready(loop_ys)
    loop_s = time.perf_counter() - t
    loop_scaled = loop_s * n / k
    loop_vs_vmap = pos_diff(jnp.stack(loop_ys), res.ys[:k])

    # --- accuracy of dt (one member, first seconds; same compiled single solve) -------------
    ts_short = np.linspace(0.0, 5.0, len(ts))
    coarse = simulate(member(models, 0), y0[0], ts_short, air, **opts)
    fine = simulate(member(models, 0), y0[0], ts_short, air, solver="rk4", dt=dt / 4,
                    max_steps=max_steps)
    err = np.abs(np.asarray(coarse.position - fine.position)).max(axis=1)
    i2 = int(np.searchsorted(ts_short, 2.0))

    pos = np.asarray(res.position[:, -1])
    out = {
        "benchmark": "transport_ensemble_6dof",
        "model": "models/transport/bark_slab_6dof.toml (burning: flaming 7 s, burnout 28 s)",
        "air": "uniform 5 m/s along +x",
        "members": n, "flight_s": t1, "solver": "rk4 (classical, order 4), fixed step",
        "dt_s": dt, "steps": n_steps, "save_times": len(ts), "float": "float64",
        "vmap": {"batch_state": timings["state"], "batch_solver": timings["solver"],
                 "note": "state: one solve of the stacked (N, 13) state, the vector field "
                         "vmapped (the default with fixed steps); solver: jax.vmap of the "
                         "whole diffrax solve"},
        "python_loop": {
            "members_timed": k, "first_call_s_incl_compile": round(loop_first_s, 3),
            "run_s": round(loop_s, 3), "scaled_to_members_s": round(loop_scaled, 2),
            "note": f"loop of {k} single solves (compiled once), scaled by {n}/{k}"},
        "vmap_speedup_over_loop": {
            "batch_state": round(loop_scaled / timings["state"]["run_s"], 2),
            "batch_solver": round(loop_scaled / timings["solver"]["run_s"], 2)},
        "max_position_diff_m_first_5s": {
            "loop_vs_batch_state": loop_vs_vmap, "batch_state_vs_batch_solver": modes_diff,
            "public_entry_vs_compiled": same,
            "note": "chaotic tumbling amplifies round-off ~x10/s, so compared over 0-5 s"},
        "dt_accuracy": {"reference": f"rk4 at dt/4 = {dt / 4:g} s, member 0",
                        "max_position_error_m_first_2s": float(err[: i2 + 1].max()),
                        "max_position_error_m_first_5s": float(err.max())},
        "ensemble_at_end": {
            "mass_kg": float(res.mass[0, -1]),
            "drop_m_mean_sd": [float(np.mean(1.0 - pos[:, 2])), float(np.std(pos[:, 2]))],
            "downwind_m_mean_sd": [float(np.mean(pos[:, 0])), float(np.std(pos[:, 0]))],
            "crosswind_m_sd": float(np.std(pos[:, 1])),
            "rms_spin_rad_s": float(np.sqrt(np.mean(np.asarray(res.omega[:, -1]) ** 2)))},
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "load_average_1_5_15": [round(x, 2) for x in os.getloadavg()],
                    "jax": jax.__version__, "backend": jax.default_backend()},
    }
    print(json.dumps(out, indent=2))


def member_slice(models, k: int):
    """The first ``k`` members of an ensemble model."""
    import equinox as eqx
    import jax

    return jax.tree.map(lambda x: x[:k] if eqx.is_array(x) else x, models)


if __name__ == "__main__":
    main()
