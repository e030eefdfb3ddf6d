"""The fit: data -> MAP -> noise EM -> Laplace -> (emcee) -> per-frame intervals.

:func:`fit_runs` is the shared core of one run's fit (:func:`fbtrack.estimate.one_run.fit`) and
of campaigns (several runs stacked, each with its own path and camera refinements, the tunnel's
air mapping shared; :mod:`fbtrack.estimate.campaign`).
"""

from __future__ import annotations

import sys
import time as _time
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pandas as pd

from fbtrack._jax import enable_x64
from fbtrack.errors import EstimationError
from fbtrack.estimate.data import (
    PreparedRun,
    build_problem,
    initial_states,
    with_process,
)
from fbtrack.estimate.gross_errors import mixture_starts
from fbtrack.estimate.laplace import laplace
from fbtrack.estimate.map import solve_map
from fbtrack.estimate.mcmc import McmcResult, inner_model, n_walkers, propagate, run_emcee
from fbtrack.estimate.model import (
    camera_poses,
    physical_globals,
    whitened_reprojection,
)
from fbtrack.estimate.models import get_model
from fbtrack.estimate.noise import check_noise_scales, estimate_noise, log_marginal
from fbtrack.estimate.quantities import (
    laplace_table,
    sample_table,
    widen_systematic,
    widen_unobserved,
)
from fbtrack.estimate.settings import FitSettings
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.io.calibration import Calibration

__all__ = ["FitResult", "RunFit", "fit_runs"]


@dataclass
class RunFit:
    """Per-run part of a fit: ``name``, ``frames`` (T,), ``time`` (T,), ``trajectory`` (the
    per-frame table with medians and 90/95 % bounds), ``laplace`` (the same from the Laplace
    posterior alone), ``states`` (T, d) MAP, ``state_sd`` (T, d) Laplace sd, ``calibration``
    (refined cameras with posterior pose covariances), ``residuals`` (per detection:
    ``frame, camera, du, dv`` px, whitened ``e``, ``outlier``), ``sigma`` px per camera,
    ``notes``."""

    name: str
    frames: np.ndarray
    time: np.ndarray
    trajectory: pd.DataFrame
    laplace: pd.DataFrame
    states: np.ndarray
    state_sd: np.ndarray
    calibration: Calibration
    residuals: pd.DataFrame
    sigma: dict[str, float]
    notes: list[str] = field(default_factory=list)


@dataclass
class FitResult:
    """Everything a fit gives.

    ``runs`` (one :class:`RunFit` per run; for :func:`fit` use the shortcuts ``time``,
    ``trajectory``, ``calibration``, ``residuals``), ``model`` (the process model's name),
    ``globals`` (DataFrame: name,
    map, sd (Laplace), and with MCMC median, q05, q95, q025, q975), ``global_samples`` (dict of
    physical-unit samples, MCMC or Laplace draws), ``mcmc`` (:class:`McmcResult` or None:
    chain, acceptance, tau, ESS, converged), ``q`` process densities, ``map_info`` (steps,
    cost, ok), ``timings`` s, ``notes``.
    """

    runs: list[RunFit]
    model: str
    globals: pd.DataFrame
    global_samples: dict[str, np.ndarray]
    mcmc: McmcResult | None
    q: dict[str, float]
    map_info: dict[str, Any]
    timings: dict[str, float]
    notes: list[str] = field(default_factory=list)

    @property
    def time(self) -> np.ndarray:
        return self.runs[0].time

    @property
    def trajectory(self) -> pd.DataFrame:
        return self.runs[0].trajectory

    @property
    def calibration(self) -> Calibration:
        return self.runs[0].calibration

    @property
    def residuals(self) -> pd.DataFrame:
        return self.runs[0].residuals

    @property
    def chain(self) -> np.ndarray | None:
        return None if self.mcmc is None else self.mcmc.chain

    @property
    def diagnostics(self) -> dict[str, Any]:
        if self.mcmc is None:
            return {"mcmc": False}
        m = self.mcmc
        return {"mcmc": True, "acceptance": m.acceptance, "tau": m.tau.tolist(), "ess": m.ess,
                "converged": m.converged, "steps": int(m.chain.shape[0]),
                "walkers": int(m.chain.shape[1]), "seconds": m.seconds, "message": m.message}


