"""Per-frame reported quantities and their intervals.

Names (SI): ``x, y, z`` m, ``vx, vy, vz`` m/s, ``speed`` = |v| m/s, ``v_T`` m/s and
``air_speed`` m/s (axis air speed at the brand's height): the process model's own
(:meth:`~fbtrack.estimate.models.AbstractProcessModel.derived`), NaN where it has none
(``process.absent``). Intervals: median and the
5/95 % and 2.5/97.5 % quantiles (columns ``<name>``, ``<name>_lo90``, ``<name>_hi90``,
``<name>_lo95``, ``<name>_hi95``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.stats import norm

QUANTITIES = ("x", "y", "z", "vx", "vy", "vz", "speed", "v_T", "air_speed")
LEVELS = {"": 0.5, "_lo90": 0.05, "_hi90": 0.95, "_lo95": 0.025, "_hi95": 0.975}

__all__ = ["QUANTITIES", "LEVELS", "laplace_table", "sample_table", "derived",
           "widen_unobserved", "widen_systematic", "gaussian_columns"]


def derived(x: np.ndarray, inputs: np.ndarray, theta: np.ndarray, consts: np.ndarray,
            process) -> dict[str, np.ndarray]:
    """The nine quantities of states ``x`` (..., d) with per-frame ``inputs`` (..., n_in) and
    physical globals ``theta`` (k,): the path's, then the process model's v_T and air speed."""
    out = {n: x[..., i] for i, n in enumerate(("x", "y", "z", "vx", "vy", "vz"))}
    out["speed"] = np.linalg.norm(x[..., 3:6], axis=-1)
    out.update(process.derived(x, inputs, theta, consts))
    return out


def gaussian_columns(name: str, mean: np.ndarray, sd: np.ndarray, out: dict) -> None:
    """Median and 90 / 95 % bounds of a Gaussian (mean, sd) as columns ``name<suffix>``."""
    for suffix, p in LEVELS.items():
        out[name + suffix] = mean + norm.ppf(p) * sd


def laplace_table(time: np.ndarray, x: np.ndarray, P: np.ndarray, cross: np.ndarray,
                  P_glob: np.ndarray, phys: slice, glob_sd: np.ndarray,
                  inputs: np.ndarray, theta: np.ndarray, consts: np.ndarray,
                  process) -> pd.DataFrame:
    """Intervals from the Gaussian (Laplace) posterior: exact for x..vz, delta method for the
    speed; v_T and the air speed as the process model says
    (:meth:`~fbtrack.estimate.models.AbstractProcessModel.laplace_derived`: e.g. lognormal v_T
    and the air speed with the air-mapping uncertainty). ``phys`` where the physical globals
    are in ``glob``, ``glob_sd`` (k,) their prior sds, ``theta`` (k,) their values."""
    out: dict[str, np.ndarray] = {"time": time}
    sd = np.sqrt(np.clip(np.diagonal(P, axis1=1, axis2=2), 0, None))
    for i, n in enumerate(("x", "y", "z", "vx", "vy", "vz")):
        gaussian_columns(n, x[:, i], sd[:, i], out)
    v = x[:, 3:6]
    sp = np.linalg.norm(v, axis=1)
    gdir = v / np.maximum(sp, 1e-12)[:, None]
    sp_sd = np.sqrt(np.einsum("ti,tij,tj->t", gdir, P[:, 3:6, 3:6], gdir))
    gaussian_columns("speed", sp, sp_sd, out)
    out.update(process.laplace_derived(x, P, cross, P_glob, phys, glob_sd, inputs, theta,
                                       consts))
    return pd.DataFrame(out)


def sample_table(time: np.ndarray, means: np.ndarray, P: np.ndarray, inputs: np.ndarray,
                 thetas: np.ndarray, consts: np.ndarray, process, draws: int = 5,
                 seed: int = 0, chunk: int = 512) -> pd.DataFrame:
    """Intervals from a mixture: for each of S posterior samples of the globals (physical,
    ``thetas`` (S, k)), the path mode ``means[s]`` (S, T, d) and the conditional per-frame
    covariance ``P`` (T, d, d); ``draws`` Gaussian draws per sample and frame, all nine
    quantities computed per draw (``inputs`` (T, n_in) the per-frame inputs)."""
    rng = np.random.default_rng(seed)
    S, T, d = means.shape
    L = np.linalg.cholesky(P + 1e-18 * np.eye(d))
    cols: dict[str, list[np.ndarray]] = {n + s: [] for n in QUANTITIES for s in LEVELS}
    for a in range(0, T, chunk):
        b = min(T, a + chunk)
        eps = rng.standard_normal((S, draws, b - a, d))
        xs = means[:, None, a:b] + np.einsum("tij,sktj->skti", L[a:b], eps)
        inp = np.broadcast_to(inputs[None, None, a:b], xs.shape[:-1] + inputs.shape[-1:])
        qs = {n: [] for n in QUANTITIES}
        for s in range(S):
            dq = derived(xs[s], inp[s], thetas[s], consts, process)
            for n in QUANTITIES:
                qs[n].append(dq[n])
        for n in QUANTITIES:
            arr = np.concatenate(qs[n], axis=0)  # (S * draws, b - a)
            if n in process.absent:
                for suffix in LEVELS:
                    cols[n + suffix].append(np.full(b - a, np.nan))
                continue
            qv = np.quantile(arr, list(LEVELS.values()), axis=0)
            for k, suffix in enumerate(LEVELS):
                cols[n + suffix].append(qv[k])
    out = {"time": time}
    out.update({k: np.concatenate(v) for k, v in cols.items()})
    return pd.DataFrame(out)


def widen_systematic(table: pd.DataFrame, sd: np.ndarray) -> pd.DataFrame:
    """Position intervals widened by a systematic 1-sigma ``sd`` (T, 3) m per tunnel axis, in
    quadrature on each side of the median (90 %: 1.645 sd, 95 %: 1.960 sd): the detector's
    flame pull that the run could not learn (:attr:`~fbtrack.estimate.data.PreparedRun.
    pull_sd`), a bias common to a stretch of frames that the fit cannot see, so not one of
    its terms (a looser fit lets the dynamics, not the detections, hold the path)."""
    out = table.copy()
    for a, n in enumerate(("x", "y", "z")):
        s = np.nan_to_num(np.asarray(sd, float)[:, a], nan=0.0)
        if not np.any(s > 0) or n not in out:
            continue
        med = out[n].to_numpy(float)
        for lo, hi, q in (("_lo90", "_hi90", 1.6448536), ("_lo95", "_hi95", 1.9599640)):
            out[n + lo] = med - np.hypot(med - out[n + lo].to_numpy(float), q * s)
            out[n + hi] = med + np.hypot(out[n + hi].to_numpy(float) - med, q * s)
    return out


def widen_unobserved(table: pd.DataFrame, x: np.ndarray, views: np.ndarray,
                     ray: np.ndarray, times: np.ndarray, consts: np.ndarray, length: float,
                     inputs: np.ndarray, theta: np.ndarray, process, n_grid: int = 41
                     ) -> pd.DataFrame:
    """Conservative position intervals where fewer than two cameras see the brand.

    Seen by one camera, the brand lies on that camera's ray at a depth only the dynamics
    constrain; seen by none, anywhere it can have got to. The Laplace posterior there is a
    Gaussian at a mode that the prior can pull along the ray, and it can be narrow and wrong
    (a smooth-looking path pressed against a wall). So in such frames each position interval is
    widened to cover every point on the ray (one view) or in the box (no view) within
    ``R = v_bound * (time to the nearest frame seen by two cameras)`` of the mode and inside the
    working section; ``v_bound`` is 1.5 x the largest speed of the frames seen by two cameras
    (at least 0.3 m/s). v_T and the air speed are widened as the process model says
    (:meth:`~fbtrack.estimate.models.AbstractProcessModel.widen_derived`; the tunnel-drag
    models: by the range of ``u(z')/u(z)`` over that z range, the fitted v_T following the air
    speed at the assumed height). Velocities likewise: within ``v_bound`` of the mode along the
    ray (one view: the depth's rate is not observed) or along each axis (no view), and the
    speed over those velocities (measured on rendered twin runs: with one top view above the
    side windows the Laplace v_z interval held the truth on 0.16-0.30 of the frames). A stated
    envelope, not a probability: never narrower than the Laplace interval.

    ``table`` the per-frame table (changed copy returned), ``x`` (T, d) modes, ``views`` (T,)
    cameras seeing each frame (outliers not counted), ``ray`` (T, 3) unit direction of the one
    camera's ray (where ``views == 1``), ``times`` (T,) s, ``consts`` the tunnel shape (see
    :func:`fbtrack.estimate.dynamics.air_speed`), ``length`` m, ``inputs`` (T, n_in),
    ``theta`` (k,) the physical globals, ``process`` the process model.
    """
    out = table.copy()
    good = views >= 2
    bad = np.flatnonzero(~good)
    if not good.any() or len(bad) == 0:
        return out
    tg = times[good]
    i = np.searchsorted(tg, times[bad])
    dt = np.minimum(np.abs(times[bad] - tg[np.clip(i - 1, 0, len(tg) - 1)]),
                    np.abs(tg[np.clip(i, 0, len(tg) - 1)] - times[bad]))
    speed = np.linalg.norm(x[good, 3:6], axis=1)
    v_bound = max(0.3, 1.5 * float(np.max(speed)))
    R = v_bound * dt  # (n,)
    lam = np.linspace(-1.0, 1.0, n_grid)
    p0 = x[bad, :3]
    one = views[bad] == 1
    pts = np.empty((len(bad), 3 * n_grid, 3))
    # One view: along the ray; no view: along each axis (the box's projections per axis).
    along = p0[:, None, :] + (R[:, None] * lam[None, :])[..., None] * ray[bad][:, None, :]
    box = np.repeat(p0[:, None, :], 3 * n_grid, axis=1)
    for a in range(3):
        box[:, a * n_grid:(a + 1) * n_grid, a] += R[:, None] * lam[None, :]
    pts[one] = np.concatenate([along, along, along], axis=1)[one]
    pts[~one] = box[~one]
    hw = 0.5 * (consts[0] + consts[1] * np.clip(pts[..., 2], 0.0, length))
    inside = ((np.abs(pts[..., 0]) <= hw) & (np.abs(pts[..., 1]) <= hw)
              & (pts[..., 2] >= 0.0) & (pts[..., 2] <= length))
    inside[:, n_grid // 2] = True  # the mode itself (inside: the walls keep it there)
    big = np.where(inside[..., None], pts, np.nan)
    lo_env, hi_env = np.nanmin(big, axis=1), np.nanmax(big, axis=1)
    for a, n in enumerate(("x", "y", "z")):
        for suffix, fn, env in (("_lo90", np.minimum, lo_env), ("_lo95", np.minimum, lo_env),
                                ("_hi90", np.maximum, hi_env), ("_hi95", np.maximum, hi_env)):
            col = out[n + suffix].to_numpy().copy()
            col[bad] = fn(col[bad], env[:, a])
            out[n + suffix] = col
    # Velocities: seen by one camera, the rate along its ray is the depth's rate, which the
    # data do not give either; seen by none, every component. The same stated bound: within
    # v_bound of the mode along the ray (one view) or along each axis (no view).
    v0 = x[bad, 3:6]
    vel = np.empty((len(bad), 3 * n_grid, 3))
    v_along = v0[:, None, :] + (v_bound * lam)[None, :, None] * ray[bad][:, None, :]
    v_box = np.repeat(v0[:, None, :], 3 * n_grid, axis=1)
    for a in range(3):
        v_box[:, a * n_grid:(a + 1) * n_grid, a] += v_bound * lam[None, :]
    vel[one] = np.concatenate([v_along, v_along, v_along], axis=1)[one]
    vel[~one] = v_box[~one]
    v_lo, v_hi = vel.min(axis=1), vel.max(axis=1)
    sp = np.linalg.norm(vel, axis=2)
    sp_lo, sp_hi = sp.min(axis=1), sp.max(axis=1)
    if not one.all():  # the box around the mode: speeds from its nearest to its far corner
        gap = np.maximum(np.abs(v0) - v_bound, 0.0)
        sp_lo = np.where(one, sp_lo, np.linalg.norm(gap, axis=1))
        sp_hi = np.where(one, sp_hi, np.linalg.norm(np.abs(v0) + v_bound, axis=1))
    for n, lo, hi in (("vx", v_lo[:, 0], v_hi[:, 0]), ("vy", v_lo[:, 1], v_hi[:, 1]),
                      ("vz", v_lo[:, 2], v_hi[:, 2]), ("speed", sp_lo, sp_hi)):
        if n + "_lo90" not in out:
            continue
        for suffix, fn, env in (("_lo90", np.minimum, lo), ("_lo95", np.minimum, lo),
                                ("_hi90", np.maximum, hi), ("_hi95", np.maximum, hi)):
            col = out[n + suffix].to_numpy().copy()
            col[bad] = fn(col[bad], env)
            out[n + suffix] = col
    process.widen_derived(out, bad, x[bad, 2], lo_env[:, 2], hi_env[:, 2], inputs, theta,
                          consts)
    return out
