"""emcee over the weakly identified physical globals with the path (and cameras) marginalised.

Sampled: the air-mapping coefficients (``drag``) or g (``ballistic``), in prior-whitened units. For
each proposal theta the rest of the unknowns (path, v_T(t), camera refinements) are moved to their
conditional mode by one Gauss-Newton step from the MAP with the Jacobian frozen at the MAP (one
block-arrow factorisation shared by every walker and step), and the log posterior is the Laplace
approximation ``-cost(x*(theta), theta) - 1/2 log det H`` with ``log det H`` frozen too (it changes
little over the posterior of theta; the data term carries the shape). Walkers are evaluated
together (``vectorize=True`` with ``jax.vmap``). Diagnostics: acceptance fraction, integrated
autocorrelation time (per parameter, from the walker-averaged autocorrelation), effective sample
size, and ``converged`` = chain length at least 50 tau and ESS >= the target."""

from __future__ import annotations

import sys
import time as _time
from dataclasses import dataclass

import emcee
import jax
import jax.numpy as jnp
import numpy as np

from fbtrack.estimate.blocksolve import Blocks, apply_transpose, factorize, solve
from fbtrack.estimate.laplace import Laplace, Marginals, marginals
from fbtrack.estimate.model import Problem, physical_globals, process_residuals

jax.config.update("jax_enable_x64", True)

__all__ = ["McmcResult", "InnerModel", "inner_model", "run_emcee", "propagate"]


@dataclass
class McmcResult:
    """``chain`` (steps, walkers, ndim) whitened; ``log_prob`` (steps, walkers); ``samples``
    (N, ndim) post burn-in, thinned, whitened; ``acceptance`` mean fraction; ``tau`` (ndim,) in
    steps; ``ess``; ``converged``; ``burn``, ``thin``; ``seconds``; ``evaluations``."""

    chain: np.ndarray
    log_prob: np.ndarray
    samples: np.ndarray
    acceptance: float
    tau: np.ndarray
    ess: float
    converged: bool
    burn: int
    thin: int
    seconds: float
    evaluations: int
    message: str = ""


@dataclass
class InnerModel:
    """The frozen inner problem: ``theta_idx`` (k,) the sampled globals, ``keep`` the other
    globals, the MAP ``y``, the factor of the inner Gauss-Newton matrix and its marginals
    (covariances conditional on theta)."""

    pb: Problem
    y: dict
    theta_idx: np.ndarray
    keep: np.ndarray
    factor: object
    marg: Marginals
    fn: object


def inner_model(pb: Problem, y: dict, lap: Laplace, theta_idx: np.ndarray) -> InnerModel:
    """Factorise the Gauss-Newton matrix without the sampled globals and compile the batched
    conditional-mode function ``fn(thetas (n, k)) -> (log_post (n,), traj (n, T, d),
    glob (n, G))``.

    With the Jacobian frozen at the MAP, the conditional minimum over the other unknowns is one
    Gauss-Newton step: ``cost(theta) = 1/2 |r(x_map, theta)|^2 - 1/2 g^T H^-1 g`` with
    ``g = J^T r(x_map, theta)``. Only the process residuals and the prior of theta depend on
    theta, and ``J^T r(x_map, theta_map) = 0`` at the MAP, so ``g = J_proc^T (r_proc(theta) -
    r_proc(theta_map))``: one cheap residual evaluation and one O(T) solve per walker.
    """
    G = pb.G
    theta_idx = np.asarray(theta_idx, int)
    keep = np.setdiff1d(np.arange(G), theta_idx)
    b = lap.blocks
    sub = Blocks(b.D, b.B, b.W[:, :, keep], b.C[np.ix_(keep, keep)])
    f_in = factorize(sub)
    marg = marginals(f_in)
    ti, kp = jnp.asarray(theta_idx), jnp.asarray(keep)
    r_map = lap.residuals
    traj = y["traj"]
    c_rest = 0.5 * sum(jnp.sum(v * v) for k, v in r_map.items() if k != "proc")
    c_rest = c_rest - 0.5 * jnp.sum(y["glob"][ti] ** 2)
    lj = lap.local
    zeros = {k: jnp.zeros_like(v) for k, v in r_map.items()}

    def one(theta):
        glob = y["glob"].at[ti].set(theta)
        coef, g = physical_globals(glob, pb)
        proc = process_residuals(traj, coef, g, pb)
        delta = dict(zeros, proc=proc - r_map["proc"])
        gt, gg = apply_transpose(lj, delta)
        dx, dg = solve(f_in, gt, gg[kp])
        c = (c_rest + 0.5 * jnp.sum(theta ** 2) + 0.5 * jnp.sum(proc ** 2)
             - 0.5 * (jnp.sum(gt * dx) + jnp.sum(gg[kp] * dg)))
        valid = jnp.isfinite(c) & (coef[0] > 0) & (coef[2] > 0) & (g > 0)
        return (jnp.where(valid, -c, -jnp.inf), traj - dx, glob.at[kp].add(-dg))

    fn = jax.jit(jax.vmap(one))
    return InnerModel(pb, y, theta_idx, keep, f_in, marg, fn)


