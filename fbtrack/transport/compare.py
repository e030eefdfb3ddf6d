"""A fitted 3-DOF transport model against the measured flight it was fitted to: its simulated
trajectory as a model table, its parameters as a table, and a verdict.

The scoring itself is :func:`fbtrack.analysis.model_comparison.compare_with_model` (per quantity
``z_rms``, the RMS of (model - posterior median) / sd, and ``inside90``, the fraction of frames
where the model lies inside the posterior's 90 % interval). :func:`verdict` turns that summary
into one word:

    **agrees** when every compared quantity has ``z_rms <= 2`` and ``inside90 >= 0.5``;
    **disagrees** otherwise, naming the quantities that fail.

Why these bounds: a model that is the data's own gives ``z_rms`` near 1 and ``inside90`` near
0.9 (the measurement's errors alone; slightly better on fitted quantities). The measurement's
errors are correlated in time (a smoother's posterior), so over one flight both statistics
scatter much more than independent frames would make them; a factor 2 on the RMS and half the
frames inside the band leave room for that scatter while still flagging a model that misses by
more than twice the measurement's own uncertainty: a discrepancy the data resolve.

Shapes: per-frame tables have one row per save time (T,); SI units, tunnel frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from fbtrack.errors import InputError
from fbtrack.transport.dynamics3dof import PointMass3DOF
from fbtrack.transport.fit import FlightData, TransportFit, fit_3dof, parameters_table
from fbtrack.transport.integrate import enable_x64, simulate

# parameters_table is fit.py's (one table for the 3-DOF and 6-DOF fits), re-exported here.
__all__ = ["Z_RMS_MAX", "INSIDE90_MIN", "CHI2_RESTART", "fit_with_restarts",
           "fit_to_trajectory", "model_table", "parameters_table", "verdict"]

#: The verdict's bounds (module docstring).
Z_RMS_MAX = 2.0
INSIDE90_MIN = 0.5
#: A fit whose chi^2 per datum exceeds this is tried again from other starts (a local minimum:
#: e.g. flame-out pushed late, the flaming exponential standing in for the whole burn).
CHI2_RESTART = 1.5
#: Restart phases as fractions of the flight's duration (flame-out, burnout), with the built-in
#: bark law's char and ash fractions (0.24, 0.05).
RESTARTS = ((0.2, 0.7), (0.1, 0.5), (0.3, 0.9))


def fit_with_restarts(data: FlightData, model: PointMass3DOF, air: Any,
                      guess: dict[str, float] | None = None, dt: float = 0.005,
                      chi2_restart: float = CHI2_RESTART) -> TransportFit:
    """:func:`fit_3dof` from ``guess``; if its chi^2 per datum exceeds ``chi2_restart``, again
    from each of :data:`RESTARTS` (C_d kept from ``guess``) until one does not, keeping the
    lowest chi^2. A model that cannot fit the data (chi^2 per datum >> 1 from every start)
    costs four fits."""
    best = fit_3dof(data, model, air, guess=guess, dt=dt)
    span = float(data.times[-1] - data.times[0])
    for f_flame, f_burn in RESTARTS:
        if float(best.chi2) / best.n_data <= chi2_restart:
            break
        start = dict(guess or {}) | {"t_flame_out": f_flame * span,
                                     "t_burnout": f_burn * span, "char_fraction": 0.24,
                                     "ash_fraction": 0.05}
        again = fit_3dof(data, model, air, guess=start, dt=dt)
        if float(again.chi2) < float(best.chi2):
            best = again
    return best


def fit_to_trajectory(trajectory: pd.DataFrame, model: PointMass3DOF, air: Any, *,
                      stride: int = 1, guess: dict[str, float] | None = None,
                      dt: float = 0.005) -> TransportFit:
    """Fit ``model``'s drag and burning parameters (:func:`fit_with_restarts`) to
    an estimator trajectory table (``time`` s since insertion; ``x, y, z`` m with their
    ``_lo90``/``_hi90``), every ``stride``-th row from insertion on (t >= 0: before it the brand
    is not in the air the model flies in). ``air``: the air field (e.g.
    :class:`fbtrack.transport.air.TunnelAir`). The start guess is ``model``'s own values,
    with C_d replaced by the one that matches the table's median v_T over its first second
    where the table has ``v_T`` (a guess far off in C_d can stall Levenberg-Marquardt)."""
    enable_x64()
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    rows = trajectory[trajectory["time"] >= 0.0].reset_index(drop=True)
    if len(rows) < 3 * stride:
        raise InputError(f"the trajectory has {len(rows)} frames at or after insertion: too "
                         "few to fit a transport model")
    data = FlightData.from_trajectory(rows, stride=stride)
    start = dict(guess or {})
    if "cd" not in start and "v_T" in rows:
        early = rows.loc[rows["time"] <= rows["time"].iloc[0] + 1.0, "v_T"].to_numpy(float)
        v0 = float(np.nanmedian(early)) if np.isfinite(early).any() else np.nan
        if np.isfinite(v0) and v0 > 0:
            g = float(np.linalg.norm(np.asarray(model.gravity)))
            start["cd"] = 2.0 * g * float(model.burn.m0) / (float(model.rho)
                                                             * float(model.area0) * v0**2)
    return fit_with_restarts(data, model, air, guess=start or None, dt=dt)


def model_table(fit: TransportFit, times: Any, air: Any, dt: float = 0.005) -> pd.DataFrame:
    """The fitted model's flight at ``times`` (T,) s (>= the fit's start): ``time, x, y, z, vx,
    vy, vz, speed, v_T`` (m, m/s; ``v_T`` the still-air terminal velocity of the fitted law),
    as :func:`fbtrack.analysis.model_comparison.read_model_trajectory` returns a file."""
    enable_x64()
    t = np.asarray(times, float)
    res = simulate(fit.model, fit.y0, t, air, solver="rk4", dt=dt)
    p, v = np.asarray(res.position), np.asarray(res.velocity)
    vt = np.asarray(fit.model.terminal_velocity(t))
    return pd.DataFrame({"time": t, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "vx": v[:, 0],
                         "vy": v[:, 1], "vz": v[:, 2], "speed": np.linalg.norm(v, axis=1),
                         "v_T": vt})


def verdict(summary: pd.DataFrame, z_rms_max: float = Z_RMS_MAX,
            inside90_min: float = INSIDE90_MIN) -> tuple[str, str]:
    """``("agrees" | "disagrees", evidence)`` from a comparison summary (rows ``quantity, n,
    z_rms, inside90``; the rule in the module docstring). The evidence lists every quantity's
    ``z_rms`` and ``inside90`` and names the failing ones."""
    scored = summary[summary["n"] > 0]
    if scored.empty:
        raise InputError("nothing to judge: no compared quantity has frames")
    bad = scored[(scored["z_rms"] > z_rms_max) | (scored["inside90"] < inside90_min)
                 | ~np.isfinite(scored["z_rms"])]
    parts = [f"{r.quantity} z_rms {r.z_rms:.2f} inside90 {100 * r.inside90:.0f} %"
             for r in scored.itertuples()]
    rule = f"rule: every quantity z_rms <= {z_rms_max:g} and inside90 >= {100 * inside90_min:.0f} %"
    word = "disagrees" if len(bad) else "agrees"
    why = f"; fails on {', '.join(bad['quantity'])}" if len(bad) else ""
    return word, f"{'; '.join(parts)} ({rule}{why})"