def _progress(progress: bool, msg: str) -> None:
    if progress:
        print(f"fbtrack fit: {msg}", file=sys.stderr, flush=True)


def _global_names(pb) -> list[str]:
    names = []
    for r in range(pb.n_runs):
        for c in range(pb.n_cams):
            names += [f"cam{r}_{c}_{k}" for k in ("wx", "wy", "wz", "tx", "ty", "tz")]
    return names + list(pb.process.global_names)


def _to_physical(pb, w: np.ndarray) -> np.ndarray:
    """Whitened values (..., k) of the process model's globals to physical units."""
    return np.asarray(pb.glob_mean)[None] + np.asarray(pb.glob_sd)[None] * w


def fit_runs(runs: list[PreparedRun], tunnel: Tunnel | None, model=None,
             mcmc: bool = True, settings: FitSettings | None = None, progress: bool = True
             ) -> FitResult:
    """Fit prepared runs jointly (shared air mapping; per-run paths and camera refinements).
    ``model``: the process model (a registered name or class; None: ``settings.model``).
    ``tunnel`` None: any rig, no walls and no air mapping (not for a model that needs one)."""
    enable_x64()
    settings = settings or FitSettings()
    cls = get_model(settings.model if model is None else model)
    model = cls.name
    timings: dict[str, float] = {}
    notes: list[str] = []
    t0 = _time.perf_counter()
    init = [initial_states(r, tunnel, cls) for r in runs]
    pb, y0, _ = build_problem(runs, init, tunnel, cls, settings)
    timings["prepare"] = _time.perf_counter() - t0

    _progress(progress, f"MAP over {pb.T} frames x {pb.n_cams} cameras, {pb.G} globals")
    t1 = _time.perf_counter()

    def solve(p, y_start):
        return solve_map(p, y_start, settings.solver, settings.rtol, settings.atol,
                         settings.max_steps, settings.gn_tol)

    def solve_em(p, y_start):  # inside EM the mode need not be polished to the last digit
        return solve_map(p, y_start, settings.solver, 100 * settings.rtol,
                         100 * settings.atol, settings.max_steps, 10 * settings.gn_tol)

    res = solve(pb, y0)
    total_steps = res.steps
    if settings.robust in ("cauchy", "mixture"):
        # Huber's convex loss first (a safe start), then the redescending loss from there.
        pb = eqx.tree_at(lambda p: p.robust, pb, jnp.asarray(1.0))
        res = solve(pb, res.y)
        total_steps += res.steps
    if settings.robust == "mixture":
        # Then the gross-error mixture, each camera's rate starting at its prior mean.
        pb = eqx.tree_at(lambda p: p.out_pi, pb,
                         jnp.full(np.shape(pb.sigma), float(settings.outlier_rate)),
                         is_leaf=lambda x: x is None)
        res = solve(pb, res.y)
        total_steps += res.steps
    noise_info: dict[str, Any] = {}
    if (settings.robust == "mixture" and settings.estimate_noise
            and settings.noise_iterations >= 2):
        # Which cameras see the body: several starts where a camera's gross-error rate is high.
        nf_start, start_notes, noise_info["gross_error_starts"] = mixture_starts(
            pb, res.y, solve_em, list(runs[0].cameras),
            update_log_vt=settings.estimate_log_vt_walk,
            progress=lambda m: _progress(progress, m))
        pb, res = nf_start.pb, nf_start.res
        total_steps += nf_start.map_steps
        notes.extend(start_notes)
    tau = float(settings.accel_time[0])
    if not (settings.estimate_noise and settings.noise_iterations >= 2):
        status = {f"pixel_sigma_{n}": "assumed" for n in _sigma_labels(runs, pb)}
        status.update({f"q_{a}": "assumed" for a in "xyz"})
        noise_info.update({"converged": False, "status": status})
        notes.append("noise scales assumed at their settings (estimate_noise off)")
    else:
        # Noise scales by EM for each candidate correlation time of the random acceleration;
        # keep the candidate with the highest Laplace marginal likelihood.
        best = None
        cands = pb.process.correlation_times(settings)
        for cand in cands or (tau,):
            p0 = with_process(pb, pb.process.with_correlation_time(np.asarray(pb.dt),
                                                                   float(cand))) if cands else pb
            nf = estimate_noise(p0, res.y, solve_em, settings.noise_iterations,
                                update_log_vt=settings.estimate_log_vt_walk,
                                progress=lambda m: _progress(progress, m))
            lml = log_marginal(nf.pb, laplace(nf.res.y, nf.pb))
            total_steps += nf.map_steps
            noise_info[f"log_marginal_tau_{cand:g}"] = lml
            if best is None or lml > best[0]:
                best = (lml, float(cand), nf)
        lml, tau, nf = best
        chk = check_noise_scales(nf, solve_em, _sigma_labels(runs, pb),
                                 update_log_vt=settings.estimate_log_vt_walk,
                                 max_em=settings.noise_iterations,
                                 progress=lambda m: _progress(progress, m))
        total_steps += chk.map_steps
        pb = chk.pb
        res = solve(pb, chk.res.y)
        total_steps += res.steps
        noise_info.update({"em_steps": nf.em_steps, "em_converged": nf.converged,
                           "converged": chk.converged, "log_marginal": chk.log_marginal,
                           "log_marginal_best": chk.log_marginal_best,
                           "accel_time": tau, "status": chk.status,
                           "error_model": settings.error_model, "values": chk.values})
        notes.extend(chk.notes)
        notes.extend(pb.process.noise_notes(chk.status, chk.values))
        if not chk.converged:
            notes.append(f"noise scales not converged after {nf.em_steps} EM steps and the "
                         "marginal-likelihood probes")
        _progress(progress, f"noise: sigma {np.round(np.asarray(pb.sigma), 2).tolist()} px, "
                            f"acceleration correlation time {tau:g} s")
    timings["map"] = _time.perf_counter() - t1
    if not res.ok:
        notes.append("the MAP solver did not report convergence (result kept, check residuals)")
    y = res.y
    if not (np.all(np.isfinite(np.asarray(y["traj"]))) and np.isfinite(res.cost)):
        raise EstimationError("the fit diverged (non-finite states); check the calibration and "
                              "the detections")

    t2 = _time.perf_counter()
    lap = laplace(y, pb)
    factor, mg = lap.factor, lap.marg
    if not bool(factor.ok):
        raise EstimationError("the posterior is singular (a degenerate camera geometry or "
                              "calibration); no uncertainty can be given")
    timings["laplace"] = _time.perf_counter() - t2

    glob = np.asarray(y["glob"])
    P_glob = np.asarray(mg.P_glob)
    phys_sl = pb.slices["physical"]
    theta_map = np.asarray(physical_globals(y["glob"], pb))
    theta_names = list(pb.process.global_names)
    theta_idx = np.arange(phys_sl.start, phys_sl.stop)
    gl_rows = []
    phys_map = np.ravel(_to_physical(pb, glob[theta_idx]))
    for k, n in enumerate(theta_names):
        i = theta_idx[k]
        sd_scale = float(pb.glob_sd[k])
        gl_rows.append({"name": n, "map": float(phys_map[k]),
                        "sd": float(np.sqrt(P_glob[i, i])) * sd_scale,
                        "prior_mean": float(pb.glob_mean[k]), "prior_sd": sd_scale})

    mc: McmcResult | None = None
    samples_phys: dict[str, np.ndarray] = {}
    mix = None
    if mcmc and len(theta_idx):
        t3 = _time.perf_counter()
        _progress(progress, f"emcee over {theta_names}")
        inner = inner_model(pb, y, lap, theta_idx, sample_noise=settings.mcmc_noise)
        sd_w = np.sqrt(np.diag(P_glob)[theta_idx])
        theta0, sd0 = glob[theta_idx], sd_w
        if inner.noise is not None:
            theta0 = np.concatenate([theta0, np.zeros(len(inner.noise.labels))])
            sd0 = np.concatenate([sd_w, _noise_start_sd(inner, theta0, settings.walkers)])
        mc = run_emcee(inner, theta0, sd0, settings.walkers, settings.target_ess,
                       settings.min_steps, settings.max_steps_mcmc, settings.max_seconds,
                       settings.seed, progress)
        timings["mcmc"] = _time.perf_counter() - t3
        if not mc.converged:
            notes.append(f"MCMC not converged: {mc.message} (tau {np.round(mc.tau, 1)}, "
                         f"ESS {mc.ess:.0f})")
        k_th = len(theta_names)
        phys = np.asarray(_to_physical(pb, mc.samples[:, :k_th])).reshape(
            len(mc.samples), k_th)
        for k, n in enumerate(theta_names):
            s = phys[:, k]
            samples_phys[n] = s
            gl_rows[k].update({"median": float(np.median(s)), "q05": float(np.quantile(s, 0.05)),
                               "q95": float(np.quantile(s, 0.95)),
                               "q025": float(np.quantile(s, 0.025)),
                               "q975": float(np.quantile(s, 0.975)),
                               "mcmc_sd": float(np.std(s))})
        if inner.noise is not None:
            scales = inner.noise.physical(mc.samples[:, k_th:])
            for j, lab in enumerate(inner.noise.labels):
                name = _noise_name(lab, runs, pb.n_runs)
                s = scales[:, j]
                samples_phys[name] = s
                gl_rows.append({"name": name, "map": float(inner.noise.map_value[j]),
                                "sd": float("nan"), "prior_mean": float("nan"),
                                "prior_sd": float("nan"), "median": float(np.median(s)),
                                "q05": float(np.quantile(s, 0.05)),
                                "q95": float(np.quantile(s, 0.95)),
                                "q025": float(np.quantile(s, 0.025)),
                                "q975": float(np.quantile(s, 0.975)),
                                "mcmc_sd": float(np.std(s))})
        t4 = _time.perf_counter()
        rng = np.random.default_rng(settings.seed + 1)
        n_s = min(settings.n_propagate, len(mc.samples))
        pick = mc.samples[rng.choice(len(mc.samples), n_s, replace=False)]
        batch = mc.chain.shape[1] // 2  # the walker half-batch emcee used: no recompilation
        trajs, globs = propagate(inner, pick, batch=batch)
        mix = (trajs, globs, inner.marg)
        timings["propagate"] = _time.perf_counter() - t4
    elif mcmc and not len(theta_idx):
        notes.append(f"the {model} model has no physical globals to sample: Laplace intervals")

    runs_out = _per_run(runs, pb, y, mg, mix, settings, tunnel)
    globals_df = pd.DataFrame(gl_rows)
    qd = pb.process.noise_summary(tau, np.asarray(pb.proc_w))
    timings["total"] = _time.perf_counter() - t0
    return FitResult(runs_out, model, globals_df, samples_phys, mc, qd,
                     {"steps": total_steps, "cost": res.cost, "ok": res.ok, "T_padded": pb.T,
                      "G": pb.G, "physical": dict(zip(theta_names, theta_map.tolist(),
                                                      strict=True)), "noise": noise_info,
                      "gravity": np.asarray(pb.consts)[3:6].tolist()},
                     timings, notes)


