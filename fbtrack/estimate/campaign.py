"""Campaigns: several runs fitted together, the tunnel's air mapping shared.

Each run keeps its own path, v_T(t) and camera refinements; the air-mapping coefficients (fan
law, core factor) are one set for all runs. A *reference run* is a non-burning object of known
terminal velocity (e.g. a sphere, v_T from its mass, diameter and C_d(Re)): its v_T is held
constant at the known value within the stated uncertainty, which pins the air mapping that a
hovering brand alone cannot separate from its own v_T level.

Two ways to share the air mapping (``air_level``):

* ``"joint"``: one fit of every run; the brands' own dynamics inform the coefficients too.
* ``"cut"`` (modular): the coefficients are learnt from the tunnel model's prior and the
  reference runs only; each brand is fitted conditional on them and the coefficients'
  uncertainty is propagated to its v_T and air speed. Why: a brand's dynamics carry almost no
  information on the air level (its log likelihood changes by ~2 nats over +-30 % of the fan
  gain, measured on the estimator's own simulator), and what little there is leans: the joint
  MAP puts the level +20-30 % high with a wide prior, +0.4-0.8 prior sd with an informative one,
  because the vertical damping 2 g / v_T that carries it is confounded with the spectrum of the
  unmodelled forcing. The cut posterior does not lean; its v_T intervals are as wide as the
  air-mapping knowledge really is.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from fbtrack._jax import enable_x64
from fbtrack.errors import InputError
from fbtrack.estimate.data import prepare_run
from fbtrack.estimate.fitting import FitResult, RunFit, fit_runs
from fbtrack.estimate.model import AIR_NAMES
from fbtrack.estimate.models import get_model, model_names
from fbtrack.estimate.settings import FitSettings
from fbtrack.geometry.tunnel import AirMapping, Tunnel
from fbtrack.io.calibration import Calibration

__all__ = ["RunData", "CampaignResult", "fit_campaign", "propagate_air_uncertainty",
           "AIR_LEVELS"]

AIR_LEVELS = ("joint", "cut")

#: Relative prior sd that holds a coefficient fixed in the conditional (cut) brand fits.
_FIXED_SD = 1e-9


@dataclass
class RunData:
    """One run of a campaign: its detections table, calibration, fan log, for a reference
    run ``known_v_T`` = (value m/s, 1-sigma m/s), and ``source`` (the table's file)."""

    detections: pd.DataFrame
    calibration: Calibration
    fan_log: Any
    name: str = "run"
    known_v_T: tuple[float, float] | None = None
    source: str | None = None  # the detections' file, named in messages


CampaignResult = FitResult  # one FitResult with one RunFit per run and the shared globals


def fit_campaign(runs: list[RunData], tunnel: Tunnel, model=None, mcmc: bool = True,
                 settings: FitSettings | None = None, progress: bool = True,
                 air_level: str | None = None, n_air_samples: int = 400) -> CampaignResult:
    """Fit the runs with shared tunnel (air-mapping) parameters.

    Parameters
    ----------
    runs: the campaign's runs; those with ``known_v_T`` are reference runs.
    tunnel: the tunnel model, whose ``air`` holds the prior of the coefficients.
    model: process model, a registered name or class (None: ``settings.model``; the cut needs
        one whose globals start with the tunnel's air mapping, ``air_mapping``).
    mcmc: emcee over the coefficients (joint: of the whole campaign; cut: of the reference runs,
        which always use it when there are any, so the coefficients' correlations are kept).
    air_level: ``"joint"`` or ``"cut"`` (see the module docstring); default
        ``settings.air_level``.
    n_air_samples: cut only, draws of the coefficients propagated to each brand.

    Returns
    -------
    A :class:`~fbtrack.estimate.fitting.FitResult` whose ``runs`` holds each run's trajectory
    and refined cameras (in the order given) and whose ``globals`` are the shared coefficients.
    """
    enable_x64()
    if not runs:
        raise InputError("a campaign needs at least one run")
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        raise InputError(f"campaign run names must be unique, got {names}")
    st = settings or FitSettings()
    cls = get_model(st.model if model is None else model)
    if air_level is None:
        air_level = settings.air_level if settings is not None else "cut"
        if not cls.air_mapping:
            air_level = "joint"  # no air mapping to cut
    if air_level not in AIR_LEVELS:
        raise InputError(f"air_level must be one of {AIR_LEVELS}, got {air_level!r}")
    prepared = [prepare_run(r.detections, r.calibration, tunnel, r.fan_log, cls, r.name,
                            r.known_v_T, source=r.source, time_unit=st.time_unit,
                            duplicates=st.duplicates) for r in runs]
    if air_level == "joint":
        return fit_runs(prepared, tunnel, cls, mcmc, settings, progress)
    if not cls.air_mapping:
        with_air = [n for n in model_names() if get_model(n).air_mapping]
        raise InputError(f"air_level='cut' needs a model with the tunnel's air mapping "
                         f"({', '.join(with_air)}; got {cls.name!r})")
    # The conditional brand fits and the reference fit are ordinary joint fits.
    inner = replace(settings, air_level="joint") if settings is not None else None
    return _fit_cut(prepared, tunnel, inner, progress, n_air_samples,
                    settings.seed if settings else 0, cls)


def _fit_cut(prepared: list, tunnel: Tunnel, settings: FitSettings | None, progress: bool,
             n_samples: int, seed: int, cls) -> CampaignResult:
    """Coefficients from the prior and the reference runs; brands conditional on them."""
    rng = np.random.default_rng(seed + 7919)
    refs = [p for p in prepared if p.known_v_T is not None]
    brands = [p for p in prepared if p.known_v_T is None]
    air = tunnel.air
    notes: list[str] = []
    if refs:
        ref_fit = fit_runs(refs, tunnel, cls, True, settings, progress)
        theta = np.column_stack([ref_fit.global_samples[n] for n in AIR_NAMES])
        theta = theta[rng.choice(len(theta), min(n_samples, len(theta)), replace=False)]
        globals_df = ref_fit.globals
        notes += [f"reference fit: {m}" for m in ref_fit.notes]
    else:
        ref_fit = None
        mean = np.array([getattr(air, n) for n in AIR_NAMES])
        sd = np.array([getattr(air, f"{n}_sd") for n in AIR_NAMES])
        theta = mean + sd * rng.standard_normal((n_samples, len(AIR_NAMES)))
        globals_df = pd.DataFrame({"name": list(AIR_NAMES), "map": mean, "sd": sd,
                                   "prior_mean": mean, "prior_sd": sd,
                                   "median": mean, "q05": mean - 1.6449 * sd,
                                   "q95": mean + 1.6449 * sd, "q025": mean - 1.96 * sd,
                                   "q975": mean + 1.96 * sd, "mcmc_sd": sd})
        notes.append("no reference run: the air mapping is the tunnel model's prior")
    if brands and settings is not None and settings.mcmc_noise:
        # The brands are fitted with the coefficients held, so there is no emcee stage for
        # them to sample their noise scales in; say so rather than ignore the setting.
        notes.append("mcmc_noise: the brands' noise scales are not sampled under the cut (the "
                     "air mapping is held); their EM estimates are used. Use air_level = "
                     "'joint' to sample them")
    centre = np.median(theta, axis=0)
    fixed = replace(air, **{n: float(v) for n, v in zip(AIR_NAMES, centre, strict=True)},
                    **{f"{n}_sd": _FIXED_SD * max(abs(float(v)), 1.0)
                       for n, v in zip(AIR_NAMES, centre, strict=True)})
    by_name: dict[str, RunFit] = {}
    brand_fit = None
    if brands:
        brand_fit = fit_runs(brands, replace(tunnel, air=fixed), cls, False, settings,
                             progress)
        # The model's own globals beyond the air mapping (none for drag) are the brands'.
        own = brand_fit.globals[~brand_fit.globals["name"].isin(AIR_NAMES)]
        if len(own):
            globals_df = pd.concat([globals_df[globals_df["name"].isin(AIR_NAMES)], own],
                                   ignore_index=True)
        for prep, rf in zip(brands, brand_fit.runs, strict=True):
            traj = propagate_air_uncertainty(rf.trajectory, prep.times, prep.fan, tunnel,
                                             fixed, theta, rng)
            by_name[prep.name] = replace(rf, trajectory=traj, notes=rf.notes + [
                "v_T and air speed intervals include the air mapping's uncertainty "
                "(cut: the brand does not inform the coefficients)"])
    if ref_fit is not None:
        by_name |= {rf.name: rf for rf in ref_fit.runs}
    timings = {f"reference_{k}": v for k, v in (ref_fit.timings if ref_fit else {}).items()}
    timings |= {f"brands_{k}": v for k, v in (brand_fit.timings if brand_fit else {}).items()}
    return FitResult(runs=[by_name[p.name] for p in prepared], model=cls.name,
                     globals=globals_df,
                     global_samples={n: theta[:, k] for k, n in enumerate(AIR_NAMES)},
                     mcmc=ref_fit.mcmc if ref_fit is not None else None,
                     q=(brand_fit if brand_fit is not None else ref_fit).q,
                     map_info={"air_level": "cut",
                               "reference": ref_fit.map_info if ref_fit else None,
                               "brands": brand_fit.map_info if brand_fit else None},
                     timings=timings, notes=notes + (brand_fit.notes if brand_fit else []))


def propagate_air_uncertainty(trajectory: pd.DataFrame, times: np.ndarray, fan: np.ndarray,
                              tunnel: Tunnel, fixed: AirMapping, theta: np.ndarray,
                              rng: np.random.Generator) -> pd.DataFrame:
    """A brand's trajectory table with the air mapping's uncertainty in v_T and air speed.

    The brand was fitted with the coefficients held at ``fixed``. For each draw of the
    coefficients ``theta`` (S, 4) (fan_gain, fan_offset, core_factor, core_slope) the air speed
    at the brand changes by ``du(t) = u(z(t), f(t); theta) - u(z(t), f(t); fixed)``, and its
    v_T by ``du / sqrt(1 + a_z / g)`` (the quasi-steady drag law at the same path and
    acceleration: the path comes from the cameras, not from the air). Each frame's conditional
    spread (the fit's 90 % interval, as a Gaussian) is added, and the medians and 90 / 95 %
    bounds of ``v_T`` and ``air_speed`` are recomputed from the S draws.

    ``times`` (T,) s and ``fan`` (T,) % are the run's frame times and effective fan settings.
    """
    out = trajectory.copy()
    t = out["time"].to_numpy(float)
    z = out["z"].to_numpy(float)
    f = np.interp(t, times, fan)
    vz = out["vz"].to_numpy(float)
    az = np.gradient(vz, t) if len(t) > 2 else np.zeros_like(vz)
    scale = 1.0 / np.sqrt(np.clip(1.0 + az / 9.81, 0.25, None))
    u0 = tunnel.air_speed(z, f, fixed)
    du = np.stack([tunnel.air_speed(z, f, replace(fixed, **dict(zip(AIR_NAMES, th,
                                                                    strict=True)))) - u0
                   for th in theta])                                   # (S, T)
    z90 = 1.6448536269514722
    for name, shift in (("v_T", scale[None, :] * du), ("air_speed", du)):
        med = out[name].to_numpy(float)
        sd = (out[f"{name}_hi90"].to_numpy(float) - out[f"{name}_lo90"].to_numpy(float)) / \
            (2 * z90)
        draws = med[None, :] + shift + sd[None, :] * rng.standard_normal(shift.shape)
        q = np.quantile(draws, [0.5, 0.05, 0.95, 0.025, 0.975], axis=0)
        ok = np.isfinite(med)
        for k, suffix in enumerate(("", "_lo90", "_hi90", "_lo95", "_hi95")):
            col = out[f"{name}{suffix}"].to_numpy(float).copy()
            col[ok] = q[k][ok]
            out[f"{name}{suffix}"] = col
    return out