def run_emcee(inner: InnerModel, theta0: np.ndarray, theta_sd: np.ndarray, walkers: int = 16,
              target_ess: int = 1000, min_steps: int = 300, max_steps: int = 6000,
              max_seconds: float = 120.0, seed: int = 0, progress: bool = True,
              chunk: int = 100) -> McmcResult:
    """Run emcee until ESS >= ``target_ess`` and the chain is >= 50 tau long (or the step/time
    budget ends; then ``converged`` is False and ``message`` says why)."""
    ndim = len(theta0)
    walkers = max(walkers, 2 * ndim + 2)
    walkers += walkers % 2
    rng = np.random.default_rng(seed)
    p0 = theta0[None, :] + 0.3 * theta_sd[None, :] * rng.standard_normal((walkers, ndim))
    n_eval = [0]

    def logp(th):
        n_eval[0] += len(th)
        return np.asarray(inner.fn(jnp.asarray(th))[0])

    sampler = emcee.EnsembleSampler(walkers, ndim, logp, vectorize=True)
    sampler.random_state = np.random.RandomState(int(rng.integers(2**31))).get_state()
    try:
        from tqdm import tqdm

        bar = tqdm(total=max_steps, desc="emcee", file=sys.stderr, disable=not progress,
                   leave=False)
    except ImportError:  # pragma: no cover
        bar = None
    t0 = _time.perf_counter()
    state = p0
    message = ""
    tau = np.full(ndim, np.nan)
    ess = 0.0
    while True:
        state = sampler.run_mcmc(state, chunk, progress=False)
        if bar is not None:
            bar.update(chunk)
        n = sampler.iteration
        chain = sampler.get_chain()
        tau = emcee.autocorr.integrated_time(chain, tol=0, quiet=True)
        tmax = float(np.nanmax(tau)) if np.all(np.isfinite(tau)) else float(n)
        burn = min(int(np.ceil(3 * tmax)), n // 2)
        ess = (n - burn) * walkers / max(tmax, 1.0)
        long_enough = n >= 50 * tmax
        if n >= min_steps and long_enough and ess >= target_ess:
            break
        if n >= max_steps:
            message = f"stopped at the step limit ({max_steps})"
            break
        if _time.perf_counter() - t0 > max_seconds:
            message = f"stopped at the time limit ({max_seconds:.0f} s)"
            break
    if bar is not None:
        bar.close()
    seconds = _time.perf_counter() - t0
    chain = sampler.get_chain()
    lp = sampler.get_log_prob()
    tmax = float(np.nanmax(tau))
    burn = min(int(np.ceil(3 * tmax)), sampler.iteration // 2)
    thin = max(1, int(tmax // 2))
    samples = sampler.get_chain(discard=burn, thin=thin, flat=True)
    converged = bool(sampler.iteration >= 50 * tmax and ess >= target_ess)
    if not converged and not message:
        message = "chain shorter than 50 autocorrelation times"
    return McmcResult(chain, lp, samples, float(np.mean(sampler.acceptance_fraction)), tau,
                      float(ess), converged, burn, thin, seconds, n_eval[0], message)


def propagate(inner: InnerModel, thetas: np.ndarray, batch: int = 8
              ) -> tuple[np.ndarray, np.ndarray]:
    """Conditional modes (S, T, d) and globals (S, G) for posterior samples ``thetas`` (S, k)."""
    S = len(thetas)
    pad = (-S) % batch
    th = np.concatenate([thetas, np.repeat(thetas[-1:], pad, axis=0)]) if pad else thetas
    trajs, globs = [], []
    for a in range(0, len(th), batch):
        _, tr, gl = inner.fn(jnp.asarray(th[a:a + batch]))
        trajs.append(np.asarray(tr))
        globs.append(np.asarray(gl))
    return np.concatenate(trajs)[:S], np.concatenate(globs)[:S]
