"""Laplace (Gauss-Newton) posterior at the MAP, from the same block-arrow factorisation, O(T).

- globals: ``Sigma_gg = S^-1`` (S the Schur complement);
- frames: ``P_t = (A^-1)_tt + V_t S^-1 V_t^T`` with ``V = A^-1 W``; ``(A^-1)_tt`` and the lag-one
  blocks ``(A^-1)_{t,t+1}`` by the selected-inversion (RTS covariance) recursion;
- ``log det H = sum_t log|L_tt|^2 + log|S|``, giving the Laplace log marginal likelihood
  ``-cost - 1/2 log det H + (n/2) log 2 pi`` (unnormalised by the residual whitening).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from fbtrack._jax import enable_x64
from fbtrack.estimate.blocksolve import (
    Blocks,
    Factor,
    LocalJacobians,
    backward,
    blocks_from_local,
    factorize,
    local_jacobians,
    logdet,
)
from fbtrack.estimate.model import Problem, residuals

__all__ = ["Marginals", "Laplace", "normal_blocks", "marginals", "laplace", "frame_sd"]


class Marginals(NamedTuple):
    """Posterior covariances: ``P`` (T, d, d) per frame, ``P_next`` (T-1, d, d) with
    ``P_next[t] = Cov(x_t, x_{t+1})``, ``P_glob`` (G, G), ``cross`` (T, d, G) = Cov(x_t, glob),
    ``logdet`` of the Gauss-Newton matrix."""

    P: jnp.ndarray
    P_next: jnp.ndarray
    P_glob: jnp.ndarray
    cross: jnp.ndarray
    logdet: jnp.ndarray


def normal_blocks(y: dict, pb: Problem) -> tuple[Blocks, dict, LocalJacobians]:
    """Blocks of ``J^T J`` at ``y``, the residuals there and the local Jacobians."""
    enable_x64()
    r, lin = jax.linearize(lambda yy: residuals(yy, pb), y)
    T, d = y["traj"].shape
    G = y["glob"].shape[0]
    lj = local_jacobians(lin, T, d, G)
    return blocks_from_local(lj, T, d, G), r, lj


def marginals(f: Factor) -> Marginals:
    """Marginal covariances from a factor (see the module docstring)."""
    T, d, _ = f.Ld.shape
    eye = jnp.eye(d, dtype=f.Ld.dtype)
    inv_last = jsl.solve_triangular(f.Ld[-1], eye, lower=True)
    S_last = inv_last.T @ inv_last

    def step(Sn, inp):
        Lt, Lo = inp  # Lo = L[t+1, t]
        Linv = jsl.solve_triangular(Lt, eye, lower=True)
        M = Linv.T @ Lo.T  # L_tt^-T L_{t+1,t}^T
        S_tn = -M @ Sn
        S_tt = Linv.T @ Linv - M @ S_tn.T
        S_tt = 0.5 * (S_tt + S_tt.T)
        return S_tt, (S_tt, S_tn)

    _, (S_tt, S_tn) = jax.lax.scan(step, S_last, (f.Ld[:-1], f.Lo), reverse=True)
    A_tt = jnp.concatenate([S_tt, S_last[None]], axis=0)
    V = backward(f, f.Y)  # A^-1 W, (T, d, G)
    G = f.Ls.shape[0]
    Sg = jsl.cho_solve((f.Ls, True), jnp.eye(G, dtype=f.Ls.dtype))
    VS = jnp.einsum("tdg,gh->tdh", V, Sg)
    P = A_tt + jnp.einsum("tdg,teg->tde", VS, V)
    P_next = S_tn + jnp.einsum("tdg,teg->tde", VS[:-1], V[1:])
    return Marginals(P, P_next, Sg, -VS, logdet(f))


class Laplace(NamedTuple):
    """The Gauss-Newton posterior at a point: ``factor``, ``marg`` (:class:`Marginals`),
    ``blocks`` of ``J^T J``, ``local`` Jacobians, ``residuals``."""

    factor: Factor
    marg: Marginals
    blocks: Blocks
    local: LocalJacobians
    residuals: dict


@eqx.filter_jit
def _laplace(y, pb):
    # The structured Jacobian (no probes); ``normal_blocks`` (generic probes) gives the same.
    from fbtrack.estimate.jacobian import direct_local_jacobians, direct_normal

    r, blocks, _, _ = direct_normal(y, pb)
    _, lj = direct_local_jacobians(y, pb)
    f = factorize(blocks)
    return f, marginals(f), blocks, lj, r


def laplace(y: dict, pb: Problem) -> Laplace:
    """Factor, marginals, blocks and local Jacobians of the Gauss-Newton posterior at ``y``."""
    enable_x64()
    return Laplace(*_laplace(y, pb))


def frame_sd(m: Marginals) -> np.ndarray:
    """Per-frame marginal standard deviations (T, d)."""
    return np.sqrt(np.clip(np.diagonal(np.asarray(m.P), axis1=1, axis2=2), 0, None))
