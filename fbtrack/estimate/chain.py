"""A linear smoother over a chain of states, for starting paths consistent with a process model.

:func:`chain_smoother` solves the banded least-squares problem of a linear state chain with
position measurements (one banded Cholesky, O(T k^3): the linear RTS smoother);
:func:`robust_chain` runs it twice, the second time without the measurements far off the first
smooth path (a wrong detection makes a wrong triangulation). The process models
(:mod:`fbtrack.estimate.models`) use it for their starting paths.
"""

from __future__ import annotations

import numpy as np

__all__ = ["chain_smoother", "robust_chain"]


def chain_smoother(P: np.ndarray, N: np.ndarray, c: np.ndarray, meas: np.ndarray,
                   meas_w: np.ndarray) -> np.ndarray:
    """Least squares over a chain of states x_t (T, k): minimise
    ``sum_t |P_t x_{t+1} + N_t x_t - c_t|^2 + sum_t meas_w_t (x_t[0] - meas_t)^2``.

    ``P``, ``N`` (T-1, k, k), ``c`` (T-1, k), ``meas``, ``meas_w`` (T,) (weight 0: no
    measurement). The normal matrix is block-tridiagonal, i.e. banded with 2k - 1 off-diagonals,
    so this is one O(T k^3) banded Cholesky (a linear RTS smoother)."""
    from scipy.linalg import solveh_banded

    T, k = len(meas), P.shape[-1]
    D = np.zeros((T, k, k))
    D[:-1] += np.einsum("tji,tjl->til", N, N)
    D[1:] += np.einsum("tji,tjl->til", P, P)
    D[:, 0, 0] += meas_w
    O = np.einsum("tji,tjl->til", P, N)  # block (t+1, t)
    rhs = np.zeros((T, k))
    rhs[:-1] += np.einsum("tji,tj->ti", N, c)
    rhs[1:] += np.einsum("tji,tj->ti", P, c)
    rhs[:, 0] += meas_w * np.nan_to_num(meas)
    # A tiny ridge, relative to the diagonal, keeps a chain without measurements solvable.
    D += np.eye(k) * 1e-12 * np.maximum(np.abs(np.einsum("tii->t", D)), 1.0)[:, None, None]
    u = 2 * k - 1
    ab = np.zeros((u + 1, T * k))
    base = np.arange(T) * k
    for a in range(k):
        for b in range(a, k):
            ab[u + a - b, base + b] = D[:, a, b]
        for b in range(k):  # upper entries of block (t, t+1): rows t k + a, columns (t+1) k + b
            ab[u + a - k - b, base[1:] + b] = O[:, b, a]
    return solveh_banded(ab, rhs.reshape(-1)).reshape(T, k)


def robust_chain(P, N, c, meas, sig) -> tuple[np.ndarray, np.ndarray]:
    """:func:`chain_smoother` on position measurements of sd ``sig`` m, twice: the second time
    without the measurements more than 5 robust sd (or 5 ``sig``) off the first smooth path
    (a wrong detection makes a wrong triangulation). Returns (states (T, k), used (T,))."""
    ok = np.isfinite(meas)
    w = np.where(ok, 1.0 / sig ** 2, 0.0)
    x = chain_smoother(P, N, c, meas, w)
    d = np.where(ok, meas - x[:, 0], 0.0)
    if ok.sum() > 10:
        scale = max(1.4826 * float(np.median(np.abs(d[ok]))), sig)
        keep = ok & (np.abs(d) < 5.0 * scale)
        if keep.sum() >= 2 and not keep[ok].all():
            x = chain_smoother(P, N, c, meas, np.where(keep, 1.0 / sig ** 2, 0.0))
            ok = keep
    return x, ok
