"""Compare a flight model's trajectory (6-DOF, 3-DOF, any transport code) with a fitted flight.

A modeller runs their firebrand transport model for the measured brand and writes its
trajectory as a table: ``time`` (s) and any of ``x, y, z`` (m), ``vx, vy, vz, speed`` (m/s),
``v_T`` (m/s) in fbtrack's tunnel frame (``docs/conventions.md``). The comparison puts the
model on the fitted flight's clock (with a fixed or fitted time offset, since a model's t = 0 is
rarely the insertion), interpolates it onto the fitted frames and scores each quantity against
the posterior: the model's bias and RMS difference from the posterior median, and how often the
model lies inside the 90 % interval. The posterior's 90 % half-width / 1.645 stands in for its
sd, so ``z_rms`` near 1 and ``inside90`` near 0.9 mean "indistinguishable from the
measurement"; a larger ``z_rms`` is a model-data discrepancy the measurement resolves.

Shapes: every per-frame array is (T,) over the fitted trajectory's frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.errors import InputError

__all__ = ["QUANTITIES", "Z90", "ModelComparison", "read_model_trajectory", "compare_with_model"]

#: Quantities a model table may carry (SI units), in display order.
QUANTITIES = ("x", "y", "z", "vx", "vy", "vz", "speed", "v_T")
#: The standard normal quantile of 0.95: a 90 % interval's half-width over the sd.
Z90 = 1.6448536269514722


@dataclass
class ModelComparison:
    """Result of :func:`compare_with_model`.

    ``offset``: seconds added to the model's time to put it on the fitted clock.
    ``summary``: one row per quantity: ``quantity, n, bias, rms, z_rms, inside90`` (bias and
    rms in the quantity's SI unit, model minus posterior median).
    ``aligned``: per fitted frame inside the model's time span: ``time`` and for each compared
    quantity ``<q>`` (posterior median), ``<q>_lo90``, ``<q>_hi90``, ``<q>_model``.
    """

    offset: float
    summary: pd.DataFrame
    aligned: pd.DataFrame
    quantities: tuple[str, ...]


def read_model_trajectory(path: str | Path) -> pd.DataFrame:
    """A model's trajectory table (CSV or Parquet) with ``time`` and at least one of
    :data:`QUANTITIES`; rows sorted by time, times strictly increasing.

    Raises :class:`InputError` naming the file when the table cannot be read, has no ``time``
    or no known quantity, or holds non-finite or repeated times.
    """
    from fbtrack.io.tables import read_table

    df = read_table(path, columns=["time"])
    known = [q for q in QUANTITIES if q in df.columns]
    if not known:
        raise InputError(f"model trajectory has none of the columns {', '.join(QUANTITIES)} "
                         f"(columns: {', '.join(map(str, df.columns))})", path)
    t = pd.to_numeric(df["time"], errors="coerce").to_numpy(float)
    if not np.all(np.isfinite(t)):
        raise InputError("model trajectory: 'time' has empty or non-numeric values", path)
    df = df.assign(time=t).sort_values("time", kind="stable").reset_index(drop=True)
    if np.any(np.diff(df["time"].to_numpy()) <= 0):
        raise InputError("model trajectory: repeated times", path)
    for q in known:
        df[q] = pd.to_numeric(df[q], errors="coerce")
    return df[["time", *known]]


def _aligned(trajectory: pd.DataFrame, model: pd.DataFrame, quantities: Sequence[str],
             offset: float) -> pd.DataFrame:
    """The fitted frames inside the shifted model's span, with the model interpolated."""
    tm = model["time"].to_numpy(float) + offset
    t = trajectory["time"].to_numpy(float)
    keep = (t >= tm[0]) & (t <= tm[-1])
    out = {"time": t[keep]}
    for q in quantities:
        out[q] = trajectory[q].to_numpy(float)[keep]
        out[f"{q}_lo90"] = trajectory[f"{q}_lo90"].to_numpy(float)[keep]
        out[f"{q}_hi90"] = trajectory[f"{q}_hi90"].to_numpy(float)[keep]
        mv = model[q].to_numpy(float)
        ok = np.isfinite(mv)
        out[f"{q}_model"] = (np.interp(t[keep], tm[ok], mv[ok]) if ok.sum() >= 2
                             else np.full(keep.sum(), np.nan))
    return pd.DataFrame(out)


def _scores(al: pd.DataFrame, q: str) -> dict[str, float]:
    med, lo, hi, mod = (al[c].to_numpy(float) for c in (q, f"{q}_lo90", f"{q}_hi90",
                                                        f"{q}_model"))
    ok = np.isfinite(med) & np.isfinite(lo) & np.isfinite(hi) & np.isfinite(mod)
    if not ok.any():
        return {"quantity": q, "n": 0, "bias": np.nan, "rms": np.nan, "z_rms": np.nan,
                "inside90": np.nan}
    d = mod[ok] - med[ok]
    sd = np.maximum((hi[ok] - lo[ok]) / (2 * Z90), 1e-12)
    return {"quantity": q, "n": int(ok.sum()), "bias": float(np.mean(d)),
            "rms": float(np.sqrt(np.mean(d * d))),
            "z_rms": float(np.sqrt(np.mean((d / sd) ** 2))),
            "inside90": float(np.mean((mod[ok] >= lo[ok]) & (mod[ok] <= hi[ok])))}


def _misfit(trajectory, model, quantities, offset) -> float:
    """Mean squared standardized difference over the compared quantities (inf: no overlap)."""
    al = _aligned(trajectory, model, quantities, offset)
    total, n = 0.0, 0
    for q in quantities:
        s = _scores(al, q)
        if s["n"]:
            total += s["z_rms"] ** 2 * s["n"]
            n += s["n"]
    return total / n if n >= 10 else np.inf


def compare_with_model(trajectory: pd.DataFrame, model: pd.DataFrame,
                       quantities: Sequence[str] | None = None, offset: float = 0.0,
                       fit_offset: bool = False, max_offset: float = 2.0) -> ModelComparison:
    """Score a model trajectory against a fitted one.

    Parameters
    ----------
    trajectory: the fit's table (``results/trajectory.csv``: ``time``, ``<q>``, ``<q>_lo90``,
        ``<q>_hi90`` per quantity).
    model: :func:`read_model_trajectory`'s table (``time`` s, quantities in SI).
    quantities: which to compare (default: every quantity both tables have).
    offset: seconds added to the model's time (the fitted clock is time since insertion).
    fit_offset: choose the offset within ``offset +- max_offset`` s that minimises the
        standardized misfit (a grid at the fitted frame interval, then golden-section), e.g.
        when the model starts at release rather than at insertion.

    Raises
    ------
    InputError
        No common quantity, or the model does not overlap the fitted flight in time.
    """
    have = [q for q in QUANTITIES if q in model.columns and q in trajectory.columns
            and f"{q}_lo90" in trajectory.columns]
    quantities = tuple(have if quantities is None else quantities)
    missing = [q for q in quantities if q not in have]
    if missing or not quantities:
        raise InputError(f"cannot compare {missing or 'anything'}: the model has "
                         f"{[q for q in QUANTITIES if q in model.columns]}, the fit "
                         f"{[q for q in QUANTITIES if f'{q}_lo90' in trajectory.columns]}")
    if fit_offset:
        t = trajectory["time"].to_numpy(float)
        step = float(np.median(np.diff(t))) if len(t) > 1 else 1 / 30
        grid = np.arange(offset - max_offset, offset + max_offset + step / 2, step)
        costs = np.array([_misfit(trajectory, model, quantities, o) for o in grid])
        if not np.isfinite(costs).any():
            raise InputError("the model trajectory does not overlap the fitted flight")
        k = int(np.argmin(costs))
        a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
        phi = (np.sqrt(5) - 1) / 2
        for _ in range(30):  # golden section on the bracketing grid cell
            c, d = b - phi * (b - a), a + phi * (b - a)
            if _misfit(trajectory, model, quantities, c) <= \
                    _misfit(trajectory, model, quantities, d):
                b = d
            else:
                a = c
        offset = 0.5 * (a + b)
    al = _aligned(trajectory, model, quantities, offset)
    if len(al) < 2:
        raise InputError(f"the model trajectory (t = {model['time'].iloc[0]:.2f} to "
                         f"{model['time'].iloc[-1]:.2f} s, offset {offset:+.2f} s) does not "
                         "overlap the fitted flight")
    summary = pd.DataFrame([_scores(al, q) for q in quantities])
    return ModelComparison(float(offset), summary, al, quantities)
