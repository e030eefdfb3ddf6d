"""Spotting outputs from a measured terminal velocity v_T(t) and burnout (physics.md sections 4.1
and 7): the viable fall height, the burnout-limited travel distance in a wind profile, and the
Albini/Tarifa linear-decay comparison, each with its interval from the v_T posterior.

- **Viable fall height** ``H(t) = int_t^{t_b} v_T(s) ds`` (m): the greatest height from which a
  brand of age ``t`` still lands burning, in still air (the measured generalisation of Albini's
  ``z_max``; physics.md 7). ``t_b`` is the burnout time (the start of the flight's final
  ``burnout`` run); where the flight ends before burnout, ``t_b`` is the last frame and every
  number is a lower bound (``burnout_observed`` False).
- **Travel distance**: a brand released at height ``h`` (m above the ground) at time ``t_r``
  falls at its terminal velocity, ``dz/dt = -v_T(t)``, and drifts with the mean wind,
  ``dx/dt = U(z)`` (Albini's assumptions), until it lands (``z`` = ``landing_height``) or burns
  out: ``distance = int_{t_r}^{min(t_land, t_b)} U(z(s)) ds``. The burnout-limited distance is
  that of a brand released at its viable fall height, landing just as it burns out: the
  farthest it can carry fire.
- **Linear decay** (Tarifa/Albini, physics.md 4.1): ``v_T = v0 + a t`` with ``a = -pi g K /
  (4 C_d) = -0.041 m/s^2``. ``a`` is fitted per phase (flaming, glowing, and the whole burning
  life) and judged: ``not linear`` when a quadratic term is significant (against the spread of
  the draws' quadratic terms and its misfit error on the median, the residuals' effective
  sample size used; p < ``alpha``) and bends the fit by more than ``min_deviation`` m/s; else
  by the slope's 90 % interval against the reference:
  ``consistent with linear decay`` (it contains it), ``decays faster`` (wholly below) or
  ``decays slower`` (wholly above); ``too short to judge`` under ``min_duration`` s.

**Intervals.** A fit stores per-frame quantiles of v_T (``trajectory.csv``), not path draws, so
draws are rebuilt from them (:func:`draws_from_quantiles`): lognormal per frame (as the Laplace
posterior of ``log v_T``), each frame's error split into a part common to the whole flight (the
air mapping's calibration: fan gain, core factor, a few %; at most the narrowest frame's width)
and a local remainder correlated over ``correlation_time`` (default 1 s, the smoothing scale of
physics.md 2.4; an assumption the files cannot check). ``correlation_time=math.inf`` makes it
fully correlated, the widest choice for the integrals; 0 independent frames (too narrow: see
the tests). Draws from a mean and covariance (:func:`draws_from_gaussian`) or given draws
(:class:`VtDraws` directly) work the same. Intervals are the 5 % and 95 % quantiles over
draws (``*_lo90``, ``*_hi90``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from fbtrack.analysis.phases import phase_runs, phase_series_from_detections
from fbtrack.analysis.velocity import ALBINI_SLOPE
from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_write_text

__all__ = ["VERDICTS", "VtDraws", "SpottingResult", "draws_from_quantiles",
           "draws_from_gaussian", "viable_fall_height", "travel_distance",
           "burnout_limited_distance", "linear_decay", "burnout_time", "default_wind",
           "spotting_analysis",
           "spotting_from_results", "spotting_table", "write_spotting"]

#: The verdicts of the linear-decay comparison.
VERDICTS = ("consistent with linear decay", "decays faster", "decays slower", "not linear",
            "too short to judge")
_Z90 = float(stats.norm.ppf(0.95))
_Q = (0.05, 0.5, 0.95)
SUMMARY_COLUMNS = ["quantity", "phase", "release_height", "value", "lo90", "hi90", "unit",
                   "verdict", "note"]

Wind = float | Callable[[np.ndarray], np.ndarray]


# ---------------------------------------------------------------------------------------------
# Draws of the v_T path
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VtDraws:
    """Posterior draws of a v_T path: ``time`` (T,) s increasing, ``samples`` (S, T) m/s
    (positive), ``median`` (T,) m/s (the fit's median path: the decay fit and the figure use
    it; default the draws' median) and ``source`` (how the draws were made)."""

    time: np.ndarray
    samples: np.ndarray
    median: np.ndarray | None = None
    source: str = "given draws"

    def __post_init__(self) -> None:
        t = np.asarray(self.time, float).reshape(-1)
        s = np.atleast_2d(np.asarray(self.samples, float))
        if s.shape[1] != len(t) or len(t) < 2:
            raise ValueError(f"VtDraws: samples must be (S, {len(t)}) with T >= 2, got "
                             f"{s.shape}")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ValueError("VtDraws: time must be finite and strictly increasing")
        if not np.all(np.isfinite(s)) or np.any(s < 0):
            raise ValueError("VtDraws: samples must be finite and >= 0 (m/s)")
        med = np.median(s, axis=0) if self.median is None else np.asarray(self.median, float)
        if med.shape != t.shape:
            raise ValueError(f"VtDraws: median must have shape {t.shape}, got {med.shape}")
        object.__setattr__(self, "time", t)
        object.__setattr__(self, "samples", s)
        object.__setattr__(self, "median", med)


def _fill(t: np.ndarray, y: np.ndarray, what: str) -> np.ndarray:
    ok = np.isfinite(y)
    if ok.sum() < 2:
        raise ValueError(f"{what}: fewer than 2 finite values")
    return y if ok.all() else np.interp(t, t[ok], y[ok])


def draws_from_quantiles(time: np.ndarray, median: np.ndarray, lo90: np.ndarray,
                         hi90: np.ndarray, n_draws: int = 400, correlation_time: float = 1.0,
                         common_sd: float | None = None, seed: int = 0) -> VtDraws:
    """Draws of v_T (S = ``n_draws``, T) from per-frame medians and 90 % bounds (m/s).

    Per frame ``log v_T ~ N(log median, sd_t)`` with ``sd_t = (log hi90 - log lo90) /
    (2 z_0.95)``, so every frame's quantiles are reproduced. Across frames the error is split
    as ``sd_t^2 = sd_c^2 + sd_l,t^2``: a common part ``sd_c`` (``common_sd``; default the
    smallest ``sd_t``: the air mapping's calibration error is shared by every frame and can be
    at most the narrowest frame's width), one number per draw, and a local remainder,
    exponentially correlated over ``correlation_time`` s (an AR(1) on the frame grid; 0:
    independent frames, ``math.inf``: as common as the rest, i.e. fully correlated, the widest
    choice for integrals). Frames with a missing value are interpolated from their neighbours.
    """
    t = np.asarray(time, float).reshape(-1)
    med = _fill(t, np.asarray(median, float).reshape(-1), "v_T median")
    lo = _fill(t, np.asarray(lo90, float).reshape(-1), "v_T lower 90 % bound")
    hi = _fill(t, np.asarray(hi90, float).reshape(-1), "v_T upper 90 % bound")
    if np.any(med <= 0) or np.any(lo <= 0) or np.any(hi < lo):
        raise ValueError("v_T quantiles must be positive with lo90 <= hi90")
    if not correlation_time >= 0:
        raise ValueError(f"correlation_time must be >= 0 (s), got {correlation_time}")
    sd = (np.log(hi) - np.log(lo)) / (2.0 * _Z90)
    sd_c = float(np.min(sd)) if common_sd is None else float(common_sd)
    if not 0.0 <= sd_c <= float(np.min(sd)) + 1e-12:
        raise ValueError(f"common_sd must lie in [0, {np.min(sd):.4g}] (the narrowest frame's "
                         f"log-sd), got {common_sd}")
    sd_l = np.sqrt(np.clip(sd ** 2 - sd_c ** 2, 0.0, None))
    rng = np.random.default_rng(seed)
    common = rng.standard_normal((n_draws, 1))
    xi = rng.standard_normal((n_draws, len(t)))
    if math.isinf(correlation_time):
        local = np.repeat(xi[:, :1], len(t), axis=1)
        how = "fully correlated in time"
    elif correlation_time == 0:
        local = xi
        how = f"common log-sd {sd_c:.3g}, the rest independent per frame"
    else:
        local = _ar1(t, xi, correlation_time)
        how = (f"common log-sd {sd_c:.3g}, the rest correlated over {correlation_time:g} s")
    return VtDraws(t, med * np.exp(sd_c * common + sd_l * local), med,
                   f"{n_draws} lognormal draws from the per-frame 90 % intervals ({how})")


def _ar1(t: np.ndarray, xi: np.ndarray, tau: float) -> np.ndarray:
    """Unit-variance stationary AR(1) paths (S, T) on the grid ``t`` from white noise ``xi``
    (S, T): correlation ``exp(-|dt| / tau)``."""
    dt = np.diff(t)
    rho = np.exp(-dt / tau)
    root = np.sqrt(1.0 - rho ** 2)
    if np.allclose(dt, dt[0], rtol=1e-9, atol=0.0) and root[0] > 0:  # a regular grid: filter
        from scipy.signal import lfilter

        x = xi.copy()
        x[:, 0] /= root[0]
        return lfilter([root[0]], [1.0, -rho[0]], x, axis=1)
    out = np.empty_like(xi)
    out[:, 0] = xi[:, 0]
    for k in range(1, xi.shape[1]):
        out[:, k] = rho[k - 1] * out[:, k - 1] + root[k - 1] * xi[:, k]
    return out


def draws_from_gaussian(time: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                        n_draws: int = 400, seed: int = 0, log: bool = False) -> VtDraws:
    """Draws of v_T from a Gaussian over the path: ``mean`` (T,), ``cov`` (T, T), of v_T (m/s)
    or, with ``log``, of ``log v_T``. Negative v_T draws are clipped to 0."""
    t = np.asarray(time, float).reshape(-1)
    mu = np.asarray(mean, float).reshape(-1)
    c = np.asarray(cov, float)
    if mu.shape != t.shape or c.shape != (len(t), len(t)):
        raise ValueError(f"mean must be ({len(t)},) and cov ({len(t)}, {len(t)}), got "
                         f"{mu.shape} and {c.shape}")
    jitter = 1e-12 * max(float(np.max(np.diag(c))), 1e-300)
    L = np.linalg.cholesky(c + jitter * np.eye(len(t)))
    x = mu + np.random.default_rng(seed).standard_normal((n_draws, len(t))) @ L.T
    v = np.exp(x) if log else np.clip(x, 0.0, None)
    return VtDraws(t, v, np.exp(mu) if log else mu,
                   f"{n_draws} draws from a Gaussian over {'log ' if log else ''}v_T")


# ---------------------------------------------------------------------------------------------
# Integrals
# ---------------------------------------------------------------------------------------------
def _cumtrapz(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cumulative trapezoid integral along the last axis, starting at 0."""
    inc = 0.5 * (v[..., 1:] + v[..., :-1]) * np.diff(t)
    return np.concatenate([np.zeros(v.shape[:-1] + (1,)), np.cumsum(inc, axis=-1)], axis=-1)


def _window(t: np.ndarray, v: np.ndarray, t0: float, t1: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """The grid ``t`` cut to [t0, t1] with both ends inserted, and ``v`` (..., T) on it
    (linear interpolation at the ends)."""
    inner = (t > t0) & (t < t1)
    ends = []
    for te in (t0, t1):
        i = int(np.clip(np.searchsorted(t, te), 1, len(t) - 1))
        w = (te - t[i - 1]) / (t[i] - t[i - 1])
        ends.append(v[..., i - 1:i] * (1.0 - w) + v[..., i:i + 1] * w)
    tg = np.concatenate([[t0], t[inner], [t1]])
    return tg, np.concatenate([ends[0], v[..., inner], ends[1]], axis=-1)


def _check_span(t: np.ndarray, t_burnout: float, what: str) -> None:
    if not t[0] <= t_burnout <= t[-1]:
        raise ValueError(f"{what}: burnout time {t_burnout} s outside the v_T record "
                         f"[{t[0]}, {t[-1]}] s")


def viable_fall_height(time: np.ndarray, v_T: np.ndarray, t_burnout: float) -> np.ndarray:
    """``H(t) = int_t^{t_b} v_T ds`` (m) at each of ``time`` (T,) s for v_T (T,) or (S, T)
    m/s (trapezoid rule; exact for v_T linear between frames); 0 at and after burnout
    ``t_burnout`` (s, may fall between frames)."""
    t = np.asarray(time, float)
    v = np.asarray(v_T, float)
    _check_span(t, t_burnout, "viable_fall_height")
    F = _cumtrapz(t, v)
    tg, vg = _window(t, v, t[0], t_burnout)
    Fb = _cumtrapz(tg, vg)[..., -1:]
    return np.clip(Fb - F, 0.0, None) * (t < t_burnout)


def _wind_function(wind: Wind | object) -> Callable[[np.ndarray], np.ndarray]:
    """A numpy ``U(z)`` (m/s at heights z m) from a number, a callable or an object with
    ``mean_speed`` (:class:`fbtrack.transport.air.BoundaryLayerWind`) or ``speed`` (a
    profile)."""
    if isinstance(wind, int | float):
        u = float(wind)
        return lambda z: np.full(np.shape(z), u)
    for name in ("mean_speed", "speed"):
        fn = getattr(wind, name, None)
        if callable(fn):
            return lambda z, fn=fn: np.asarray(fn(np.asarray(z, float)), float)
    if callable(wind):
        return lambda z: np.asarray(wind(np.asarray(z, float)), float)
    raise TypeError("wind must be a speed (m/s), a callable U(z) or a profile/wind object")


def travel_distance(time: np.ndarray, v_T: np.ndarray, t_burnout: float,
                    release_heights: Sequence[float] | np.ndarray, wind: Wind | object,
                    release_time: float | None = None, landing_height: float = 0.0
                    ) -> dict[str, np.ndarray]:
    """Downwind travel of a brand released at each height (m above the ground) at
    ``release_time`` (s, default the record's first frame), falling at v_T (T,) or (S, T) m/s
    and drifting with the mean wind ``wind`` (m/s: a number, ``U(z)``, or a profile), until it
    lands at ``landing_height`` m or burns out at ``t_burnout`` s.

    Returns arrays (S, H) (S = 1 for one path): ``distance`` (m), ``flight_time`` (s, until
    landing or burnout), ``lands_burning`` (bool: landed before burnout) and ``final_height``
    (m: the landing height, or the height at burnout).
    """
    t = np.asarray(time, float)
    v = np.atleast_2d(np.asarray(v_T, float))
    t_r = float(t[0] if release_time is None else release_time)
    _check_span(t, t_burnout, "travel_distance")
    if not t[0] <= t_r < t_burnout:
        raise ValueError(f"travel_distance: release time {t_r} s must lie in [{t[0]}, "
                         f"{t_burnout}) s (the record, before burnout)")
    heights = np.atleast_1d(np.asarray(release_heights, float))
    if np.any(heights <= landing_height):
        raise ValueError("travel_distance: release heights must be above the landing height")
    U = _wind_function(wind)
    tg, vg = _window(t, v, t_r, t_burnout)
    F = _cumtrapz(tg, vg)  # (S, M) m fallen since release
    S, M = F.shape
    u_land = float(U(np.array([landing_height]))[0])
    out = {k: np.empty((S, len(heights))) for k in ("distance", "flight_time", "final_height")}
    out["lands_burning"] = np.empty((S, len(heights)), bool)
    rows = np.arange(S)
    for i, h in enumerate(heights):
        drop = h - landing_height
        z = np.maximum(h - F, landing_height)
        W = U(z)
        G = _cumtrapz(tg, W)
        k = np.sum(F < drop, axis=1)  # grid points still aloft (F is non-decreasing)
        lands = k < M
        j = np.clip(k, 1, M - 1)
        f0, f1 = F[rows, j - 1], F[rows, j]
        frac = np.where(f1 > f0, (drop - f0) / np.where(f1 > f0, f1 - f0, 1.0), 1.0)
        t_land = tg[j - 1] + np.clip(frac, 0.0, 1.0) * (tg[j] - tg[j - 1])
        d_land = G[rows, j - 1] + 0.5 * (W[rows, j - 1] + u_land) * (t_land - tg[j - 1])
        out["distance"][:, i] = np.where(lands, d_land, G[:, -1])
        out["flight_time"][:, i] = np.where(lands, t_land, t_burnout) - t_r
        out["final_height"][:, i] = np.where(lands, landing_height, h - F[:, -1])
        out["lands_burning"][:, i] = lands
    return out


def burnout_limited_distance(time: np.ndarray, v_T: np.ndarray, t_burnout: float,
                             wind: Wind | object, release_time: float | None = None,
                             landing_height: float = 0.0) -> dict[str, np.ndarray]:
    """The farthest a brand carries fire: released at ``release_time`` from its viable fall
    height ``H(t_r)`` (above ``landing_height``), it lands as it burns out. Returns (S,) arrays
    ``release_height`` (m above the ground) and ``distance`` (m)."""
    t = np.asarray(time, float)
    v = np.atleast_2d(np.asarray(v_T, float))
    t_r = float(t[0] if release_time is None else release_time)
    _check_span(t, t_burnout, "burnout_limited_distance")
    tg, vg = _window(t, v, t_r, t_burnout)
    F = _cumtrapz(tg, vg)
    H = F[:, -1:] - F  # remaining fall height along the flight
    W = _wind_function(wind)(landing_height + H)
    return {"release_height": landing_height + H[:, 0], "distance": _cumtrapz(tg, W)[:, -1]}


# ---------------------------------------------------------------------------------------------
# The linear-decay comparison
# ---------------------------------------------------------------------------------------------
def _effective_n(residuals: np.ndarray) -> float:
    """n / tau_int, the integrated autocorrelation time taken as twice the lag (frames,
    interpolated) where the residuals' autocorrelation falls below 1/e: exact for an AR(1)
    (``(1 + rho)/(1 - rho)`` for long correlations), close for smooth correlations, and steadier
    on short series than a window summed to the first negative lag (neighbouring v_T estimates
    of a smoother are far from independent)."""
    r = residuals - residuals.mean()
    n = len(r)
    var = float(np.dot(r, r))
    if n < 4 or var <= 0:
        return float(n)
    acf = np.correlate(r, r, mode="full")[n - 1:] / var
    below = np.flatnonzero(acf < math.exp(-1.0))
    k = int(below[0]) if len(below) else n - 1
    lag = (k - 1) + (acf[k - 1] - math.exp(-1.0)) / max(acf[k - 1] - acf[k], 1e-12) \
        if len(below) else float(k)
    return float(min(max(n / max(2.0 * lag, 1.0), 1.0), n))


def _fit_line(t: np.ndarray, y: np.ndarray) -> tuple[float, float, np.ndarray]:
    A = np.stack([np.ones_like(t), t], axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return float(coef[0]), float(coef[1]), y - A @ coef


def linear_decay(time: np.ndarray, median: np.ndarray, samples: np.ndarray | None = None,
                 reference: float = ALBINI_SLOPE, reference_halfwidth: float = 0.0,
                 alpha: float = 0.01, min_deviation: float = 0.05, min_duration: float = 3.0,
                 seed: int = 0) -> dict[str, float | str | int]:
    """Fit ``v_T = v0 + a (t - t_start)`` to one stretch of the flight and judge it against
    the Tarifa/Albini slope ``reference`` (m/s^2, +- ``reference_halfwidth``).

    ``time`` (n,) s, ``median`` (n,) m/s (the fit's median path over the stretch), ``samples``
    (S, n) draws of v_T over it (optional). The slope's interval combines the spread of the
    draws' least-squares slopes with the line's misfit on the median (its standard error with
    the residuals' effective sample size): 5 % and 95 % quantiles of ``a_s + se z_s``, ``z_s``
    Student t with n_eff - 2 degrees of freedom. The quadratic term of a fit in scaled time is
    tested the same way (t, two-sided):
    ``not linear`` needs ``p < alpha`` and a bend of more than ``min_deviation`` m/s.

    Returns ``n_frames, duration`` (s), ``v0`` (m/s at the first frame), ``slope, slope_lo90,
    slope_hi90`` (m/s^2), ``slope_se`` (the misfit part), ``curvature_p`` (two-sided p-value
    of the quadratic term), ``max_deviation`` (m/s, the quadratic fit from the line), ``n_eff`` and
    ``verdict`` (one of :data:`VERDICTS`).
    """
    t = np.asarray(time, float)
    y = np.asarray(median, float)
    ok = np.isfinite(t) & np.isfinite(y)
    t, y = t[ok], y[ok]
    out: dict[str, float | str | int] = {
        "n_frames": int(len(t)), "duration": float(np.ptp(t)) if len(t) else 0.0,
        "v0": math.nan, "slope": math.nan, "slope_lo90": math.nan, "slope_hi90": math.nan,
        "slope_se": math.nan, "curvature_p": math.nan, "max_deviation": math.nan,
        "n_eff": math.nan, "slope_ref": reference, "verdict": VERDICTS[4]}
    if len(t) < 5 or out["duration"] < min_duration:
        return out
    tc = t - t[0]
    v0, a, res1 = _fit_line(tc, y)
    # quadratic in a centred, scaled time (well conditioned); residuals give n_eff
    s = (tc - tc.mean()) / max(np.ptp(tc) / 2.0, 1e-12)
    A2 = np.stack([np.ones_like(s), s, s ** 2 - np.mean(s ** 2)], axis=1)
    c2, *_ = np.linalg.lstsq(A2, y, rcond=None)
    res2 = y - A2 @ c2
    scale = max(float(np.mean(y ** 2)), 1e-300)
    n = len(t)
    n_eff = _effective_n(res2)
    n_eff1 = _effective_n(res1)
    rss1, rss2 = float(res1 @ res1), float(res2 @ res2)
    # misfit standard errors (slope; quadratic term) with the residuals' effective size
    se = (math.sqrt(rss1 / max(n - 2, 1) / float(np.sum((tc - tc.mean()) ** 2)))
          * math.sqrt((n - 2) / max(n_eff1 - 2.0, 1.0)))
    cov2 = np.linalg.inv(A2.T @ A2) * rss2 / max(n_eff - 3.0, 1.0)
    se_c2 = math.sqrt(max(float(cov2[2, 2]), 0.0))
    line = A2[:, :2] @ np.linalg.lstsq(A2[:, :2], y, rcond=None)[0]
    dev = float(np.max(np.abs(A2 @ c2 - line)))
    rng = np.random.default_rng(seed)
    if samples is not None:
        sm = np.asarray(samples, float)[:, ok]
        d = tc - tc.mean()
        slopes = (sm - sm.mean(axis=1, keepdims=True)) @ d / float(d @ d)
        curv_sd = float(np.std(sm @ np.linalg.pinv(A2).T[:, 2]))
    else:
        slopes, curv_sd = np.full(2000, a), 0.0
    # Student t: with a handful of effective points the misfit's sd is itself uncertain
    draws = slopes + se * rng.standard_t(max(n_eff1 - 2.0, 1.0), len(slopes))
    lo, hi = (float(q) for q in np.quantile(draws, [0.05, 0.95]))
    # the quadratic term against its posterior spread plus its misfit error
    sd_c2 = math.hypot(curv_sd, se_c2)
    if sd_c2 > 0:
        p_curv = float(2.0 * stats.t.sf(abs(c2[2]) / sd_c2, max(n_eff - 3.0, 1.0)))
    else:  # an exact line or an exact parabola
        p_curv = 1.0 if abs(c2[2]) <= 1e-12 * math.sqrt(scale) else 0.0
    ref_lo, ref_hi = reference - reference_halfwidth, reference + reference_halfwidth
    if p_curv < alpha and dev > min_deviation:
        verdict = VERDICTS[3]
    elif hi < ref_lo:
        verdict = VERDICTS[1]
    elif lo > ref_hi:
        verdict = VERDICTS[2]
    else:
        verdict = VERDICTS[0]
    out.update({"v0": v0, "slope": a, "slope_lo90": lo, "slope_hi90": hi, "slope_se": se,
                "curvature_p": p_curv, "max_deviation": dev, "n_eff": n_eff,
                "verdict": verdict})
    return out


# ---------------------------------------------------------------------------------------------
# One flight
# ---------------------------------------------------------------------------------------------
@dataclass
class SpottingResult:
    """The spotting outputs of one flight.

    ``table`` (the summary, columns :data:`SUMMARY_COLUMNS`), ``viable_height`` (``time, H,
    H_lo90, H_hi90`` m), ``distance`` (per release height: ``release_height`` m,
    ``distance, distance_lo90, distance_hi90`` m, ``flight_time, flight_time_lo90,
    flight_time_hi90`` s, ``p_lands_burning``), ``decay`` (per phase: :func:`linear_decay`'s
    numbers), ``draws``, ``phase`` (T,) labels or None, ``t_burnout`` s, ``burnout_observed``,
    ``release_time`` s, ``wind`` (description), ``notes``.
    """

    table: pd.DataFrame
    viable_height: pd.DataFrame
    distance: pd.DataFrame
    decay: pd.DataFrame
    draws: VtDraws
    phase: np.ndarray | None
    t_burnout: float
    burnout_observed: bool
    release_time: float
    wind: str
    notes: list[str] = field(default_factory=list)


def _q(x: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lo, med, hi = np.quantile(x, _Q, axis=axis)
    return med, lo, hi


def _describe_wind(wind: Wind | object) -> str:
    if isinstance(wind, int | float):
        return f"uniform {float(wind):g} m/s"
    prof = getattr(wind, "profile", wind)
    name = type(prof).__name__
    if name == "LogProfile":
        return (f"log law: u* {prof.friction_velocity:.3g} m/s, z0 {prof.roughness_length:g} m,"
                f" d {prof.displacement:g} m")
    if name == "PowerProfile":
        return (f"power law: {prof.reference_speed:g} m/s at {prof.reference_height:g} m, "
                f"alpha {prof.exponent:g}, d {prof.displacement:g} m")
    return getattr(wind, "__name__", name)


def default_wind():
    """The wind used when none is given: a log law through 10 m/s at 10 m over z0 = 0.1 m
    (open, scattered-shrub country), no displacement."""
    from fbtrack.transport.air import LogProfile

    return LogProfile.from_reference(10.0, 10.0, 0.1)


def burnout_time(time: np.ndarray, phase: np.ndarray | None,
                 min_phase_duration: float = 0.5) -> tuple[float, bool]:
    """(burnout time s, observed): the start of the flight's final ``burnout`` run (after the
    minimum-duration merge of :func:`fbtrack.analysis.phases.phase_runs`), or the last frame
    and False where the flight does not end in burnout (or has no phases)."""
    t = np.asarray(time, float)
    if phase is None:
        return float(t[-1]), False
    runs = phase_runs(t, np.asarray(phase, dtype=object), min_phase_duration)
    runs = runs[runs["phase"].notna()]
    if len(runs) and runs.iloc[-1]["phase"] == "burnout":
        return float(max(runs.iloc[-1]["start"], t[0])), True
    return float(t[-1]), False


def spotting_analysis(draws: VtDraws, phase: np.ndarray | None = None,
                      wind: Wind | object | None = None,
                      release_heights: Sequence[float] | np.ndarray | None = None,
                      release_time: float | None = None, t_burnout: float | None = None,
                      landing_height: float = 0.0, min_phase_duration: float = 0.5,
                      reference: float = ALBINI_SLOPE, seed: int = 0) -> SpottingResult:
    """The spotting outputs of one flight from draws of its v_T path.

    ``phase`` (T,) per-frame labels (``flaming``, ``glowing``, ``burnout``; None/NaN unknown)
    give the burnout time (:func:`burnout_time`, unless ``t_burnout`` s is given) and the
    stretches of the decay fit; without them the whole record is one stretch and burnout is not
    observed. ``wind``: m/s, ``U(z)`` or a profile (default :func:`default_wind`).
    ``release_heights`` (m above ``landing_height``; default 12 heights up to 1.25 times the
    median viable fall height); ``release_time`` (s, default the first frame).
    """
    t, S = draws.time, draws.samples
    notes: list[str] = []
    if t_burnout is None:
        t_b, observed = burnout_time(t, phase, min_phase_duration)
    else:
        t_b, observed = float(t_burnout), True
    if not observed:
        notes.append(f"burnout not observed (record ends at {t_b:.2f} s): fall heights, "
                     "flight times and distances are lower bounds")
    t_r = float(t[0] if release_time is None else release_time)
    wind = default_wind() if wind is None else wind
    H = viable_fall_height(t, S, t_b)
    h_med, h_lo, h_hi = _q(H)
    viable = pd.DataFrame({"time": t, "H": h_med, "H_lo90": h_lo, "H_hi90": h_hi})
    limit = burnout_limited_distance(t, S, t_b, wind, t_r, landing_height)
    H0 = limit["release_height"] - landing_height  # (S,) viable fall height at release
    if release_heights is None:
        top = 1.25 * float(np.median(H0))
        release_heights = landing_height + top * np.arange(1, 13) / 12.0
    heights = np.asarray(release_heights, float)
    trav = travel_distance(t, S, t_b, heights, wind, t_r, landing_height)
    d_med, d_lo, d_hi = _q(trav["distance"])
    f_med, f_lo, f_hi = _q(trav["flight_time"])
    dist = pd.DataFrame({"release_height": heights, "distance": d_med, "distance_lo90": d_lo,
                         "distance_hi90": d_hi, "flight_time": f_med, "flight_time_lo90": f_lo,
                         "flight_time_hi90": f_hi,
                         "p_lands_burning": trav["lands_burning"].mean(axis=0)})

    stretches: list[tuple[str, np.ndarray]] = []
    burning = t <= t_b
    if phase is not None:
        lab = np.array([str(p).strip().lower() if isinstance(p, str) else "" for p in phase])
        for name in ("flaming", "glowing"):
            stretches.append((name, (lab == name) & burning))
        stretches.append(("burning", burning & np.isin(lab, ["flaming", "glowing"])))
    else:
        stretches.append(("burning", burning))
    decay_rows = []
    for name, sel in stretches:
        row = linear_decay(t[sel], draws.median[sel], S[:, sel], reference=reference, seed=seed)
        decay_rows.append({"phase": name, **row})
    decay = pd.DataFrame(decay_rows)

    rows = [
        {"quantity": "burnout time", "value": t_b, "unit": "s",
         "note": "observed" if observed else "not observed: lower bound (end of record)"},
        {"quantity": "viable fall height", "value": float(np.median(H0)),
         "lo90": float(np.quantile(H0, 0.05)), "hi90": float(np.quantile(H0, 0.95)),
         "unit": "m", "note": f"from release at {t_r:.2f} s to burnout, still air"},
        {"quantity": "flight time to burnout", "value": t_b - t_r, "unit": "s"},
        {"quantity": "burnout-limited distance", "value": float(np.median(limit["distance"])),
         "lo90": float(np.quantile(limit["distance"], 0.05)),
         "hi90": float(np.quantile(limit["distance"], 0.95)), "unit": "m",
         "release_height": float(np.median(limit["release_height"])),
         "note": f"released at its viable fall height; wind {_describe_wind(wind)}"},
    ]
    for _, r in dist.iterrows():
        rows.append({"quantity": "travel distance", "release_height": r["release_height"],
                     "value": r["distance"], "lo90": r["distance_lo90"],
                     "hi90": r["distance_hi90"], "unit": "m",
                     "note": f"P(lands burning) = {r['p_lands_burning']:.2f}"})
    for _, r in decay.iterrows():
        rows.append({"quantity": "v_T slope", "phase": r["phase"], "value": r["slope"],
                     "lo90": r["slope_lo90"], "hi90": r["slope_hi90"], "unit": "m/s^2",
                     "verdict": r["verdict"],
                     "note": f"Tarifa/Albini {reference:.3f} m/s^2; {r['duration']:.1f} s, "
                             f"curvature p = {r['curvature_p']:.2g}"})
    table = pd.DataFrame(rows).reindex(columns=SUMMARY_COLUMNS)
    if not observed:
        table.loc[table["unit"].isin(["m", "s"]) & (table["quantity"] != "burnout time"),
                  "note"] = table["note"].fillna("").astype(str) + " (lower bound)"
    notes.append(f"v_T intervals: {draws.source}")
    return SpottingResult(table, viable, dist, decay, draws,
                          None if phase is None else np.asarray(phase, dtype=object), t_b,
                          observed, t_r, _describe_wind(wind), notes)


# ---------------------------------------------------------------------------------------------
# A results folder
# ---------------------------------------------------------------------------------------------
def _phase_labels(times: np.ndarray, runs: pd.DataFrame) -> np.ndarray:
    """Per-time labels from phase runs (``start <= t < end``), None outside every run."""
    out = np.full(len(times), None, dtype=object)
    for _, r in runs.iterrows():
        if isinstance(r["phase"], str):
            out[(times >= r["start"] - 1e-9) & (times < r["end"] - 1e-9)] = r["phase"]
    return out


def spotting_from_results(results_dir: str | Path, wind: Wind | object | None = None,
                          release_heights: Sequence[float] | np.ndarray | None = None,
                          n_draws: int = 400, correlation_time: float = 1.0,
                          min_phase_duration: float = 0.5, seed: int = 0,
                          **kwargs) -> SpottingResult:
    """:func:`spotting_analysis` of a fit's results folder: v_T quantiles from
    ``trajectory.csv`` (or ``posterior.nc``), draws by :func:`draws_from_quantiles`, phases
    from ``detections.csv``/``.parquet`` (the per-frame phase labels of ``fbtrack detect``;
    without them no phase split and no observed burnout), ``fit_summary.json``'s model checked
    when present. Other keywords go to :func:`spotting_analysis`."""
    from fbtrack.io.results import read_trajectory

    res = Path(results_dir)
    if not res.is_dir():
        raise InputError("results folder not found", res)
    path = next((res / n for n in ("trajectory.csv", "posterior.nc") if (res / n).is_file()),
                res / "trajectory.csv")
    traj = read_trajectory(path)
    summary_path = res / "fit_summary.json"
    if summary_path.is_file():
        try:
            model = json.loads(summary_path.read_text()).get("model")
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read fit summary: {exc}", summary_path) from None
        if model not in (None, "drag") and not np.isfinite(traj["v_T"].to_numpy(float)).any():
            raise InputError(f"the fit's model is {model!r}: it estimates no terminal "
                             "velocity (spotting needs a drag fit)", summary_path)
    v = traj["v_T"].to_numpy(float)
    if np.isfinite(v).sum() < 2:
        raise InputError("no terminal velocity in the trajectory (column 'v_T' empty): "
                         "spotting needs a drag fit", path)
    lo, hi = traj["v_T_lo90"].to_numpy(float), traj["v_T_hi90"].to_numpy(float)
    if np.isfinite(lo).sum() < 2 or np.isfinite(hi).sum() < 2:
        raise InputError("the trajectory has no v_T interval (columns v_T_lo90, v_T_hi90)",
                         path)
    t = traj["time"].to_numpy(float)
    try:
        draws = draws_from_quantiles(t, v, lo, hi, n_draws, correlation_time, seed=seed)
    except ValueError as exc:
        raise InputError(f"v_T columns: {exc}", path) from None
    phase = None
    notes: list[str] = []
    for name in ("detections.csv", "detections.parquet"):
        dpath = res / name
        if dpath.is_file():
            try:
                det = (pd.read_parquet(dpath) if dpath.suffix == ".parquet"
                       else pd.read_csv(dpath))
            except (OSError, ValueError) as exc:
                raise InputError(f"cannot read detections: {exc}", dpath) from None
            if not {"camera", "time"} <= set(det.columns):
                raise InputError("detections lack the 'camera' and 'time' columns", dpath)
            series = phase_series_from_detections(det)
            if len(series):
                runs = phase_runs(series["time"].to_numpy(float),
                                  series["phase"].to_numpy(object), min_phase_duration)
                phase = _phase_labels(t, runs)
            break
    if phase is None:
        notes.append("no per-frame phase labels (detections without 'phase'): one stretch, "
                     "burnout not observed")
    out = spotting_analysis(draws, phase, wind, release_heights,
                            min_phase_duration=min_phase_duration, seed=seed, **kwargs)
    out.notes[:0] = notes
    return out


def spotting_table(results_dir: str | Path, **kwargs) -> pd.DataFrame:
    """The summary table of :func:`spotting_from_results` (what a report shows)."""
    return spotting_from_results(results_dir, **kwargs).table


def write_spotting(result: SpottingResult, folder: str | Path) -> dict[str, Path]:
    """Write the tables as CSV, each atomically: ``spotting.csv`` (summary),
    ``spotting_viable_height.csv``, ``spotting_distance.csv``, ``spotting_decay.csv``. Returns
    the paths by table name."""
    folder = Path(folder)
    tables: Mapping[str, pd.DataFrame] = {
        "spotting": result.table, "spotting_viable_height": result.viable_height,
        "spotting_distance": result.distance, "spotting_decay": result.decay}
    return {name: atomic_write_text(folder / f"{name}.csv", df.to_csv(index=False))
            for name, df in tables.items()}
