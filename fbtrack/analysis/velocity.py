"""Velocity statistics (Fig. 8), velocity-time distributions (Fig. 9) and terminal velocity per
combustion phase, with the slope of v_T(t) set against the Tarifa/Albini burning law.

Box-plot numbers follow the paper's (and matplotlib's) convention: the box spans the 25th to 75th
percentile, whiskers reach the most extreme values within 1.5 IQR of the box, points beyond are
outliers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
from scipy import stats as _stats

#: Tarifa/Albini constants: C_d of a broadside cylinder and the burning-rate constant K.
ALBINI_CD = 1.2
ALBINI_K = 0.0064
#: dv_T/dt = -pi g K / (4 C_d) (m/s^2), constant for a burning cylinder (physics.md 4.1).
ALBINI_SLOPE = -math.pi * 9.81 * ALBINI_K / (4.0 * ALBINI_CD)

VELOCITY_COLUMNS = ("vx", "vy", "vz", "speed")


def box_stats(values: np.ndarray, whis: float = 1.5) -> dict[str, float | int | np.ndarray]:
    """Box-plot numbers of a sample (NaN ignored).

    Returns ``n, mean, median, q1, q3, iqr, whisker_lo, whisker_hi`` (the most extreme data
    within ``whis`` IQR of the box), ``n_outliers`` and ``outliers`` (array), as matplotlib's
    ``boxplot`` draws them (linear-interpolated percentiles).
    """
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        nan = float("nan")
        return {"n": 0, "mean": nan, "median": nan, "q1": nan, "q3": nan, "iqr": nan,
                "whisker_lo": nan, "whisker_hi": nan, "n_outliers": 0, "outliers": np.array([])}
    q1, med, q3 = np.percentile(x, [25, 50, 75])
    iqr = q3 - q1
    lo_lim, hi_lim = q1 - whis * iqr, q3 + whis * iqr
    inside = x[(x >= lo_lim) & (x <= hi_lim)]
    outliers = x[(x < lo_lim) | (x > hi_lim)]
    return {
        "n": len(x), "mean": float(x.mean()), "median": float(med), "q1": float(q1),
        "q3": float(q3), "iqr": float(iqr),
        "whisker_lo": float(inside.min()) if len(inside) else float(q1),
        "whisker_hi": float(inside.max()) if len(inside) else float(q3),
        "n_outliers": len(outliers), "outliers": np.sort(outliers),
    }


def velocity_statistics(table: pd.DataFrame, columns: Sequence[str] = VELOCITY_COLUMNS,
                        mask: np.ndarray | None = None) -> pd.DataFrame:
    """Box-plot numbers (Fig. 8) of each velocity column of a trajectory table (m/s).

    ``mask`` (T,) bool selects frames (e.g. the burning period or both-side-view frames).
    Returns one row per column with the keys of :func:`box_stats` (``outliers`` as a list).
    """
    rows = []
    sel = np.ones(len(table), bool) if mask is None else np.asarray(mask, bool)
    for col in columns:
        if col not in table:
            continue
        s = box_stats(table[col].to_numpy(float)[sel])
        s["outliers"] = s["outliers"].tolist()
        rows.append({"component": col, **s})
    return pd.DataFrame(rows)


def _gaussian_smooth(y: np.ndarray, sigma_bins: float) -> np.ndarray:
    """Gaussian smoothing along bins that keeps the total (mass lost off the ends is put back
    by renormalising the kernel at the edges)."""
    if sigma_bins <= 0:
        return y.copy()
    half = int(math.ceil(4 * sigma_bins))
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_bins) ** 2)
    num = np.convolve(y, k, mode="same")
    den = np.convolve(np.ones_like(y), k, mode="same")
    out = num / den
    total = y.sum()
    return out * (total / out.sum()) if out.sum() > 0 else out


def velocity_time_distribution(speed: np.ndarray, frame_interval: float,
                               bins: np.ndarray | None = None, mask: np.ndarray | None = None,
                               smooth_bins: float = 1.5) -> pd.DataFrame:
    """Time spent in each speed bin (Fig. 9), s.

    Each selected frame with a finite speed counts ``frame_interval`` seconds into its bin.
    ``mask`` (T,) selects frames (the paper: frames seen by both side views). ``bins`` are bin
    edges in m/s (default 0 to 5 m/s by 0.1). Returns ``bin_lo, bin_hi, bin_centre, time``
    (s) and ``time_smoothed`` (s, a Gaussian of ``smooth_bins`` bins with the same total).
    """
    if bins is None:
        bins = np.round(np.arange(0.0, 5.0 + 1e-9, 0.1), 10)
    bins = np.asarray(bins, float)
    v = np.asarray(speed, float)
    if mask is not None:
        v = v[np.asarray(mask, bool)]
    v = v[np.isfinite(v)]
    counts, _ = np.histogram(np.clip(v, bins[0], bins[-1]), bins=bins)
    time = counts * float(frame_interval)
    return pd.DataFrame({"bin_lo": bins[:-1], "bin_hi": bins[1:],
                         "bin_centre": 0.5 * (bins[:-1] + bins[1:]), "time": time,
                         "time_smoothed": _gaussian_smooth(time.astype(float), smooth_bins)})


def velocity_time_distributions(runs: Mapping[str, pd.DataFrame], frame_interval: float,
                                bins: np.ndarray | None = None, mask_column: str | None = None,
                                smooth_bins: float = 1.5) -> pd.DataFrame:
    """:func:`velocity_time_distribution` of several runs (each a table with ``speed``, and
    the boolean ``mask_column`` when given) in one long table with a ``run`` column and
    ``visible_time`` (s, the run's total counted time), plus the mean over runs as run
    ``"mean"`` (Fig. 9's thick black line)."""
    parts = []
    for name, table in runs.items():
        mask = table[mask_column].to_numpy(bool) if mask_column else None
        d = velocity_time_distribution(table["speed"].to_numpy(float), frame_interval, bins,
                                       mask, smooth_bins)
        d.insert(0, "run", str(name))
        d["visible_time"] = float(d["time"].sum())
        parts.append(d)
    if not parts:
        return pd.DataFrame()
    out = pd.concat(parts, ignore_index=True)
    mean = out.groupby("bin_centre", as_index=False)[["bin_lo", "bin_hi", "time",
                                                      "time_smoothed"]].mean()
    mean.insert(0, "run", "mean")
    mean["visible_time"] = float(mean["time"].sum())
    return pd.concat([out, mean[out.columns]], ignore_index=True)


def _slope_fit(t: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """OLS slope, its standard error corrected for lag-1 autocorrelation of the residuals
    (n_eff = n (1 - r) / (1 + r): neighbouring v_T estimates of a smoother are not
    independent), and n_eff."""
    n = len(t)
    if n < 3 or np.ptp(t) == 0:
        return float("nan"), float("nan"), float(n)
    res = _stats.linregress(t, y)
    r_t = y - (res.intercept + res.slope * t)
    r1 = 0.0
    if n > 3 and np.std(r_t) > 0:
        r1 = float(np.corrcoef(r_t[:-1], r_t[1:])[0, 1])
        r1 = min(max(r1, 0.0), 0.99)
    n_eff = max(n * (1 - r1) / (1 + r1), 3.0)
    se = float(res.stderr) * math.sqrt((n - 2) / max(n_eff - 2, 1.0))
    return float(res.slope), se, n_eff


def terminal_velocity_by_phase(time: np.ndarray, v_T: np.ndarray, phase: np.ndarray,
                               v_T_lo: np.ndarray | None = None,
                               v_T_hi: np.ndarray | None = None,
                               phases: Sequence[str] = ("flaming", "glowing", "burnout"),
                               reference_slope: float = ALBINI_SLOPE) -> pd.DataFrame:
    """Terminal velocity per combustion phase.

    Parameters: per-frame ``time`` (s), ``v_T`` (m/s, e.g. the posterior median), ``phase``
    labels, and optionally the per-frame 90 % bounds ``v_T_lo, v_T_hi`` (m/s).

    Returns one row per phase present: ``phase, n_frames, duration`` (s, frames times the frame
    interval), ``v_T_median`` (median over the phase's frames), ``v_T_p05, v_T_p95`` (spread of
    v_T over the phase), ``v_T_lo90, v_T_hi90`` (median over the phase of the per-frame 90 %
    bounds, if given), ``slope`` (m/s^2, least squares of v_T on time over the phase's frames),
    ``slope_se`` (corrected for autocorrelation), ``slope_ref`` (the Albini -0.041 m/s^2) and
    ``slope_z`` ((slope - slope_ref) / slope_se).
    """
    t = np.asarray(time, float)
    v = np.asarray(v_T, float)
    ph = np.asarray(phase, dtype=object)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else float("nan")
    rows = []
    for name in phases:
        sel = (ph == name) & np.isfinite(v) & np.isfinite(t)
        if not sel.any():
            continue
        slope, se, n_eff = _slope_fit(t[sel], v[sel])
        row = {
            "phase": name, "n_frames": int(sel.sum()), "duration": float(sel.sum() * dt),
            "v_T_median": float(np.median(v[sel])),
            "v_T_p05": float(np.percentile(v[sel], 5)),
            "v_T_p95": float(np.percentile(v[sel], 95)),
            "v_T_lo90": float("nan"), "v_T_hi90": float("nan"),
            "slope": slope, "slope_se": se, "n_eff": n_eff, "slope_ref": reference_slope,
            "slope_z": (slope - reference_slope) / se if se and np.isfinite(se) and se > 0
            else float("nan"),
        }
        if v_T_lo is not None and v_T_hi is not None:
            lo = np.asarray(v_T_lo, float)[sel]
            hi = np.asarray(v_T_hi, float)[sel]
            if np.isfinite(lo).any() and np.isfinite(hi).any():
                row["v_T_lo90"] = float(np.nanmedian(lo))
                row["v_T_hi90"] = float(np.nanmedian(hi))
        rows.append(row)
    return pd.DataFrame(rows)