def _sigma_labels(runs: list[PreparedRun], pb) -> list[str]:
    """Labels of ``pb.sigma``'s entries in order: the camera (with several camera sets,
    ``<run>_<camera>``)."""
    n_sets = int(np.asarray(pb.sigma).shape[0])
    cams = runs[0].cameras
    if n_sets == 1:
        return list(cams)
    return [f"{runs[r].name}_{c}" for r in range(n_sets) for c in cams]


def _noise_name(label: tuple, runs: list[PreparedRun], n_sets: int) -> str:
    """Row name of a sampled noise scale: ``pixel_sigma_<camera>`` (px; with several runs
    ``pixel_sigma_<run>_<camera>``) or ``process_scale_<group>`` (a multiplier of the fitted
    process-noise sd)."""
    if label[0] == "pixel_sigma":
        run, cam = runs[label[1]], runs[label[1]].cameras[label[2]]
        return f"pixel_sigma_{cam}" if n_sets == 1 else f"pixel_sigma_{run.name}_{cam}"
    return f"process_scale_{label[1]}"


def _noise_start_sd(inner, theta0: np.ndarray, walkers: int) -> np.ndarray:
    """Starting spread of the walkers along each sampled noise scale: the posterior sd from the
    log posterior's curvature one unit either side of the MAP (the process scales are much
    less determined than their residual count suggests), in whitened units, within [0.3, 30]."""
    k = len(theta0) - len(inner.noise.labels)
    E = len(inner.noise.labels)
    pts = [theta0]
    for j in range(E):
        for h in (-1.0, 1.0):
            p = theta0.copy()
            p[k + j] += h
            pts.append(p)
    pts = np.asarray(pts)
    # Evaluate in emcee's half-batch size so the compiled function is shared.
    batch = n_walkers(walkers, len(theta0)) // 2
    lp = []
    for a in range(0, len(pts), batch):
        chunk = pts[a:a + batch]
        pad = batch - len(chunk)
        full = np.concatenate([chunk, np.repeat(chunk[-1:], pad, axis=0)]) if pad else chunk
        lp.append(np.asarray(inner.fn(jnp.asarray(full))[0])[:len(chunk)])
    lp = np.concatenate(lp)
    curv = -(lp[1::2] + lp[2::2] - 2.0 * lp[0])
    curv = np.where(np.isfinite(curv), curv, 1.0)
    return np.clip(1.0 / np.sqrt(np.clip(curv, 1e-6, None)), 0.3, 30.0)


