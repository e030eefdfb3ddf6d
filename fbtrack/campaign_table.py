"""The campaign table: one row per experiment of a campaign, read from its results.

The sample, phase durations, v_T per phase with its 90 % interval, the drag characteristic
C_d A / m, the air density used and the fit's quality (:func:`campaign_table`; written by
:mod:`fbtrack.batch`, read by the campaign report).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from fbtrack.errors import FbtrackError

if TYPE_CHECKING:
    from fbtrack.campaign_file import CampaignFile, CampaignRun

__all__ = ["campaign_table", "drag_characteristic", "experiment_row"]

_G = 9.80665


def _read_csv(path: Path) -> pd.DataFrame | None:
    return pd.read_csv(path) if path.is_file() else None


def _air_density(exp: Any) -> tuple[float, float, str]:
    """(kg/m^3, its 1-sigma, where it came from): the environment log's mean state with its
    uncertainty (the sensors' accuracy of ``[analyse]`` and the log's variation,
    :mod:`fbtrack.analysis.air`), else standard air (1-sigma 0: assumed, not known)."""
    from fbtrack.physics import RHO_STANDARD, STANDARD_AIR_LABEL

    standard = STANDARD_AIR_LABEL
    if exp.environment_log is not None and exp.environment_log.is_file():
        from fbtrack.analysis.air import SensorAccuracy, air_density_from_log
        from fbtrack.analysis.settings import AnalyseSettings

        try:
            acc = SensorAccuracy.from_settings(
                AnalyseSettings.from_table(exp.section("analyse"), exp.path))
            air = air_density_from_log(exp.environment_log, acc)
            return air.rho, air.rho_sd, "environment log"
        except FbtrackError as exc:  # the table says why the log was not used
            standard += f": the environment log could not be used ({exc})"
    return RHO_STANDARD, 0.0, standard


def drag_characteristic(v_T: float, rho: float, g: float = _G) -> float:
    """C_d A / m (m^2/kg) of a body falling at terminal velocity ``v_T`` (m/s) in air of
    density ``rho`` (kg/m^3): the drag balance m g = rho C_d A v_T^2 / 2."""
    return 2.0 * g / (rho * v_T ** 2) if v_T > 0 and math.isfinite(v_T) else float("nan")


def _cda_interval(c: float, v: float, v_lo: float, v_hi: float, rho: float, rel: float
                  ) -> tuple[float, float]:
    """C_d A / m's 90 % interval: v_T's ends through the formula, widened by the density's
    relative 1-sigma ``rel`` (:func:`fbtrack.analysis.air.combined_interval`)."""
    if rel > 0:
        from fbtrack.analysis.air import combined_interval

        return combined_interval(c, v, v_lo, v_hi, rel, -2.0, -1.0)
    return drag_characteristic(v_hi, rho), drag_characteristic(v_lo, rho)


def _fit_quality(layout: Any) -> dict[str, Any]:
    import json

    out: dict[str, Any] = {}
    if layout.fit_summary.is_file():
        s = json.loads(layout.fit_summary.read_text(encoding="utf-8"))
        out["model"] = s.get("model")
        out["n_frames"] = s.get("n_frames")
        out["n_noise_assumed"] = len(s.get("noise_assumed", []))
        out["mcmc"] = bool((s.get("diagnostics") or {}).get("mcmc", False)) or \
            "acceptance" in (s.get("diagnostics") or {})
        for k, v in (s.get("globals") or {}).items():
            if k.startswith("sigma_px_") and isinstance(v, dict):
                out[k] = v.get("value")
    res = _read_csv(layout.residuals)
    if res is not None and len(res):
        inl = res[~res["outlier"].astype(bool)] if "outlier" in res else res
        out["outlier_fraction"] = float(res["outlier"].astype(bool).mean()) if "outlier" in res \
            else float("nan")
        for cam, g in inl.groupby("camera"):
            out[f"rms_px_{cam}"] = float(np.sqrt(np.mean(g["du"] ** 2 + g["dv"] ** 2)))
    return out


def experiment_row(run: CampaignRun) -> dict[str, Any]:
    """One experiment's row of the campaign table (NaN where a result is missing)."""
    from fbtrack.analysis.phases import PHASES, phase_durations
    from fbtrack.stages import ExperimentState

    row: dict[str, Any] = {"experiment": run.name, "day": run.day, "reference": run.reference,
                           "path": str(run.path)}
    if run.error is not None:
        return row
    state = ExperimentState(run.path)
    exp, lay = state.exp, state.layout
    if exp.sample is not None:
        s = exp.sample
        row |= {"sample": s.id, "L_m": s.L, "W_m": s.W, "D_m": s.D, "wet_mass_kg": s.wet_mass,
                "dry_mass_kg": s.dry_mass, "moisture_content": s.moisture_content}
    runs = _read_csv(lay.table("phase_runs"))
    if runs is not None:
        d = phase_durations(runs)
        nan = float("nan")
        for p in PHASES:    # the bounds: NaN where phase_runs.csv has none (older fbtrack)
            row |= {f"{p}_s": d.get(p), f"{p}_s_lo": d.get(f"{p}_lo", nan),
                    f"{p}_s_hi": d.get(f"{p}_hi", nan)}
        row |= {"total_s": d.get("total"), "n_reflaming": d.get("n_reflaming")}
        for p in ("glowing", "burnout"):
            row |= {f"{p}_start_s": d.get(f"{p}_start"),
                    f"{p}_start_s_lo": d.get(f"{p}_start_lo", nan),
                    f"{p}_start_s_hi": d.get(f"{p}_start_hi", nan)}
    rho, rho_sd, source = _air_density(exp)
    rel = rho_sd / rho
    row |= {"air_density": rho, "air_density_sd": rho_sd, "air_density_source": source}
    vt = _read_csv(lay.table("vt_by_phase"))
    if vt is not None:
        for _, r in vt.iterrows():
            p = r["phase"]
            row |= {f"v_T_{p}": r["v_T_median"], f"v_T_{p}_lo90": r["v_T_lo90"],
                    f"v_T_{p}_hi90": r["v_T_hi90"], f"dv_T_dt_{p}": r["slope"]}
            # C_d A / m falls as v_T rises (the interval's ends swap) and carries the
            # density's uncertainty, combined with v_T's in logs.
            c = drag_characteristic(r["v_T_median"], rho)
            lo, hi = _cda_interval(c, r["v_T_median"], r["v_T_lo90"], r["v_T_hi90"], rho, rel)
            row |= {f"CdA_m_{p}": c, f"CdA_m_{p}_lo90": lo, f"CdA_m_{p}_hi90": hi}
    traj = _read_csv(lay.trajectory)
    if traj is not None and np.isfinite(traj["v_T"]).any():
        row |= {"v_T": float(np.nanmedian(traj["v_T"])),
                "v_T_lo90": float(np.nanmedian(traj["v_T_lo90"])),
                "v_T_hi90": float(np.nanmedian(traj["v_T_hi90"]))}
        row["CdA_m"] = drag_characteristic(row["v_T"], rho)
    return row | _fit_quality(lay)


