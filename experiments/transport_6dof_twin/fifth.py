"""Fifth pass: why compare's 6-DOF whole-path fit stalls (seed 2), and the seeds through the fix.

``capture``: run ``fbtrack compare --model 6dof``'s search (the phases free, both coefficient
starts of ``fourth.py``) up to the whole-path fit, and pickle the kept starts there (each
(theta, problem) entering ``fit6dof._finish``) to ``<work>/s<seed>/fifth_kept.pkl``.
``whole``: from those, run the whole-path Levenberg-Marquardt fit in a given variant
(``--variant``) and print per start: chi^2, steps, converged, the coefficients.

    nice python experiments/transport_6dof_twin/fifth.py capture --seed 2
    nice python experiments/transport_6dof_twin/fifth.py whole --seed 2 --variant chunked
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

STIFF = (("cm1", 3.0), ("damping_cd", 10.0))


class _Captured(Exception):
    pass


def capture(seed: int, work: Path, stride: int = 3, n_orientations: int = 12) -> Path:
    """Pickle the kept starts entering the whole-path fit of compare's search."""
    from fbtrack.compare import SearchSettings, compare_transport_model
    from fbtrack.transport import fit6dof

    folder = work / f"s{seed}"
    out = folder / "fifth_kept.pkl"

    def grab(current, free, rtol, atol, max_steps, n_starts, chunk=None):
        with open(out, "wb") as f:
            pickle.dump({"current": [(np.asarray(th), pb) for th, pb in current],
                         "free": free}, f)
        raise _Captured

    real = fit6dof._finish
    fit6dof._finish = grab
    t = time.perf_counter()
    try:
        compare_transport_model(folder / "experiment.toml", "6dof",
                                out_dir=folder / "compare_6dof_fifth", stride=stride,
                                search=SearchSettings(n_orientations=n_orientations,
                                                      free_burning=True,
                                                      guess_factors=((), STIFF)))
    except _Captured:
        pass
    finally:
        fit6dof._finish = real
    print(json.dumps({"seed": seed, "capture_s": time.perf_counter() - t, "file": str(out)}))
    return out


def _trace(**kw):
    import jax

    jax.debug.print("TRACE {} {} {} {}", kw["num_steps"][1], kw["accepted_steps"][1],
                    kw["loss_last_accepted_step"][1], kw["step_size"][1])