def _per_run(runs, pb, y, mg, mix, settings, tunnel) -> list[RunFit]:
    traj = np.asarray(y["traj"])
    P = np.asarray(mg.P)
    cross = np.asarray(mg.cross)
    P_glob = np.asarray(mg.P_glob)
    phys = pb.slices["physical"]
    theta = np.asarray(physical_globals(y["glob"], pb))
    glob_mean, glob_sd = np.asarray(pb.glob_mean), np.asarray(pb.glob_sd)
    process = pb.process
    consts = np.asarray(pb.consts)
    R, t, delta = (np.asarray(v) for v in camera_poses(y["glob"], pb))
    e = np.asarray(whitened_reprojection(y["traj"], y["glob"], pb))
    sigma = np.asarray(pb.sigma)
    Lcam = np.asarray(pb.Lcam)
    out = []
    k = 0
    for ri, run in enumerate(runs):
        n = len(run.times)
        rows = slice(k, k + n)
        rc = ri if pb.n_runs == len(runs) else 0  # the run's camera set (0: a shared rig)
        inputs = np.asarray(pb.inputs)[rows]
        lap = laplace_table(run.times, traj[rows], P[rows], cross[rows], P_glob, phys, glob_sd,
                            inputs, theta, consts, process)
        if mix is not None:
            trajs, globs, marg = mix
            thetas = glob_mean[None] + glob_sd[None] * globs[:, phys]
            table = sample_table(run.times, trajs[:, rows], np.asarray(marg.P)[rows], inputs,
                                 thetas, consts, process, seed=settings.seed + ri)
        else:
            table = lap
        if settings.walls and tunnel is not None:
            views, ray = _views_and_rays(run, rows, traj, e, R, t, pb, rc)
            args = (traj[rows], views, ray, run.times, consts, float(tunnel.length), inputs,
                    theta, process)
            table = widen_unobserved(table, *args)
            lap = widen_unobserved(lap, *args)
        if run.pull_sd is not None:
            table = widen_systematic(table, run.pull_sd)
            lap = widen_systematic(lap, run.pull_sd)
        cams = {}
        covs = {}
        for c, cname in enumerate(run.cameras):
            cam = run.calibration.cameras[cname]
            cams[cname] = cam.with_pose(R[rc, c], t[rc, c])
            gi = (rc * pb.n_cams + c) * 6
            Lc = Lcam[rc, c]
            covs[cname] = Lc @ P_glob[gi:gi + 6, gi:gi + 6] @ Lc.T
        cal = Calibration(cams, covs, dict(run.calibration.intrinsics_sd),
                          {n: {"refined_delta": delta[rc, c].tolist(),
                               "sigma_px": float(sigma[rc, c]),
                               **({} if pb.obs_rho is None else
                                  {"error_rho": float(np.asarray(pb.obs_rho)[rc, c])}),
                               **({} if pb.out_pi is None else
                                  {"outlier_rate": float(np.asarray(pb.out_pi)[rc, c])})}
                           for c, n in enumerate(run.cameras)})
        res_rows = []
        er = e[rows]
        for c, cname in enumerate(run.cameras):
            ok = run.mask[:, c]
            ec = er[ok, c]
            res_rows.append(pd.DataFrame({
                "frame": run.frames[ok], "time": run.times[ok], "camera": cname,
                "du": ec[:, 0] * sigma[rc, c], "dv": ec[:, 1] * sigma[rc, c],
                "e": np.linalg.norm(ec, axis=1),
                "outlier": np.linalg.norm(ec, axis=1) > float(pb.huber_k)}))
        resid = pd.concat(res_rows, ignore_index=True) if res_rows else pd.DataFrame()
        sd = np.sqrt(np.clip(np.diagonal(P[rows], axis1=1, axis2=2), 0, None))
        rnotes = list(run.notes)
        camera_notes = disagreeing_cameras(resid) + inflated_sigmas(
            {n: float(sigma[rc, c]) for c, n in enumerate(run.cameras)},
            {n: int(run.mask[:, c].sum()) for c, n in enumerate(run.cameras)})
        # Said, not only written into fit_summary.json: the positions then rest on the other
        # cameras, whose own detections may be off too (a held-out look's porous tuft: every
        # seed had one, with x, y coverage 0.56-0.76).
        for note in camera_notes:
            warnings.warn(f"run {run.name}: {note}", stacklevel=2)
        rnotes += camera_notes
        named = {cn for cn in run.cameras if any(m.startswith(f"camera {cn}:")
                                                 for m in camera_notes)}
        stated = {} if run.stated_sd_px is None else {
            n: float(run.stated_sd_px[c]) for c, n in enumerate(run.cameras)}
        for note in off_path_cameras({cn: residual_spread(resid, cn) for cn in run.cameras},
                                     {n: int(run.mask[:, c].sum())
                                      for c, n in enumerate(run.cameras)}, named,
                                     stated=stated):
            warnings.warn(f"run {run.name}: {note}", stacklevel=2)
            camera_notes.append(note)
            rnotes.append(note)
        flagged = [cn for cn in run.cameras if any(m.startswith(f"camera {cn}:")
                                                   for m in camera_notes)]
        if flagged:
            path = table[["x", "y", "z"]].to_numpy(float)
            wide = disagreement_sd(resid, cams, path, flagged)
            if np.any(wide > 0):
                table = widen_systematic(table, np.tile(wide, (len(table), 1)))
                lap = widen_systematic(lap, np.tile(wide, (len(lap), 1)))
                rnotes.append("the cameras disagree (" + ", ".join(flagged) + "): the position "
                              "intervals are widened by their detections' spread about the "
                              "path, " + " / ".join(f"{1e3 * w:.1f}" for w in wide)
                              + " mm (1-sigma, x / y / z), as the fit cannot tell which view is "
                              "right")
        if process.absent:
            rnotes.append(_absent_note(process))
        out.append(RunFit(run.name, run.frames, run.times, table, lap, traj[rows], sd, cal,
                          resid, {n: float(sigma[rc, c]) for c, n in enumerate(run.cameras)},
                          rnotes))
        k += n
    return out


