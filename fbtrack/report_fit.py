"""The page of a fit without an experiment (``fbtrack report RESULTS_DIR``): any rig, any model.

A fit from another lab's detections and calibration (``fbtrack fit --detections --calibration``)
has no videos, tunnel, fan log or sample, so the experiment report (:mod:`fbtrack.report`) has
nothing to show beside the path. This page shows what the fit knows: the model and its physical
globals with their intervals (g of the ballistic models, the air mapping of the drag models), the
gravity direction used, every noise scale and whether it was estimated or assumed, the MCMC
diagnostics, the notes, the position and velocity components with their 90 % bands and each
camera's residuals. Written to ``RESULTS_DIR/report.html`` (figures embedded).
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_write_text
from fbtrack.io.results import read_trajectory
from fbtrack.plots.fit import plot_position_components, plot_residuals_by_camera
from fbtrack.plots.velocity import plot_velocity_components
from fbtrack.report import _CSS, _img, _table

__all__ = ["make_fit_report", "is_fit_folder"]


def is_fit_folder(path: str | Path) -> bool:
    """A folder of fit results (``fit_summary.json`` and ``trajectory.csv``) without an
    experiment file."""
    p = Path(path)
    return (p.is_dir() and (p / "fit_summary.json").is_file()
            and (p / "trajectory.csv").is_file() and not (p / "experiment.toml").is_file())


def _model_units(model: str) -> tuple[dict[str, str], str | None]:
    """The units of ``model``'s physical globals (name: unit) and of its q_x, q_y, q_z (the
    white-noise family's acceleration density, m^2/s^3; None for another model's q, whose
    meaning is its own); empty for a model this version does not know."""
    from fbtrack.estimate.models import AbstractWhiteNoiseModel, registry

    cls = registry().get(model)
    if cls is None:
        return {}, None
    units = dict(zip(cls.global_names, cls.global_units, strict=True))
    return units, "m^2/s^3" if issubclass(cls, AbstractWhiteNoiseModel) else None


def _globals_table(summary: dict) -> pd.DataFrame:
    units, _ = _model_units(str(summary.get("model", "")))
    rows = []
    for name, row in summary.get("globals", {}).items():
        if "median" not in row and "map" not in row:
            continue
        rows.append({"quantity": name, "unit": units.get(name, ""),
                     "median": row.get("median", row.get("map")),
                     "95 % low": row.get("q025"), "95 % high": row.get("q975"),
                     "Laplace sd": row.get("sd"), "prior mean": row.get("prior_mean"),
                     "prior sd": row.get("prior_sd")})
    return pd.DataFrame(rows)


def _noise_table(summary: dict) -> pd.DataFrame:
    g = summary.get("globals", {})
    _, q_unit = _model_units(str(summary.get("model", "")))
    rows = []
    for name, status in summary.get("noise_status", {}).items():
        key = name.replace("pixel_sigma_", "sigma_px_")
        value = g.get(key, g.get(name, {})).get("value")
        unit = "px" if name.startswith("pixel_sigma_") else \
            (q_unit or "") if name in ("q_x", "q_y", "q_z") else ""
        rows.append({"scale": name, "value": value, "unit": unit, "status": status})
    return pd.DataFrame(rows)


def make_fit_report(results: str | Path) -> Path:
    """Write ``results/report.html`` for a fit folder; returns its path. A folder without
    ``fit_summary.json`` or ``trajectory.csv`` raises InputError naming it."""
    res = Path(results)
    for f in ("fit_summary.json", "trajectory.csv"):
        if not (res / f).is_file():
            raise InputError(f"missing {f}: run 'fbtrack fit ... --out {res}' first", res / f)
    summary = json.loads((res / "fit_summary.json").read_text())
    traj = read_trajectory(res / "trajectory.csv")
    resid = pd.read_csv(res / "residuals.csv") if (res / "residuals.csv").is_file() else \
        pd.DataFrame(columns=["camera", "time", "du", "dv"])
    sigma = {k.removeprefix("sigma_px_"): v.get("value")
             for k, v in summary.get("globals", {}).items() if k.startswith("sigma_px_")}
    figs = res / "figures"
    figures = {
        "Position components with 90 % intervals":
            plot_position_components(traj, figs / "positions.png"),
        "Velocity components with 90 % intervals":
            plot_velocity_components(traj, figs / "velocity_components.png",
                                     xlabel="time (s)"),  # no insertion: no tunnel
        "Reprojection residuals per camera":
            plot_residuals_by_camera(resid, figs / "residuals.png", sigma),
    }
    e = html.escape
    model = str(summary.get("model", "?"))
    diag = summary.get("diagnostics", {})
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>fbtrack fit "
             f"{e(str(summary.get('run', '')))}</title><style>{_CSS}</style></head><body>",
             f"<h1>fbtrack fit: {e(str(summary.get('run', '')))}</h1>",
             f"<p class='meta'>model <b>{e(model)}</b>; {summary.get('n_frames', len(traj))} "
             f"frames; gravity along {e(str(summary.get('gravity')))} (unit vector, the "
             "calibration's frame); positions in the calibration's frame, SI units.</p>",
             "<h2>Physical globals</h2>", _table(_globals_table(summary), digits=4)]
    if "g" in summary.get("globals", {}):  # any model that estimates g
        g = summary["globals"]["g"]
        mid = g.get("median", g.get("map"))
        band = (f"95 % interval {g['q025']:.4f} .. {g['q975']:.4f}" if "q025" in g
                else f"Laplace sd {g.get('sd', float('nan')):.4f}")
        parts.append(f"<p><b>g = {mid:.4f} m/s<sup>2</sup></b> ({band}).</p>")
    vt = traj["v_T"].to_numpy(float) if "v_T" in traj else np.zeros(0)
    if len(vt) and np.all(np.isfinite(vt)) and np.ptp(vt) == 0:
        # A terminal velocity from the globals (still-air drag: sqrt(g / k)), one per flight.
        row = traj.iloc[0]
        parts.append(f"<p><b>v<sub>T</sub> = {vt[0]:.3f} m/s</b> (95 % interval "
                     f"{row['v_T_lo95']:.3f} .. {row['v_T_hi95']:.3f}; from the model's "
                     "globals, the same for every frame).</p>")
    parts += ["<h2>Noise scales</h2>",
              "<p class='meta'>'assumed': the data cannot determine the scale; the value used "
              "is stated (the largest the data allow, so intervals are not too narrow).</p>",
              # Significant digits: the densities span decades (1e-5 .. 1 m^2/s^3).
              _table(_noise_table(summary), formats={"value": ".4g"})]
    if diag.get("mcmc"):
        said = {True: "yes", False: "no"}.get(diag.get("converged"), "?")
        parts += ["<h2>MCMC</h2>", f"<p class='meta'>converged: {said}; "
                  f"acceptance {diag.get('acceptance', float('nan')):.2f}; ESS "
                  f"{diag.get('ess', float('nan')):.0f}; {e(str(diag.get('message', '')))}</p>"]
    notes = summary.get("notes", [])
    if notes:
        parts += ["<h2>Notes</h2>"] + [f"<p class='note'>{e(str(n))}</p>" for n in notes]
    parts += ["<h2>Figures</h2>"] + [_img(p, c) for c, p in figures.items()]
    parts.append("</body></html>")
    out = res / "report.html"
    atomic_write_text(out, "\n".join(parts))
    return out
