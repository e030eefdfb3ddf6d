"""emcee over the weakly identified physical globals with the path (and cameras) marginalised.

Sampled: the process model's physical globals (the air-mapping coefficients of the tunnel-drag
models, g of the ballistic ones, ...), in prior-whitened units; a proposal the model calls
unphysical (:meth:`~fbtrack.estimate.models.AbstractProcessModel.valid`) has no density. For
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
from tqdm import tqdm

from fbtrack._jax import enable_x64
from fbtrack.estimate.blocksolve import Blocks, apply_transpose, factorize, logdet, solve
from fbtrack.estimate.laplace import Laplace, Marginals, marginals
from fbtrack.estimate.model import (
    Problem,
    inlier_rows_of,
    physical_globals,
    process_residuals,
    whitened_reprojection,
)

__all__ = ["McmcResult", "InnerModel", "NoiseScales", "noise_scales", "n_walkers",
           "inner_model", "run_emcee", "propagate"]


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
    (covariances conditional on theta at the MAP noise scales), and the sampled noise scales
    ``noise`` (:class:`NoiseScales`, or None)."""

    pb: Problem
    y: dict
    theta_idx: np.ndarray
    keep: np.ndarray
    factor: object
    marg: Marginals
    fn: object
    noise: NoiseScales | None = None


@dataclass
class NoiseScales:
    """The noise scales sampled beside the physical globals, each as a whitened log-factor
    ``u`` (the last E entries of a walker's position): ``labels`` (E,) tuples
    ``("pixel_sigma", run, camera)`` or ``("process_scale", group)`` with group ``lateral``,
    ``vertical`` or ``log_vt``; ``map_value`` (E,) the MAP (EM) value (px for pixel sigmas,
    1 for the process scales, which multiply the fitted process noise sd); ``step`` (E,) the log
    scale of one unit of ``u`` (about the posterior sd of the log, 1/sqrt(2n)); ``counts`` (E,)
    the scalar residuals each scale whitens. Physical value = ``map_value * exp(step * u)``."""

    labels: list[tuple]
    map_value: np.ndarray
    step: np.ndarray
    counts: np.ndarray

    def physical(self, u: np.ndarray) -> np.ndarray:
        """Scales (S, E) from whitened samples ``u`` (S, E)."""
        return self.map_value[None, :] * np.exp(self.step[None, :] * np.asarray(u))


def inlier_rows(pb: Problem, y: dict) -> jnp.ndarray:
    """(T, C) bool: observed frames whose whitened error at ``y`` is within 2k sigma (k the
    robust threshold; with the gross-error mixture, inlier responsibility above one half), the
    rows the pixel sigmas are estimated from (as in the noise EM); the
    others are outliers, whose robust loss is held fixed when a sigma is sampled."""
    e = whitened_reprojection(y["traj"], y["glob"], pb)
    return (pb.mask > 0) & inlier_rows_of(jnp.sum(e * e, axis=-1), pb)


def noise_scales(pb: Problem, y: dict) -> NoiseScales:
    """The pixel sigma of every (run, camera) with observations and one multiplier per
    process-noise group of the model (``pb.process.noise_groups``: rows of its process
    residual) with active rows, at the MAP ``y``."""
    mask = np.asarray(inlier_rows(pb, y))
    run = np.asarray(pb.run)
    sigma = np.asarray(pb.sigma, float)
    labels, values, counts = [], [], []
    for r in range(pb.n_runs):
        for c in range(pb.n_cams):
            n = 2 * int(np.sum(mask[run == r, c]))
            if n:
                labels.append(("pixel_sigma", r, c))
                values.append(sigma[r, c])
                counts.append(n)
    n_pairs = int(np.sum(np.asarray(pb.proc_w) > 0))
    for group, rows in pb.process.noise_groups.items():
        if n_pairs:
            labels.append(("process_scale", group))
            values.append(1.0)
            counts.append(n_pairs * len(rows))
    counts_a = np.asarray(counts, float)
    return NoiseScales(labels, np.asarray(values, float), 1.0 / np.sqrt(2.0 * counts_a),
                       counts_a)