#: A camera more of whose detections than this lie beyond the robust threshold disagrees with
#: the others (Gaussian errors put 1.1 % of a camera's 2D errors beyond 3 sigma).
DISAGREE_FRACTION = 0.10


#: A camera's pixel sigma this many times the median of the run's other cameras (and above
#: :data:`INFLATED_MIN_PX`) is not a noisier lens: the noise EM has widened it to swallow
#: detections that disagree with the others, so the camera is in effect ignored.
INFLATED_RATIO = 10.0
INFLATED_MIN_PX = 5.0


def inflated_sigmas(sigma: dict[str, float], counts: dict[str, int],
                    min_detections: int = 10) -> list[str]:
    """Notes naming each camera (with at least ``min_detections``) whose pixel sigma ``sigma``
    (px, by camera) is :data:`INFLATED_RATIO` times the median of the others' and above
    :data:`INFLATED_MIN_PX`: under the Cauchy loss a long track on another blob pulls the
    sigma up until the camera's detections all fit, and no residual is then an outlier; the
    positions rest on the other cameras, whose own tracks may be wrong too."""
    notes = []
    for cam, s in sigma.items():
        others = [v for k, v in sigma.items() if k != cam and counts.get(k, 0) >= min_detections]
        if counts.get(cam, 0) < min_detections or not others:
            continue
        ref = float(np.median(others))
        if s > INFLATED_MIN_PX and s > INFLATED_RATIO * ref:
            notes.append(f"camera {cam}: its pixel sigma came out {s:.3g} px, {s / ref:.0f}x "
                         f"the other cameras' ({ref:.3g} px): its detections disagree with "
                         "theirs and the fit in effect ignores it (a detector following "
                         "another blob, or a wrong calibration); check its detections, or "
                         "fit with [estimate] robust = \"mixture\", which sets gross "
                         "errors aside without widening the sigma")
    return notes


