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

#: Frames per iteration of the O(T) scans (unrolling amortises the loop overhead on CPU).
UNROLL = 2

__all__ = ["Blocks", "Factor", "LocalJacobians", "local_jacobians", "blocks_from_local",
           "apply_transpose", "extract_blocks", "factorize", "solve", "logdet", "dense_matrix",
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


def _probe_vectors(T: int, d: int, G: int, dtype, colours: int = 3) -> dict[str, jnp.ndarray]:
    """``colours`` d colour probes of the frames (frame t, component k, colour t mod colours)
    then G unit probes of the globals, stacked on a leading axis of length colours d + G."""
    t = jnp.arange(T)
    colour = (t[None, :] % colours) == jnp.arange(colours)[:, None]  # (colours, T)
    eye_d = jnp.eye(d, dtype=dtype)
    traj = colour[:, None, :, None].astype(dtype) * eye_d[None, :, None, :]
    traj = traj.reshape(colours * d, T, d)
    traj = jnp.concatenate([traj, jnp.zeros((G, T, d), dtype)], axis=0)
    glob = jnp.concatenate([jnp.zeros((colours * d, G), dtype), jnp.eye(G, dtype=dtype)],
                           axis=0)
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


class LocalJacobians(NamedTuple):
    """Per-frame pieces of a Jacobian, recovered from forward-mode products only.

    Residual leaves are classified by their leading axis: length T (``frame`` leaves, row t
    depends on frame t and the globals), length T-1 (``pair`` leaves, row t depends on frames
    t, t+1 and the globals), anything else (``global`` leaves, the globals only). For each leaf
    (in tree order): ``kind`` and arrays ``(Jx (T, m, d), Jg (T, m, G))`` (frame),
    ``(J0, J1 (T-1, m, d), Jg (T-1, m, G))`` (pair) or ``(Jg (m, G),)`` (global).
    """

    kinds: tuple
    parts: tuple
    treedef: Any


def local_jacobians(mv, T: int, d: int, G: int, dtype=jnp.float64) -> LocalJacobians:
    """Local Jacobians of a linear map ``mv`` (``{"traj", "glob"}`` -> residual pytree) from
    2 d + G vmapped forward products (frames coloured t mod 2: a row couples frames t and t + 1
    at most, which never share a colour, so each row sees at most one probed frame per
    colour; the normal matrix's blocks in :func:`extract_blocks` need 3 colours, J does not)."""
    if G >= T - 1:
        raise ValueError(f"block-arrow layout needs fewer globals ({G}) than frames - 1 ({T - 1})")
    nc = 2
    probes = _probe_vectors(T, d, G, dtype, colours=nc)
    out = jax.vmap(mv)(probes)
    leaves, treedef = jax.tree_util.tree_flatten(out)
    kinds, parts = [], []
    t = jnp.arange(T)
    k = jnp.arange(d)
    for leaf in leaves:
        n = leaf.shape[0]
        L0 = leaf.shape[1] if leaf.ndim > 1 else 0
        flat = leaf.reshape(n, L0, -1) if leaf.ndim > 2 else leaf.reshape(n, L0, 1)
        if leaf.ndim >= 2 and L0 == T:
            idx = (t % nc)[:, None] * d + k[None, :]  # (T, d)
            Jx = jnp.transpose(flat[idx, t[:, None], :], (0, 2, 1))  # (T, m, d)
            Jg = jnp.transpose(flat[nc * d:], (1, 2, 0))  # (T, m, G)
            kinds.append("frame")
            parts.append((Jx, Jg))
        elif leaf.ndim >= 2 and L0 == T - 1:
            s = t[:-1]
            J0 = jnp.transpose(flat[(s % nc)[:, None] * d + k[None, :], s[:, None], :],
                               (0, 2, 1))
            J1 = jnp.transpose(flat[((s + 1) % nc)[:, None] * d + k[None, :], s[:, None], :],
                               (0, 2, 1))
            Jg = jnp.transpose(flat[nc * d:], (1, 2, 0))
            kinds.append("pair")
            parts.append((J0, J1, Jg))
        else:
            Jg = leaf[nc * d:].reshape(G, -1).T  # (m, G)
            kinds.append("global")
            parts.append((Jg,))
    return LocalJacobians(tuple(kinds), tuple(parts), treedef)


def blocks_from_local(lj: LocalJacobians, T: int, d: int, G: int, dtype=jnp.float64) -> Blocks:
    """``J^T J`` in block-arrow form from local Jacobians."""
    D = jnp.zeros((T, d, d), dtype)
    B = jnp.zeros((T - 1, d, d), dtype)
    W = jnp.zeros((T, d, G), dtype)
    C = jnp.zeros((G, G), dtype)
    for kind, p in zip(lj.kinds, lj.parts, strict=True):
        if kind == "frame":
            Jx, Jg = p
            D = D + jnp.einsum("tmi,tmj->tij", Jx, Jx)
            W = W + jnp.einsum("tmi,tmg->tig", Jx, Jg)
            C = C + jnp.einsum("tmg,tmh->gh", Jg, Jg)
        elif kind == "pair":
            J0, J1, Jg = p
            D = D.at[:-1].add(jnp.einsum("tmi,tmj->tij", J0, J0))
            D = D.at[1:].add(jnp.einsum("tmi,tmj->tij", J1, J1))
            B = B + jnp.einsum("tmi,tmj->tij", J0, J1)
            W = W.at[:-1].add(jnp.einsum("tmi,tmg->tig", J0, Jg))
            W = W.at[1:].add(jnp.einsum("tmi,tmg->tig", J1, Jg))
            C = C + jnp.einsum("tmg,tmh->gh", Jg, Jg)
        else:
            (Jg,) = p
            C = C + Jg.T @ Jg
    return Blocks(D, B, W, C)


def apply_transpose(lj: LocalJacobians, vector) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``J^T b`` from local Jacobians: returns (traj part (T, d), glob part (G,))."""
    leaves = jax.tree_util.tree_leaves(vector)
    bt, bg = None, None
    for kind, p, b in zip(lj.kinds, lj.parts, leaves, strict=True):
        if kind == "frame":
            Jx, Jg = p
            bb = b.reshape(b.shape[0], -1)
            xt = jnp.einsum("tmi,tm->ti", Jx, bb)
            xg = jnp.einsum("tmg,tm->g", Jg, bb)
        elif kind == "pair":
            J0, J1, Jg = p
            bb = b.reshape(b.shape[0], -1)
            a0 = jnp.einsum("tmi,tm->ti", J0, bb)
            a1 = jnp.einsum("tmi,tm->ti", J1, bb)
            xt = jnp.concatenate([a0, a0[:1] * 0], 0) + jnp.concatenate([a1[:1] * 0, a1], 0)
            xg = jnp.einsum("tmg,tm->g", Jg, bb)
        else:
            (Jg,) = p
            xt = None
            xg = Jg.T @ b.reshape(-1)
        if xt is not None:
            bt = xt if bt is None else bt + xt
        bg = xg if bg is None else bg + xg
    return bt, bg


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

    _, (Ls_, Lo, Ys) = jax.lax.scan(step, (L0, Y0), (D[1:], B, W[1:]), unroll=UNROLL)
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

    _, zs = jax.lax.scan(step, z0, (f.Ld[1:], f.Lo, b[1:]), unroll=UNROLL)
    return jnp.concatenate([z0[None], zs], axis=0)


def backward(f: Factor, w: jnp.ndarray) -> jnp.ndarray:
    """``L^-T w`` for w (T, d) or (T, d, k)."""
    xl = _tri_solve(f.Ld[-1], w[-1], trans=True)

    def step(xn, inp):
        Lt, Lo, wt = inp  # Lo = L[t+1, t]
        xt = _tri_solve(Lt, wt - Lo.T @ xn, trans=True)
        return xt, xt

    _, xs = jax.lax.scan(step, xl, (f.Ld[:-1], f.Lo, w[:-1]), reverse=True,
                         unroll=UNROLL)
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

    The operator's input must be a ``{"traj": (T, d), "glob": (G,)}`` pytree; its output leaves
    follow the layout of :class:`LocalJacobians` (residuals, or optimistix's damped
    ``(J y, sqrt(lambda) y)``, both do). ``init`` recovers the local Jacobians with 3 d + G
    vmapped forward products (no transpose needed) and factorizes ``A^T A``; ``compute`` returns
    ``(A^T A)^-1 A^T b``.
    A non-positive-definite normal matrix gives ``RESULTS.singular`` (never a silent NaN step).
    """

    def init(self, operator, options):
        T, d, G, dtype = _shapes(operator.in_structure())
        lj = local_jacobians(operator.mv, T, d, G, dtype)
        fac = factorize(blocks_from_local(lj, T, d, G, dtype))
        return fac, lj

    def compute(self, state, vector, options):
        fac, lj = state
        bt, bg = apply_transpose(lj, vector)
        x, g = solve(fac, bt, bg)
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

