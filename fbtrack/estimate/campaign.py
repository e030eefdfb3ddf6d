"""Campaigns: several runs fitted together, the tunnel's air mapping shared.

Each run keeps its own path, v_T(t) and camera refinements; the air-mapping coefficients (fan
law, core factor) are one set for all runs. A *reference run* is a non-burning object of known
terminal velocity (e.g. a sphere, v_T from its mass, diameter and C_d(Re)): its v_T is held
constant at the known value within the stated uncertainty, which pins the air mapping that a
hovering brand alone cannot separate from its own v_T level.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pandas as pd

from fbtrack.errors import InputError
from fbtrack.estimate.data import prepare_run
from fbtrack.estimate.fitting import FitResult, fit_runs
from fbtrack.estimate.settings import FitSettings
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.io.calibration import Calibration

__all__ = ["RunData", "CampaignResult", "fit_campaign"]


@dataclass
class RunData:
    """One run of a campaign: its detections table, calibration, fan log, and for a reference
    run ``known_v_T`` = (value m/s, 1-sigma m/s)."""

    detections: pd.DataFrame
    calibration: Calibration
    fan_log: Any
    name: str = "run"
    known_v_T: tuple[float, float] | None = None


CampaignResult = FitResult  # one FitResult with one RunFit per run and the shared globals


def fit_campaign(runs: list[RunData], tunnel: Tunnel, model: str = "drag", mcmc: bool = True,
                 settings: FitSettings | None = None, progress: bool = True) -> CampaignResult:
    """Fit the runs jointly with shared tunnel (air-mapping) parameters.

    Returns a :class:`~fbtrack.estimate.fitting.FitResult` whose ``runs`` holds each run's
    trajectory and refined cameras and whose ``globals`` are the shared coefficients.
    """
    if not runs:
        raise InputError("a campaign needs at least one run")
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        raise InputError(f"campaign run names must be unique, got {names}")
    prepared = [prepare_run(r.detections, r.calibration, tunnel, r.fan_log, model, r.name,
                            r.known_v_T) for r in runs]
    return fit_runs(prepared, tunnel, model, mcmc, settings, progress)