def disagreeing_cameras(residuals: pd.DataFrame, min_detections: int = 20) -> list[str]:
    """Notes naming each camera (with at least ``min_detections``) whose share of outliers
    (``residuals.outlier``) exceeds :data:`DISAGREE_FRACTION`: its detector may be following
    something else (smoke, a reflection, another blob), and the robust fit has set it aside
    there, so positions rest on the other cameras; or the calibration is off."""
    notes = []
    if len(residuals) == 0 or "outlier" not in residuals:
        return notes
    for cam, sub in residuals.groupby("camera", sort=False):
        n = len(sub)
        frac = float(sub["outlier"].mean()) if n else 0.0
        if n >= min_detections and frac > DISAGREE_FRACTION:
            notes.append(f"camera {cam}: {frac:.0%} of its {n} detections disagree with the "
                         "other cameras (beyond the robust threshold): its detector may follow "
                         "something other than the body (smoke, a reflection), or its "
                         "calibration is off; check its residuals (residuals.csv)")
    return notes


#: A camera whose detections' robust spread about the path is this many times the median of
#: the other cameras' and above :data:`SPREAD_MIN_PX` sits off their path: named, and the
#: position intervals are widened by it (:func:`disagreement_sd`).
SPREAD_RATIO = 3.0
SPREAD_MIN_PX = 3.0
#: A camera whose residuals' robust spread about the path is this many times the centre sd its
#: own detector states (and above :data:`SPREAD_MIN_PX`) disagrees with the fit, whatever the
#: other cameras do: where two of three views follow something else, the others' spread is no
#: reference (the held-out `plate` look's hard seed 901: front 36 px and top 39 px against
#: stated 1.5 and 0.8 px, the path 1 m off, nothing named). On the tuning runs (twin, lifted,
#: tuft, plate standard: 75 camera-runs) the ratio is 0.0-1.3 but for tuft's porous bodies
#: (2-7, already named by the relative rule).
STATED_RATIO = 5.0


