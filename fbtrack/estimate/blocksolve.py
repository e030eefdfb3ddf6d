"""O(T) solves with the block-arrow normal matrix of the smoother (a custom lineax solver).

The unknowns are a pytree ``{"traj": (T, d), "glob": (G,)}``; every residual couples at most two
neighbouring frames and any of the globals, so the Gauss-Newton matrix ``H = J^T J`` is

    H = [[A, W], [W^T, C]],   A block-tridiagonal (T blocks of d x d), W (T d, G), C (G, G).

:func:`extract_blocks` recovers the blocks from matrix-vector products only (graph colouring:
frames coloured ``t mod 3`` give 3 d probes for A, plus G probes for the border), so it works on
any lineax operator, including optimistix's damped ``[J; sqrt(lambda) I]``.
:func:`factorize` is a block Cholesky ``lax.scan`` (the RTS / information-filter recursion) with
the globals eliminated by the Schur complement ``S = C - W^T A^-1 W``; :func:`solve` and
:func:`logdet` reuse it. Cost O(T d^3 + T d^2 G + G^3). :class:`BlockArrowNormal` wraps it all
as a lineax solver returning the least-squares solution ``(A^T A)^-1 A^T b``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import lineax as lx

jax.config.update("jax_enable_x64", True)

__all__ = ["Blocks", "Factor", "extract_blocks", "factorize", "solve", "logdet", "dense_matrix",
           "BlockArrowNormal"]


class Blocks(NamedTuple):
    """The blocks of a symmetric block-arrow matrix.

    ``D`` (T, d, d) diagonal blocks, ``B`` (T-1, d, d) with ``B[t] = H[t, t+1]``, ``W`` (T, d, G)
    border, ``C`` (G, G) global block.
    """

    D: jnp.ndarray
    B: jnp.ndarray
    W: jnp.ndarray
    C: jnp.ndarray


class Factor(NamedTuple):
    """Block Cholesky factor of a block-arrow matrix.

    ``Ld`` (T, d, d) lower-triangular diagonal blocks and ``Lo`` (T-1, d, d) sub-diagonal blocks
    ``L[t+1, t]`` of ``A = L L^T``; ``Y = L^-1 W`` (T, d, G); ``Ls`` (G, G) lower Cholesky factor
    of the Schur complement ``S = C - Y^T Y``; ``ok`` whether every pivot was positive.
    """

    Ld: jnp.ndarray
    Lo: jnp.ndarray
    Y: jnp.ndarray
    Ls: jnp.ndarray
    ok: jnp.ndarray


def _probe_vectors(T: int, d: int, G: int, dtype) -> dict[str, jnp.ndarray]:
    """3 d colour probes of the frames (frame t, component k, colour t mod 3) then G unit probes
    of the globals, stacked on a leading axis of length 3 d + G."""
    t = jnp.arange(T)
    colour = (t[None, :] % 3) == jnp.arange(3)[:, None]  # (3, T)
    eye_d = jnp.eye(d, dtype=dtype)
    traj = colour[:, None, :, None].astype(dtype) * eye_d[None, :, None, :]  # (3, d, T, d)
    traj = traj.reshape(3 * d, T, d)
    traj = jnp.concatenate([traj, jnp.zeros((G, T, d), dtype)], axis=0)
    glob = jnp.concatenate([jnp.zeros((3 * d, G), dtype), jnp.eye(G, dtype=dtype)], axis=0)
    return {"traj": traj, "glob": glob}


def extract_blocks(normal_mv, T: int, d: int, G: int, dtype=jnp.float64) -> Blocks:
    """Recover the blocks of ``H`` from ``normal_mv(y) = H @ y`` (y a ``{"traj", "glob"}`` pytree).

    Valid when ``H[s, t] = 0`` for ``|s - t| > 1`` (residuals couple neighbouring frames only).
    """
    probes = _probe_vectors(T, d, G, dtype)
    out = jax.vmap(normal_mv)(probes)
    ht = out["traj"][: 3 * d].reshape(3, d, T, d)  # [colour, k, s, i] = sum_{t=c mod 3} H[si, tk]
    s = jnp.arange(T)
    # D[s][i, k] = ht[s % 3, k, s, i]
    D = jnp.transpose(ht[s % 3, :, s, :], (0, 2, 1))
    s1 = jnp.arange(T - 1)
    B = jnp.transpose(ht[(s1 + 1) % 3, :, s1, :], (0, 2, 1))  # H[s, s+1]
    W = jnp.transpose(out["traj"][3 * d:], (1, 2, 0))  # (T, d, G)
    C = out["glob"][3 * d:]
    D = 0.5 * (D + jnp.swapaxes(D, 1, 2))
    C = 0.5 * (C + C.T)
    return Blocks(D, B, W, C)


def _tri_solve(L, b, trans=False):
    return jsl.solve_triangular(L, b, lower=True, trans=1 if trans else 0)


def factorize(blocks: Blocks) -> Factor:
    """Block Cholesky of ``A`` with the Schur complement on the globals, one forward scan."""
    D, B, W, C = blocks
    L0 = jnp.linalg.cholesky(D[0])
    Y0 = _tri_solve(L0, W[0])

    def step(carry, inp):
        Lp, Yp = carry
        Dt, Bp, Wt = inp
        Lo = _tri_solve(Lp, Bp).T  # L[t, t-1] = B[t-1]^T L[t-1, t-1]^-T
        Lt = jnp.linalg.cholesky(Dt - Lo @ Lo.T)
        Yt = _tri_solve(Lt, Wt - Lo @ Yp)
        return (Lt, Yt), (Lt, Lo, Yt)

    _, (Ls_, Lo, Ys) = jax.lax.scan(step, (L0, Y0), (D[1:], B, W[1:]))
    Ld = jnp.concatenate([L0[None], Ls_], axis=0)
    Y = jnp.concatenate([Y0[None], Ys], axis=0)
    S = C - jnp.einsum("tdg,tdh->gh", Y, Y)
    S = 0.5 * (S + S.T)
    Ls = jnp.linalg.cholesky(S)
    ok = jnp.all(jnp.isfinite(Ld)) & jnp.all(jnp.isfinite(Ls))
    return Factor(Ld, Lo, Y, Ls, ok)


def forward(f: Factor, b: jnp.ndarray) -> jnp.ndarray:
    """``L^-1 b`` for b (T, d) or (T, d, k)."""
    z0 = _tri_solve(f.Ld[0], b[0])

    def step(zp, inp):
        Lt, Lo, bt = inp
        zt = _tri_solve(Lt, bt - Lo @ zp)
        return zt, zt

    _, zs = jax.lax.scan(step, z0, (f.Ld[1:], f.Lo, b[1:]))
    return jnp.concatenate([z0[None], zs], axis=0)


def backward(f: Factor, w: jnp.ndarray) -> jnp.ndarray:
    """``L^-T w`` for w (T, d) or (T, d, k)."""
    xl = _tri_solve(f.Ld[-1], w[-1], trans=True)

    def step(xn, inp):
        Lt, Lo, wt = inp  # Lo = L[t+1, t]
        xt = _tri_solve(Lt, wt - Lo.T @ xn, trans=True)
        return xt, xt

    _, xs = jax.lax.scan(step, xl, (f.Ld[:-1], f.Lo, w[:-1]), reverse=True)
    return jnp.concatenate([xs, xl[None]], axis=0)


def solve(f: Factor, bt: jnp.ndarray, bg: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Solve ``H [x; g] = [bt; bg]`` with bt (T, d), bg (G,); returns (x (T, d), g (G,))."""
    z = forward(f, bt)
    rhs = bg - jnp.einsum("tdg,td->g", f.Y, z)
    g = jsl.cho_solve((f.Ls, True), rhs)
    x = backward(f, z - jnp.einsum("tdg,g->td", f.Y, g))
    return x, g


