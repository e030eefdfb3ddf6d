"""The structured (block-arrow) solve against dense linear algebra, to machine precision."""

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest

from fbtrack.estimate.blocksolve import (
    BlockArrowNormal,
    Blocks,
    apply_transpose,
    blocks_from_local,
    dense_matrix,
    extract_blocks,
    factorize,
    local_jacobians,
    logdet,
    solve,
)
from fbtrack.estimate.laplace import marginals

from .conftest import assert_structured_matches

# Many small fits, compile-bound: XLA's passes off (tests/conftest.py).
pytestmark = pytest.mark.xla_fast_compile


def _random_arrow(T, d, G, seed):
    """A random residual function whose Jacobian couples neighbouring frames and the globals."""
    rng = np.random.default_rng(seed)
    A0 = rng.normal(size=(T, 4, d))
    A1 = rng.normal(size=(T - 1, 5, d))
    A2 = rng.normal(size=(T - 1, 5, d))
    Ag = rng.normal(size=(T, 4, G))
    Pg = rng.normal(size=(G + 2, G))

    def fn(y):
        x, g = y["traj"], y["glob"]
        obs = jnp.einsum("tkd,td->tk", A0, x) + jnp.einsum("tkg,g->tk", Ag, g)
        proc = jnp.einsum("tkd,td->tk", A1, x[:-1]) + jnp.einsum("tkd,td->tk", A2, x[1:])
        return {"obs": obs, "proc": proc, "prior": Pg @ g}

    return fn


@pytest.mark.parametrize("T,d,G,seed", [(7, 3, 2, 0), (12, 7, 5, 1), (12, 7, 5, 2)])
def test_structured_equals_dense(T, d, G, seed):
    fn = _random_arrow(T, d, G, seed)
    y0 = {"traj": jnp.zeros((T, d)), "glob": jnp.zeros(G)}
    r0, lin = jax.linearize(fn, y0)
    lin_t = jax.linear_transpose(lin, y0)
    blocks = jax.jit(lambda: extract_blocks(lambda v: lin_t(lin(v))[0], T, d, G))()
    local = jax.jit(lambda: blocks_from_local(local_jacobians(lin, T, d, G), T, d, G))()
    for a, b in zip(blocks, local, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-11)
    H = np.asarray(dense_matrix(jax.tree_util.tree_map(np.asarray, blocks)))
    # Dense J^T J from the full Jacobian, unknowns ordered (traj frame by frame, then glob).
    def flat_fn(v):
        y = {"traj": v[:T * d].reshape(T, d), "glob": v[T * d:]}
        return jnp.concatenate([jnp.ravel(leaf) for leaf in jax.tree_util.tree_leaves(fn(y))])

    J = np.asarray(jax.jacfwd(flat_fn)(jnp.zeros(T * d + G)))
    np.testing.assert_allclose(H, J.T @ J, rtol=1e-12, atol=1e-11)
    f = jax.jit(factorize)(blocks)
    assert bool(f.ok)
    rng = np.random.default_rng(seed + 10)
    bt, bg = rng.normal(size=(T, d)), rng.normal(size=G)
    x, g = jax.jit(solve)(f, jnp.asarray(bt), jnp.asarray(bg))
    ref = np.linalg.solve(J.T @ J, np.concatenate([bt.ravel(), bg]))
    np.testing.assert_allclose(np.concatenate([np.ravel(x), np.ravel(g)]), ref, rtol=1e-9,
                               atol=1e-10)
    np.testing.assert_allclose(float(logdet(f)), np.linalg.slogdet(J.T @ J)[1], rtol=1e-12)
    m = jax.jit(marginals)(f)
    Hinv = np.linalg.inv(J.T @ J)
    n = T * d
    for t in range(T):
        np.testing.assert_allclose(m.P[t], Hinv[t * d:(t + 1) * d, t * d:(t + 1) * d],
                                   rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(m.cross[t], Hinv[t * d:(t + 1) * d, n:], rtol=1e-8,
                                   atol=1e-12)
    for t in range(T - 1):
        np.testing.assert_allclose(m.P_next[t], Hinv[t * d:(t + 1) * d, (t + 1) * d:(t + 2) * d],
                                   rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(m.P_glob, Hinv[n:, n:], rtol=1e-8, atol=1e-12)


def test_lineax_solver_matches_dense_least_squares():
    T, d, G = 9, 4, 3
    fn = _random_arrow(T, d, G, 5)
    y0 = {"traj": jnp.zeros((T, d)), "glob": jnp.zeros(G)}
    op = lx.FunctionLinearOperator(fn, jax.eval_shape(lambda: y0))
    rng = np.random.default_rng(3)
    b = jax.tree_util.tree_map(lambda s: jnp.asarray(rng.normal(size=s.shape)),
                               jax.eval_shape(fn, y0))
    sol = jax.jit(lambda bb: lx.linear_solve(op, bb, BlockArrowNormal()).value)(b)
    ref = jax.jit(lambda bb: lx.linear_solve(op, bb, lx.Normal(lx.Cholesky())).value)(b)
    for k in ("traj", "glob"):
        np.testing.assert_allclose(sol[k], ref[k], rtol=1e-10, atol=1e-12)


def test_singular_matrix_is_flagged_not_nan():
    T, d, G = 5, 2, 1
    D = jnp.tile(jnp.eye(d), (T, 1, 1)).at[2].set(jnp.zeros((d, d)))
    blocks = Blocks(D, jnp.zeros((T - 1, d, d)), jnp.zeros((T, d, G)), jnp.eye(G))
    assert not bool(jax.jit(factorize)(blocks).ok)


def _real_problem(tunnel, rig, model, n_runs=1, seconds=1.0, pad=16, offset="auto",
                  ar1=False):
    """A short simulated flight (one or two runs) as a Problem at a perturbed point
    (``offset``: the centre-offset setting; "on" adds its 3 states per frame; ``ar1``: AR(1)
    pixel errors with a different coefficient per run and camera, some detections dropped so
    that chains restart)."""
    import equinox as eqx

    from fbtrack.estimate import FitSettings
    from fbtrack.estimate.data import build_problem, initial_states, prepare_run
    from fbtrack.estimate.simulate import detections_from_flight, simulate_flight
    from fbtrack.io.calibration import Calibration

    cal = Calibration.from_rig(rig, rotation_sd=np.deg2rad(0.05), translation_sd=1e-3)
    runs = []
    for k in range(n_runs):
        flight = simulate_flight(tunnel, seconds=seconds, seed=7 + k,
                                 model="ballistic" if model == "ballistic" else "drag")
        det = detections_from_flight(flight, rig.cameras, seed=7 + k, tunnel=tunnel,
                                     gap_seconds=0.0)
        runs.append(prepare_run(det, cal, tunnel, flight.fan_log, model))
    pb, y0, _ = build_problem(runs, [initial_states(r, tunnel, model) for r in runs], tunnel,
                              model, FitSettings(pad_multiple=pad, centre_offset=offset))
    pb = eqx.tree_at(lambda p: p.robust, pb, jnp.asarray(1.0))  # Cauchy: the scale matters
    rng = np.random.default_rng(3)
    if ar1:
        rho = rng.uniform(-0.3, 0.9, size=np.asarray(pb.sigma).shape)
        mask = np.asarray(pb.mask).copy()
        mask[rng.random(mask.shape) < 0.15] = 0.0
        pb = eqx.tree_at(lambda p: (p.obs_rho, p.mask), pb, (jnp.asarray(rho), jnp.asarray(mask)),
                         is_leaf=lambda x: x is None)
    y = {"traj": y0["traj"] + 1e-3 * rng.standard_normal(y0["traj"].shape),
         "glob": jnp.asarray(0.5 * rng.standard_normal(y0["glob"].shape))}
    return pb, y


# Each variant is its own compilation (~7 s cold). The white pixel errors are checked on the
# drag and kinematic models; the ballistic model's process Jacobians with AR(1) errors (its
# process part does not depend on the error model); the centre offset with AR(1) errors, which
# runs every offset branch of jacobian.py that white errors do (the chains' first frames keep
# the white "obs" term, and 15 % dropped detections make many of them) plus the AR(1) ones.
@pytest.mark.parametrize("model,n_runs,offset,ar1", [
    ("drag", 2, "auto", False), ("kinematic", 1, "auto", False), ("drag", 2, "on", True),
    ("ballistic", 1, "auto", True)])
def test_direct_jacobians_equal_the_probes(tunnel, rig, model, n_runs, offset, ar1):
    """The structured Jacobian (no probes) equals the generic probes, and its normal equations
    the generic blocks, to rounding: every model, two runs (per-run cameras), Cauchy loss, the
    drag model with the centre offset's 3 states, and AR(1) pixel errors (innovations coupling
    neighbouring frames, chains restarting at gaps)."""
    import equinox as eqx

    from fbtrack.estimate.jacobian import direct_local_jacobians, direct_normal
    from fbtrack.estimate.laplace import normal_blocks

    pb, y = _real_problem(tunnel, rig, model, n_runs, offset=offset, ar1=ar1)
    assert pb.d == y["traj"].shape[1] == (14 if offset == "on" else pb.d)

    @eqx.filter_jit
    def both(y, pb):
        return normal_blocks(y, pb), direct_local_jacobians(y, pb)[1], direct_normal(y, pb)

    (blocks, r, lj), lj2, (_, b3, bt, bg) = both(y, pb)
    assert lj.kinds == lj2.kinds
    assert ("obs_ar" in r) == ar1 and (not ar1 or float(jnp.max(jnp.abs(r["obs_ar"]))) > 0)
    assert_structured_matches(lj, lj2, blocks, b3)
    gt, gg = apply_transpose(lj, r)
    np.testing.assert_allclose(bt, gt, rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(gt))))
    np.testing.assert_allclose(bg, gg, rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(gg))))