def off_path_cameras(spread: dict[str, float], counts: dict[str, int], named: set[str],
                     min_detections: int = 10,
                     stated: dict[str, float] | None = None) -> list[str]:
    """Notes naming each camera (with at least ``min_detections``, not in ``named``: already
    named by :func:`disagreeing_cameras` or :func:`inflated_sigmas`) whose residuals' robust
    spread ``spread`` (px, by camera: :func:`residual_spread`) is above :data:`SPREAD_MIN_PX`
    and :data:`SPREAD_RATIO` times the median of the other cameras': its detections sit off
    their path, though few are beyond the robust threshold and its sigma is not 10x theirs; or
    above :data:`STATED_RATIO` times the centre sd its detector states (``stated``, px by
    camera: :attr:`~fbtrack.estimate.data.PreparedRun.stated_sd_px`), whatever the others'."""
    notes = []
    stated = stated or {}
    for cam, sp in spread.items():
        if cam in named or counts.get(cam, 0) < min_detections or not np.isfinite(sp):
            continue
        others = [v for o, v in spread.items() if o != cam and np.isfinite(v)]
        ref = float(np.median(others)) if others else float("nan")
        own = float(stated.get(cam, float("nan")))
        if others and sp > SPREAD_MIN_PX and sp > SPREAD_RATIO * ref:
            notes.append(f"camera {cam}: its detections spread {sp:.3g} px about the path, "
                         f"{sp / ref:.0f}x the other cameras' ({ref:.3g} px): they sit off "
                         "the others' path (a body whose visible centre is not its centre of "
                         "mass, another blob, a calibration error)")
        elif np.isfinite(own) and own > 0 and sp > SPREAD_MIN_PX and sp > STATED_RATIO * own:
            notes.append(f"camera {cam}: its detections spread {sp:.3g} px about the fitted "
                         f"path, {sp / own:.0f}x the centre sd its detector states ({own:.2g} "
                         "px): the fit and this view disagree on where the body is (this "
                         "view or the others following another blob, a reflection, smoke; a "
                         "calibration error); check its detections against its video")
    return notes