def logdet(f: Factor) -> jnp.ndarray:
    """``log det H`` from the factor."""
    dl = jnp.diagonal(f.Ld, axis1=1, axis2=2)
    return 2.0 * jnp.sum(jnp.log(dl)) + 2.0 * jnp.sum(jnp.log(jnp.diagonal(f.Ls)))


def dense_matrix(blocks: Blocks) -> jnp.ndarray:
    """The dense ``(T d + G, T d + G)`` matrix of the blocks (for tests on small problems)."""
    D, B, W, C = blocks
    T, d, _ = D.shape
    G = C.shape[0]
    n = T * d
    H = jnp.zeros((n + G, n + G), D.dtype)
    for t in range(T):
        H = H.at[t * d:(t + 1) * d, t * d:(t + 1) * d].set(D[t])
        if t < T - 1:
            H = H.at[t * d:(t + 1) * d, (t + 1) * d:(t + 2) * d].set(B[t])
            H = H.at[(t + 1) * d:(t + 2) * d, t * d:(t + 1) * d].set(B[t].T)
    H = H.at[:n, n:].set(W.reshape(n, G))
    H = H.at[n:, :n].set(W.reshape(n, G).T)
    return H.at[n:, n:].set(C)


def _shapes(structure) -> tuple[int, int, int, Any]:
    traj, glob = structure["traj"], structure["glob"]
    T, d = traj.shape
    return T, d, glob.shape[0], traj.dtype


class BlockArrowNormal(lx.AbstractLinearSolver):
    """Least-squares solver for operators ``A`` whose normal matrix ``A^T A`` is block-arrow.

    The operator's input must be a ``{"traj": (T, d), "glob": (G,)}`` pytree; any output pytree
    works (residuals, or optimistix's damped ``(J y, sqrt(lambda) y)``). ``init`` probes ``A^T A``
    with 3 d + G vmapped products and factorizes it; ``compute`` returns ``(A^T A)^-1 A^T b``.
    A non-positive-definite normal matrix gives ``RESULTS.singular`` (never a silent NaN step).
    """

    def init(self, operator, options):
        T, d, G, dtype = _shapes(operator.in_structure())
        lin = lx.linearise(operator)
        lin_t = lin.transpose()

        def normal_mv(y):
            return lin_t.mv(lin.mv(y))

        fac = factorize(extract_blocks(normal_mv, T, d, G, dtype))
        return fac, lin_t

    def compute(self, state, vector, options):
        fac, lin_t = state
        b = lin_t.mv(vector)
        x, g = solve(fac, b["traj"], b["glob"])
        ok = fac.ok & jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(g))
        result = lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular)
        x = jnp.where(ok, x, 0.0)
        g = jnp.where(ok, g, 0.0)
        return {"traj": x, "glob": g}, result, {}

    def transpose(self, state, options):
        raise NotImplementedError("BlockArrowNormal is not meant to be differentiated through")

    def conj(self, state, options):
        return state, options

    def assume_full_rank(self):
        return True