def _leaf_index(lj) -> dict[str, int]:
    """Position of each residual group among the local Jacobians' leaves."""
    return jax.tree_util.tree_unflatten(lj.treedef, list(range(len(lj.kinds))))


def _reweighted_blocks(base: Blocks, lj, leaf: dict[str, int], w_obs: jnp.ndarray,
                       w_proc: jnp.ndarray) -> Blocks:
    """``base`` plus the Gauss-Newton blocks of the observation rows times ``w_obs`` (T, m_o)
    and of the process rows times ``w_proc`` (m_p,): the change of ``J^T J`` when those rows'
    whitening is scaled by ``sqrt(1 + w)``."""
    D, B, W, C = base
    Jx, Jg = lj.parts[leaf["obs"]]
    D = D + jnp.einsum("tmi,tm,tmj->tij", Jx, w_obs, Jx)
    W = W + jnp.einsum("tmi,tm,tmg->tig", Jx, w_obs, Jg)
    C = C + jnp.einsum("tmg,tm,tmh->gh", Jg, w_obs, Jg)
    J0, J1, Jp = lj.parts[leaf["proc"]]
    D = D.at[:-1].add(jnp.einsum("tmi,m,tmj->tij", J0, w_proc, J0))
    D = D.at[1:].add(jnp.einsum("tmi,m,tmj->tij", J1, w_proc, J1))
    B = B + jnp.einsum("tmi,m,tmj->tij", J0, w_proc, J1)
    W = W.at[:-1].add(jnp.einsum("tmi,m,tmg->tig", J0, w_proc, Jp))
    W = W.at[1:].add(jnp.einsum("tmi,m,tmg->tig", J1, w_proc, Jp))
    C = C + jnp.einsum("tmg,m,tmh->gh", Jp, w_proc, Jp)
    return Blocks(D, B, W, C)