def test_block_gauss_newton_reaches_the_same_map(tunnel, rig):
    """The structured Gauss-Newton (Anderson-accelerated, stopping at an RMS step of 1e-4
    posterior sd) lands within 1e-3 posterior sd of the converged MAP (tolerance 1e-10) on every
    unknown, from a perturbed start, with a Cauchy loss."""
    from fbtrack.estimate.laplace import frame_sd, laplace
    from fbtrack.estimate.map import solve_map

    # 10 s padded to 384 frames: the shapes of test_fit's fits, so the compilations are shared.
    pb, y = _real_problem(tunnel, rig, "drag", 1, seconds=10.0, pad=128)
    gn = solve_map(pb, y, "gn")
    # max_steps as in every other solve: the same compilation (it is a static argument).
    tight = solve_map(pb, y, "gn", tol=1e-10)
    assert gn.ok and 2 <= gn.steps < tight.steps
    lap = laplace(tight.y, pb)
    sd = frame_sd(lap.marg)
    err = np.abs(np.asarray(gn.y["traj"]) - np.asarray(tight.y["traj"])) / sd
    assert err.max() < 1e-3, err.max()
    sdg = np.sqrt(np.diag(np.asarray(lap.marg.P_glob)))
    assert np.max(np.abs(np.asarray(gn.y["glob"]) - np.asarray(tight.y["glob"])) / sdg) < 1e-3
    # The tight solve is a stationary point: the gradient is ~0 in posterior-sd units.
    assert abs(gn.cost - tight.cost) <= 1e-8 * tight.cost + 1e-6