def campaign_table(campaign: CampaignFile, failures: dict[str, str] | None = None) -> pd.DataFrame:
    """One row per experiment (the campaign's order): ``experiment, day, reference``, the
    sample (SI), phase durations and first starts (s) with their bounds (``_lo``, ``_hi``:
    :func:`fbtrack.analysis.phases.phase_run_bounds`), v_T per phase (m/s: median, 90 %
    interval, slope), ``CdA_m_<phase>`` (C_d A / m, m^2/kg, with its 90 % interval, the air
    density's uncertainty included), the air density used (kg/m^3) with its 1-sigma
    ``air_density_sd`` and the fit's quality (model, frames, pixel noise and residual RMS per
    camera, outlier fraction, noise scales assumed); ``status`` (``ok`` / ``failed``) and ``error``
    (``failures``: experiment name -> what failed)."""
    failures = dict(failures or {})
    rows = []
    for run in campaign.runs:
        try:
            row = experiment_row(run)
        except (FbtrackError, OSError, ValueError, KeyError) as exc:
            row = {"experiment": run.name, "day": run.day, "reference": run.reference,
                   "path": str(run.path)}
            failures.setdefault(run.name, f"collecting its results: {exc}")
        err = failures.get(run.name) or run.error
        row["status"] = "failed" if err else "ok"
        row["error"] = err or ""
        rows.append(row)
    table = pd.DataFrame(rows)
    first = ["experiment", "day", "reference", "status", "error"]
    return table[first + [c for c in table.columns if c not in first]]
