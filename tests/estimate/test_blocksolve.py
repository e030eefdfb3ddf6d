"""The structured (block-arrow) solve against dense linear algebra, to machine precision."""

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest

from fbtrack.estimate.blocksolve import (
    BlockArrowNormal,
    Blocks,
    blocks_from_local,
    dense_matrix,
    extract_blocks,
    factorize,
    local_jacobians,
    logdet,
    solve,
)
from fbtrack.estimate.laplace import marginals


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
    H = np.asarray(jax.jit(dense_matrix)(blocks))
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