def residual_spread(residuals: pd.DataFrame, camera: str) -> float:
    """A camera's robust spread (px) of its residuals about the fitted path: the root mean
    square over ``du``, ``dv`` of 1.4826 x their median absolute value (outliers included);
    NaN without residuals."""
    sub = residuals[residuals["camera"] == camera] if len(residuals) else residuals
    if not len(sub):
        return float("nan")
    return float(np.sqrt(0.5 * sum((1.4826 * np.median(np.abs(sub[c].to_numpy(float)))) ** 2
                                   for c in ("du", "dv"))))


def disagreement_sd(residuals: pd.DataFrame, cameras: dict, path: np.ndarray,
                    flagged: list[str]) -> np.ndarray:
    """The 1-sigma (3,) m per tunnel axis by which the cameras ``flagged`` (their detections
    disagree with the others': :func:`disagreeing_cameras`, :func:`inflated_sigmas`) leave the
    position unknown: each one's robust spread of residuals about the fitted ``path`` (T, 3) m
    (1.4826 x the median absolute ``du``, ``dv`` px, outliers included: they are the
    disagreement), in metres at the brand (its px per m along the path), on the tunnel axes in
    its image plane (weight sqrt(1 - d_a^2), ``d`` its optical axis); the largest over the
    cameras. The fit's own intervals assume the views agree: where one view sits off the
    others' path (a porous body whose visible centre is not its centre of mass, a wrong blob,
    a calibration error) the truth can be where that view says, and nothing in the data says
    which view is right. ``cameras``: name -> the refined :class:`~fbtrack.geometry.Camera`."""
    out = np.zeros(3)
    ok = np.all(np.isfinite(path), axis=1)
    if not ok.any():
        return out
    pts = path[ok][:: max(1, int(ok.sum()) // 50)]
    for name in flagged:
        s_px = residual_spread(residuals, name)
        if not np.isfinite(s_px) or name not in cameras:
            continue
        cam = cameras[name]
        ppm = float(np.median([cam.pixels_per_metre(p) for p in pts]))
        if not np.isfinite(ppm) or ppm <= 0:
            continue
        d = np.asarray(cam.R_cam_tunnel, float)[2]
        out = np.maximum(out, s_px / ppm * np.sqrt(np.clip(1.0 - d**2, 0.0, 1.0)))
    return out


def _views_and_rays(run, rows, traj, e, R, t, pb, ri):
    """Cameras that really see each frame (detections within twice the robust threshold) and,
    for frames seen by one, the unit direction of its ray through the mode (T, 3)."""
    er = e[rows]
    ok = run.mask & (np.linalg.norm(er, axis=-1) <= 2.0 * float(pb.huber_k))
    views = ok.sum(axis=1)
    ray = np.zeros((len(run.times), 3))
    for c in range(len(run.cameras)):
        centre = -R[ri, c].T @ t[ri, c]
        sel = ok[:, c] & (views == 1)
        d = traj[rows][sel, :3] - centre
        ray[sel] = d / np.linalg.norm(d, axis=1, keepdims=True)
    return views, ray


def _absent_note(process) -> str:
    """The note of a model that does not estimate some reported quantities (NaN columns)."""
    words = {"v_T": "terminal velocity", "air_speed": "air speed"}
    return (f"the {process.name} model has no "
            + " or ".join(words.get(n, n) for n in process.absent) + ": "
            + " and ".join(process.absent) + (" columns are" if len(process.absent) > 1 else
                                              " column is") + " NaN by design")


def with_settings(settings: FitSettings | None, **kw) -> FitSettings:
    """A copy of ``settings`` (or the defaults) with some fields changed."""
    return replace(settings or FitSettings(), **kw)