def solve_variant(theta0, pb, rtol, atol, max_steps, scaled: bool, trace: bool):
    """LM on ``theta / s`` (``s`` 1 / the Jacobian's column norms at the start: Marquardt's
    scaling frozen there) or on ``theta``; with a per-step trace (step, accepted, loss,
    step size) where asked."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    from fbtrack.transport import fit6dof

    @eqx.filter_jit
    def run(theta0, pb):
        if scaled:
            col = jnp.linalg.norm(jax.jacfwd(fit6dof._residuals)(theta0, pb), axis=0)
            s = 1.0 / jnp.maximum(col, 1e-6 * jnp.max(col))
        else:
            s = jnp.ones_like(theta0)
        solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol,
                                         verbose=_trace if trace else False)
        sol = optx.least_squares(lambda u, a: fit6dof._residuals(u * s, a), solver,
                                 theta0 / s, args=pb, max_steps=max_steps, throw=False)
        theta = sol.value * s
        cov, chi2, logdet = fit6dof._laplace(theta, pb)
        return (theta, sol.result == optx.RESULTS.successful, sol.stats["num_steps"], chi2,
                cov, logdet)

    return run(theta0, pb)


def whole(seed: int, work: Path, variant: str, max_steps: int, which: list[int]) -> None:
    """The whole-path fit of each captured start in ``variant``."""
    import jax.numpy as jnp

    from fbtrack.transport import fit6dof
    from fbtrack.transport.integrate import enable_x64

    enable_x64()
    d = pickle.loads((work / f"s{seed}" / "fifth_kept.pkl").read_bytes())
    free = d["free"]
    nf = len(free)
    for i, (theta, pb) in enumerate(d["current"]):
        if which and i not in which:
            continue
        t = time.perf_counter()
        if variant == "chunked":     # the library's whole-path fit as it was
            out = fit6dof._solve_chunked(jnp.asarray(theta), pb, 1e-8, 1e-8, max_steps, 60)
        elif variant == "one":       # one LM run, no restarts of the damping
            out = fit6dof._solve(jnp.asarray(theta), pb, 1e-8, 1e-8, max_steps)
        elif variant in ("scaled", "trace", "trace_scaled"):
            out = solve_variant(jnp.asarray(theta), pb, 1e-8, 1e-8, max_steps,
                                variant != "trace", variant.startswith("trace"))
        else:
            raise SystemExit(f"unknown variant {variant}")
        th = np.asarray(out[0])
        coef = fit6dof._natural_np(th[:nf], free, np.asarray(pb.fixed))
        print(json.dumps({"seed": seed, "start": i, "variant": variant,
                          "chi2": float(out[3]), "steps": int(out[2]),
                          "converged": bool(out[1]), "s": time.perf_counter() - t,
                          **{n: float(c) for n, c in zip(free, coef, strict=True)}}),
              flush=True)


def truth_start(seed: int, work: Path, max_steps: int, true_air: bool = False) -> None:
    """The whole-path fit (scaled LM) in compare's model and air (``true_air``: the truth's
    air instead) from the truth: its state at the data's first time, its coefficients and
    burning phases."""
    import equinox as eqx
    import jax.numpy as jnp
    from run import TRUE, render

    from fbtrack.transport import fit6dof
    from fbtrack.transport.integrate import enable_x64

    enable_x64()
    d = pickle.loads((work / f"s{seed}" / "fifth_kept.pkl").read_bytes())
    free = d["free"]
    nf = len(free)
    theta, pb = d["current"][0]
    truth = render(work / f"s{seed}", seed, 5.0)
    ts, ys = np.asarray(truth["result"].ts), np.asarray(truth["result"].ys)
    k0 = int(np.argmin(np.abs(ts - float(pb.t[0]))))
    y = ys[k0]
    values = TRUE | fit6dof.burn_values(truth["model"])
    th0 = np.concatenate([fit6dof._to_scale(free, values), y[0:6], np.zeros(3), y[10:13]])
    pb = eqx.tree_at(lambda p: p.q_ref, pb, jnp.asarray(y[6:10] / np.linalg.norm(y[6:10])))
    if true_air:
        pb = eqx.tree_at(lambda p: p.air, pb, truth["air"])
    r0 = np.asarray(fit6dof._residuals(jnp.asarray(th0), pb))
    print(json.dumps({"seed": seed, "t_truth": float(ts[k0]), "t0": float(pb.t[0]),
                      "chi2_truth_in_compare_model": float(np.sum(r0[:-len(th0)] ** 2))}),
          flush=True)
    for scaled in (True,):
        t = time.perf_counter()
        out = solve_variant(jnp.asarray(th0), pb, 1e-8, 1e-8, max_steps, scaled, False)
        coef = fit6dof._natural_np(np.asarray(out[0])[:nf], free, np.asarray(pb.fixed))
        print(json.dumps({"seed": seed, "from": "truth", "scaled": scaled,
                          "air": "true" if true_air else "compare's",
                          "chi2": float(out[3]), "steps": int(out[2]),
                          "converged": bool(out[1]), "s": time.perf_counter() - t,
                          **{n: float(c) for n, c in zip(free, coef, strict=True)}}),
              flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=["capture", "whole", "truth"])
    p.add_argument("--seed", type=int, default=2)
    p.add_argument("--variant", default="chunked")
    p.add_argument("--max-steps", type=int, default=400)
    p.add_argument("--which", type=int, nargs="*", default=[])
    p.add_argument("--true-air", action="store_true", help="truth: fly in the true air")
    p.add_argument("--work", type=Path, default=Path("/tmp/transport_6dof_twin3"))
    a = p.parse_args(argv)
    warnings.filterwarnings("ignore")
    if a.what == "capture":
        capture(a.seed, a.work)
    elif a.what == "truth":
        truth_start(a.seed, a.work, a.max_steps, a.true_air)
    else:
        whole(a.seed, a.work, a.variant, a.max_steps, a.which)
    return 0


if __name__ == "__main__":
    sys.exit(main())
