"""Writing a fit to disk (``results/``), every file atomically.

- ``trajectory.csv`` and ``posterior.nc`` (:func:`fbtrack.io.results.write_trajectory`);
- ``chain.npz``: the emcee chain (steps, walkers, ndim) in prior-whitened units, its log
  probabilities, the parameter names, the prior means and sds to convert (physical = mean + sd
  * whitened), burn-in and thinning;
- ``calibration_refined.json``: the refined cameras with posterior pose covariances;
- ``residuals.csv``: reprojection residuals per detection (px) with outlier flags;
- ``fit_summary.json``: global posterior, MCMC diagnostics, noise scales (and which were
  estimated, which assumed: ``noise_status``, ``noise_assumed``), the gravity direction, notes,
  timings.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from fbtrack.estimate.fitting import FitResult
from fbtrack.io.atomic import atomic_write_bytes, atomic_write_text
from fbtrack.io.calibration import write_calibration
from fbtrack.io.results import write_trajectory

__all__ = ["write_fit", "quantiles_of"]


def quantiles_of(table) -> dict[str, dict[str, np.ndarray]]:
    """``{name: {median, lo90, hi90, lo95, hi95}}`` from a per-frame table."""
    names = ("x", "y", "z", "vx", "vy", "vz", "speed", "v_T", "air_speed")
    out = {}
    for n in names:
        out[n] = {"median": table[n].to_numpy(), "lo90": table[n + "_lo90"].to_numpy(),
                  "hi90": table[n + "_hi90"].to_numpy(), "lo95": table[n + "_lo95"].to_numpy(),
                  "hi95": table[n + "_hi95"].to_numpy()}
    return out


def _clean(obj):
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.integer | np.floating):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_fit(result: FitResult, out_dir: str | Path, run: int = 0,
              attrs: dict | None = None) -> Path:
    """Write run ``run`` of ``result`` (and the shared globals) into ``out_dir``; returns the
    path of ``trajectory.csv``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rf = result.runs[run]
    gsum = {row["name"]: {k: v for k, v in row.items() if k != "name"}
            for row in result.globals.to_dict("records")}
    for cam, s in rf.sigma.items():
        gsum[f"sigma_px_{cam}"] = {"value": s}
    for k, v in result.q.items():
        gsum[k] = {"value": v}
    meta = {"model": result.model, "run": rf.name, "estimator": "fbtrack.estimate"}
    meta.update(attrs or {})
    csv, _ = write_trajectory(out_dir, rf.time, quantiles_of(rf.trajectory), _clean(gsum), meta)
    if result.mcmc is not None:
        buf = io.BytesIO()
        names = list(result.global_samples)
        gl = result.globals.set_index("name")
        np.savez(buf, chain=result.mcmc.chain, log_prob=result.mcmc.log_prob,
                 names=np.array(names), prior_mean=gl.loc[names, "prior_mean"].to_numpy(),
                 prior_sd=gl.loc[names, "prior_sd"].to_numpy(), burn=result.mcmc.burn,
                 thin=result.mcmc.thin, tau=result.mcmc.tau)
        atomic_write_bytes(out_dir / "chain.npz", buf.getvalue())
    write_calibration(rf.calibration, out_dir / "calibration_refined.json")
    atomic_write_text(out_dir / "residuals.csv", rf.residuals.to_csv(index=False))
    status = dict(result.map_info.get("noise", {}).get("status", {}))
    summary = {"model": result.model, "run": rf.name, "globals": gsum,
               "gravity": result.map_info.get("gravity"),
               "noise_status": status,
               "noise_assumed": sorted(k for k, v in status.items() if v == "assumed"),
               "diagnostics": result.diagnostics, "map": result.map_info,
               "timings_s": result.timings, "notes": result.notes + rf.notes,
               "n_frames": int(len(rf.time))}
    atomic_write_text(out_dir / "fit_summary.json", json.dumps(_clean(summary), indent=1))
    return csv