def inner_model(pb: Problem, y: dict, lap: Laplace, theta_idx: np.ndarray,
                sample_noise: bool = False) -> InnerModel:
    """Factorise the Gauss-Newton matrix without the sampled globals and compile the batched
    conditional-mode function ``fn(thetas (n, k [+ E])) -> (log_post (n,), traj (n, T, d),
    glob (n, G))``.

    With the Jacobian frozen at the MAP, the conditional minimum over the other unknowns is one
    Gauss-Newton step: ``cost(theta) = 1/2 |r(x_map, theta)|^2 - 1/2 g^T H^-1 g`` with
    ``g = J^T r(x_map, theta)``. Only the process residuals and the prior of theta depend on
    theta, and ``J^T r(x_map, theta_map) = 0`` at the MAP, so ``g = J_proc^T (r_proc(theta) -
    r_proc(theta_map))``: one cheap residual evaluation and one O(T) solve per walker.

    ``sample_noise``: the last E entries of theta are the noise scales (:func:`noise_scales`:
    pixel sigma per run and camera, process-noise multipliers). A scale s whitens its rows by
    1/s, so the rows' Jacobian and residuals scale by ``a = s_map / s``; ``H(theta)`` is
    refactorised per walker (O(T)), and the log posterior gains the Gaussian normalisation
    ``n log a`` of its n rows and ``-1/2 log det H(theta)`` (no longer constant). Pixel sigmas
    scale the inlier rows only (:func:`inlier_rows`); outliers keep their MAP robust loss.
    """
    enable_x64()
    G = pb.G
    theta_idx = np.asarray(theta_idx, int)
    keep = np.setdiff1d(np.arange(G), theta_idx)
    b = lap.blocks
    sub = Blocks(b.D, b.B, b.W[:, :, keep], b.C[np.ix_(keep, keep)])
    f_in = factorize(sub)
    marg = marginals(f_in)
    ti, kp = jnp.asarray(theta_idx), jnp.asarray(keep)
    k = len(theta_idx)
    r_map = lap.residuals
    traj = y["traj"]
    c_rest = 0.5 * sum(jnp.sum(v * v) for kk, v in r_map.items() if kk not in ("proc", "obs"))
    c_rest = c_rest - 0.5 * jnp.sum(y["glob"][ti] ** 2)
    c_obs = 0.5 * jnp.sum(r_map["obs"] ** 2)  # the pixel rows' cost at the MAP noise scales
    lj = lap.local
    zeros = {kk: jnp.zeros_like(v) for kk, v in r_map.items()}
    r_obs = r_map["obs"]
    T, C = r_obs.shape[:2]
    noise = noise_scales(pb, y) if sample_noise else None
    if noise is not None:
        leaf = _leaf_index(lj)
        obs_r = np.array([lab[1] for lab in noise.labels if lab[0] == "pixel_sigma"], int)
        obs_c = np.array([lab[2] for lab in noise.labels if lab[0] == "pixel_sigma"], int)
        n_obs = len(obs_r)
        m_p = r_map["proc"].shape[1]
        # (E_proc, m_p) 0/1: which process rows each group's multiplier scales.
        groups = [lab[1] for lab in noise.labels if lab[0] == "process_scale"]
        proc_sel = np.zeros((len(groups), m_p))
        for j, g_name in enumerate(groups):
            proc_sel[j, list(pb.process.noise_groups[g_name])] = 1.0
        proc_sel_j = jnp.asarray(proc_sel)
        step = jnp.asarray(noise.step)
        counts = jnp.asarray(noise.counts)
        lj_keep = lj._replace(parts=tuple(
            tuple(p[:-1]) + (p[-1][..., keep],) for p in lj.parts))
        run = jnp.asarray(pb.run)
        obs_r_j, obs_c_j = jnp.asarray(obs_r), jnp.asarray(obs_c)
        # Inliers' rows scale with a pixel-sigma factor a (residual and Jacobian); outliers
        # keep their robust loss: the sigmas describe the inliers, as in the noise EM (under
        # Huber's loss taken as a density, a few gross outliers would inflate them).
        inlier = inlier_rows(pb, y)

    def one(theta):
        glob = y["glob"].at[ti].set(theta[:k])
        phys = physical_globals(glob, pb)
        proc = process_residuals(traj, phys, pb)
        if noise is None:
            delta = dict(zeros, proc=proc - r_map["proc"])
            gt, gg = apply_transpose(lj, delta)
            dx, dg = solve(f_in, gt, gg[kp])
            c = (c_rest + c_obs + 0.5 * jnp.sum(theta ** 2) + 0.5 * jnp.sum(proc ** 2)
                 - 0.5 * (jnp.sum(gt * dx) + jnp.sum(gg[kp] * dg)))
            valid = jnp.isfinite(c) & pb.process.valid(phys)
            return (jnp.where(valid, -c, -jnp.inf), traj - dx, glob.at[kp].add(-dg))
        u = theta[k:]
        a = jnp.exp(-step * u)                      # s_map / s per scale
        a_obs = jnp.ones((pb.n_runs, C)).at[obs_r_j, obs_c_j].set(a[:n_obs])[run]  # (T, C)
        omega = jnp.where(inlier, a_obs, 1.0)  # each frame's factor on its residual and Jacobian
        a2_rows = jnp.repeat(omega ** 2, 2, axis=1)                # (T, 2C), rows (c, xy)
        b2_rows = jnp.ones(m_p) + proc_sel_j.T @ (a[n_obs:] ** 2 - 1.0)   # (m_p,)
        blocks = _reweighted_blocks(sub, lj_keep, leaf, a2_rows - 1.0, b2_rows - 1.0)
        f = factorize(blocks)
        r_obs_flat = r_obs.reshape(T, -1)
        delta = dict(zeros, obs=((a2_rows - 1.0) * r_obs_flat).reshape(r_obs.shape),
                     proc=b2_rows * proc - r_map["proc"])
        gt, gg = apply_transpose(lj, delta)
        dx, dg = solve(f, gt, gg[kp])
        c = (c_rest + 0.5 * jnp.sum(theta[:k] ** 2) + 0.5 * jnp.sum(b2_rows * proc ** 2)
             + 0.5 * jnp.sum(a2_rows * r_obs_flat ** 2)
             - 0.5 * (jnp.sum(gt * dx) + jnp.sum(gg[kp] * dg)))
        log_norm = jnp.sum(counts * jnp.log(a))      # sum of n log(s_map / s)
        lp = -c + log_norm - 0.5 * logdet(f)
        valid = jnp.isfinite(lp) & f.ok & pb.process.valid(phys)
        return (jnp.where(valid, lp, -jnp.inf), traj - dx, glob.at[kp].add(-dg))

    fn = jax.jit(jax.vmap(one))
    return InnerModel(pb, y, theta_idx, keep, f_in, marg, fn, noise)


def n_walkers(walkers: int, ndim: int) -> int:
    """Walkers emcee runs: at least ``2 ndim + 2``, an even number (two half-batches)."""
    n = max(walkers, 2 * ndim + 2)
    return n + n % 2


def run_emcee(inner: InnerModel, theta0: np.ndarray, theta_sd: np.ndarray, walkers: int = 16,
              target_ess: int = 1000, min_steps: int = 300, max_steps: int = 6000,
              max_seconds: float = 120.0, seed: int = 0, progress: bool = True,
              chunk: int = 100) -> McmcResult:
    """Run emcee until ESS >= ``target_ess`` and the chain is >= 50 tau long (or the step/time
    budget ends; then ``converged`` is False and ``message`` says why)."""
    enable_x64()
    ndim = len(theta0)
    walkers = n_walkers(walkers, ndim)
    rng = np.random.default_rng(seed)
    p0 = theta0[None, :] + 0.3 * theta_sd[None, :] * rng.standard_normal((walkers, ndim))
    n_eval = [0]

    n_bad = [0]

    def logp(th):
        n_eval[0] += len(th)
        lp = np.asarray(inner.fn(jnp.asarray(th))[0], float)
        # A point where the conditional mode or its factorisation fails has no density: -inf
        # (emcee rejects the move) rather than NaN (which stalls the chain and its tau).
        bad = ~np.isfinite(lp)
        n_bad[0] += int(bad.sum())
        return np.where(bad, -np.inf, lp)

    sampler = emcee.EnsembleSampler(walkers, ndim, logp, vectorize=True)
    sampler.random_state = np.random.RandomState(int(rng.integers(2**31))).get_state()
    bar = tqdm(total=max_steps, desc="emcee", file=sys.stderr, disable=not progress,
               leave=False)
    t0 = _time.perf_counter()
    state = p0
    message = ""
    tau = np.full(ndim, np.nan)
    ess = 0.0
    while True:
        state = sampler.run_mcmc(state, chunk, progress=False)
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
    bar.close()
    seconds = _time.perf_counter() - t0
    chain = sampler.get_chain()
    lp = sampler.get_log_prob()
    finite_tau = bool(np.all(np.isfinite(tau)))
    tmax = float(np.max(tau)) if finite_tau else float(sampler.iteration)
    burn = min(int(np.ceil(3 * tmax)), sampler.iteration // 2)
    thin = max(1, int(tmax // 2))
    samples = sampler.get_chain(discard=burn, thin=thin, flat=True)
    converged = bool(finite_tau and sampler.iteration >= 50 * tmax and ess >= target_ess)
    if not finite_tau:
        message = (message + "; " if message else "") + "no autocorrelation time (a stuck chain)"
    if not converged and not message:
        message = "chain shorter than 50 autocorrelation times"
    if n_bad[0]:
        message = (message + "; " if message else "") + (
            f"{n_bad[0]} of {n_eval[0]} proposals had no finite density (rejected)")
    return McmcResult(chain, lp, samples, float(np.mean(sampler.acceptance_fraction)), tau,
                      float(ess), converged, burn, thin, seconds, n_eval[0], message)


def propagate(inner: InnerModel, thetas: np.ndarray, batch: int = 8
              ) -> tuple[np.ndarray, np.ndarray]:
    """Conditional modes (S, T, d) and globals (S, G) for posterior samples ``thetas`` (S, k)."""
    enable_x64()
    S = len(thetas)
    pad = (-S) % batch
    th = np.concatenate([thetas, np.repeat(thetas[-1:], pad, axis=0)]) if pad else thetas
    trajs, globs = [], []
    for a in range(0, len(th), batch):
        _, tr, gl = inner.fn(jnp.asarray(th[a:a + batch]))
        trajs.append(np.asarray(tr))
        globs.append(np.asarray(gl))
    return np.concatenate(trajs)[:S], np.concatenate(globs)[:S]
