"""The cross-sample science of a campaign: the paper's Figs. 8-10 and Table 1 across samples,
v_T against the sample's mass, size and shape, the drag characteristic, v_T in standard air and
the trend of v_T(t) per phase, compared across samples.

Input: each experiment's results as the pipeline leaves them (:class:`ExperimentResults`, read
by :func:`read_experiment_results` through :class:`fbtrack.results_layout.ResultsLayout`):

- ``trajectory.csv`` (the fit): per-frame ``vx, vy, vz, speed`` and ``v_T`` with 90 % bounds;
- ``tables/phase_runs.csv`` and ``tables/vt_by_phase.csv`` (the report): the combustion phases
  and v_T per phase with the least-squares slope of v_T(t) and its standard error;
- ``tables/velocity_time.csv`` (the report): the Fig. 9 distribution of the estimate (frames
  seen by both side views), used as is where present;
- the experiment file: the sample (:class:`fbtrack.models.Sample`) and the environment log.

Every number comes with its interval, in the column beside it (``<name>_lo90``,
``<name>_hi90``: a 90 % interval) and units in the column names. Where the interval is of a
distribution (box-plot numbers of a flight's velocities, a phase's spread) the table says so.

Conventions:

- v_T of a phase is the median of the per-frame posterior medians over the phase's frames, its
  interval the median of the per-frame 90 % bounds (as the report and the campaign table);
  "flight" is the same over every frame of the trajectory.
- Quantiles go through monotone maps unchanged, so the interval of ``f(v_T)`` is ``f`` of
  v_T's interval (ends swapped where ``f`` decreases): exact, no linearisation.
- The drag characteristic: at terminal velocity ``m g = rho C_d A v_T^2 / 2``, so
  ``g / v_T^2 = rho C_d A / (2 m)`` (1/m, what the fit's drag model holds; no air density
  needed) and ``C_d A / m = 2 g / (rho v_T^2)`` (m^2/kg) in the run's air.
- Standard air: :data:`RHO_STANDARD` = 1.204 kg/m^3 (dry air, 20 C, 101.325 kPa). v_T in it
  is ``v_T sqrt(rho / RHO_STANDARD)`` (the drag balance at fixed C_d A / m). ``rho`` is the
  environment log's mean state (:func:`fbtrack.estimate.reference.air_state_from_log`,
  :func:`fbtrack.physics.air_density`); a run without an environment log gets no correction
  (NaN, and ``density_correction`` says "not applied: no environment log"), and its
  ``C_d A / m`` is computed in standard air, said in ``rho_air_source``.
- The air density's own uncertainty (:mod:`fbtrack.analysis.air`: the log's sensors and its
  variation, ``rho_air_sd``) widens the intervals of v_T in standard air and of C_d A / m,
  combined with v_T's in logs (:func:`fbtrack.analysis.air.combined_interval`); g / v_T^2
  needs no density and keeps v_T's exactly. A run in assumed standard air gets no density
  uncertainty (its air is not known at all: the note says so).
- Phase durations and starts carry each run's bounds (:func:`fbtrack.analysis.phases.
  phase_run_bounds`, ``<name>_lo`` / ``<name>_hi``; NaN where the run's ``phase_runs.csv``
  has none, from an older fbtrack). Across samples the median's 90 % interval takes them in:
  its ends are the order statistics of the lower bounds (low end) and of the upper bounds
  (high end), which contain the interval the true values would give, so the coverage stays
  at least ``median_coverage``; the nominal one is beside it.
- Intervals of a statistic across samples: the median's distribution-free interval (order
  statistics, exact binomial coverage ``>= 90 %``, stated in ``median_coverage``; none below 5
  samples), the mean's Student-t interval, a proportion's Clopper-Pearson interval, a slope's
  Student-t interval.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from scipy import stats as _stats

from fbtrack.analysis.air import AirDensity, SensorAccuracy, combined_interval
from fbtrack.analysis.phases import PHASES, phase_durations
from fbtrack.analysis.velocity import (
    ALBINI_SLOPE,
    VELOCITY_COLUMNS,
    box_stats,
    velocity_time_distribution,
)
from fbtrack.errors import FbtrackError, InputError
from fbtrack.io.atomic import atomic_write_text, ensure_folder
from fbtrack.models import Sample
from fbtrack.physics import RHO_STANDARD
from fbtrack.results_layout import ResultsLayout

if TYPE_CHECKING:
    from fbtrack.campaign_file import CampaignFile, CampaignRun

__all__ = [
    "CrossSample", "ExperimentResults", "G", "LEVEL", "RHO_STANDARD", "bounded_median_interval",
    "cross_sample", "environment_air",
    "drag_table", "median_interval", "phase_statistics", "phase_table", "power_law_fit",
    "read_campaign_results", "read_experiment_results", "sample_table_measured",
    "size_dependence", "trend_comparison", "trend_table", "velocity_box_table",
    "velocity_time_table", "write_tables",
]

#: Standard gravity (m/s^2).
G = 9.80665
#: The level of every interval.
LEVEL = 0.90
#: What v_T is summarised over: the whole flight, then each combustion phase.
PERIODS = ("flight", *PHASES)
#: Sample properties v_T is set against: column -> (label with units, the exponent of v_T that
#: the drag balance predicts, or NaN).
PREDICTORS = {
    "wet mass (kg)": ("wet mass M_w (kg)", float("nan")),
    "size (m)": ("longest dimension (m)", float("nan")),
    "AR1 (L/W)": ("aspect ratio L/W", float("nan")),
    "surface density (kg/m2)": ("M_w / (L W) (kg/m²)", 0.5),
}
_NO_LOG = "not applied: no environment log"


@dataclass
class ExperimentResults:
    """One experiment's results as the cross-sample analysis reads them.

    ``trajectory``: ``trajectory.csv`` (None if absent); ``phase_runs``, ``vt_by_phase``,
    ``velocity_time``: the report's tables (None if absent); ``air_density``: kg/m^3 from the
    environment log (None without one); ``air_source``: where it came from, or why there is
    none; ``report``: the experiment's ``report.html`` (None if absent); ``notes``: what was
    missing; ``air``: the density with its uncertainty (:mod:`fbtrack.analysis.air`)."""

    name: str
    day: str = ""
    reference: bool = False
    sample: Sample | None = None
    trajectory: pd.DataFrame | None = None
    phase_runs: pd.DataFrame | None = None
    vt_by_phase: pd.DataFrame | None = None
    velocity_time: pd.DataFrame | None = None
    air_density: float | None = None
    air_source: str = "no environment log"
    report: Path | None = None
    notes: list[str] = field(default_factory=list)
    #: The density with its uncertainty (None without a usable environment log).
    air: AirDensity | None = None

    @property
    def sample_id(self) -> str:
        return self.sample.id if self.sample is not None else ""

    @property
    def frame_interval(self) -> float:
        """s: the trajectory's median step (1/30 s without a trajectory)."""
        t = self.trajectory["time"].to_numpy(float) if self.trajectory is not None else []
        return float(np.median(np.diff(t))) if len(t) > 1 else 1.0 / 30.0

    @property
    def flight_time(self) -> float:
        """s: the phases' total where the phases are known, else the trajectory's span."""
        if self.phase_runs is not None and len(self.phase_runs):
            return float(self.phase_runs["duration"].sum())
        if self.trajectory is not None and len(self.trajectory):
            t = self.trajectory["time"].to_numpy(float)
            return float(t[-1] - t[0] + self.frame_interval)
        return float("nan")


def _read_csv(path: Path, notes: list[str], what: str) -> pd.DataFrame | None:
    if not path.is_file():
        notes.append(f"no {what} ({path.name})")
        return None
    try:
        return pd.read_csv(path)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {what}: {exc}", path) from None


def environment_air(environment_log: Path | None, accuracy: SensorAccuracy | None = None
                    ) -> tuple[AirDensity | None, str]:
    """(the density with its uncertainty or None, where it came from or why there is none):
    the mean air state of a TOA5 environment log (the room sensors preferred) as a density,
    with the sensors' ``accuracy`` and the log's variation
    (:func:`fbtrack.analysis.air.air_density_from_log`)."""
    if environment_log is None:
        return None, "no environment log"
    if not Path(environment_log).is_file():
        return None, f"no environment log (missing {environment_log})"
    from fbtrack.analysis.air import air_density_from_log

    try:
        air = air_density_from_log(environment_log, accuracy)
        return air, air.describe()
    except FbtrackError as exc:
        return None, f"no usable environment log ({exc})"


def read_experiment_results(experiment: str | Path, name: str | None = None, day: str = "",
                            reference: bool = False) -> ExperimentResults:
    """Read one experiment's results (module docstring); files that are missing are noted,
    files that cannot be read raise :class:`~fbtrack.errors.InputError` naming them."""
    from fbtrack.config import load_experiment

    exp = load_experiment(experiment)
    lay = ResultsLayout(exp.results_dir)
    notes: list[str] = []
    traj = None
    if lay.trajectory.is_file():
        from fbtrack.io.results import read_trajectory

        traj = read_trajectory(lay.trajectory)
    else:
        notes.append("no trajectory (trajectory.csv: run 'fbtrack fit')")
    runs = _read_csv(lay.table("phase_runs"), notes, "phase table (run 'fbtrack report')")
    vt = _read_csv(lay.table("vt_by_phase"), notes, "v_T per phase (run 'fbtrack report')")
    dist_table = _read_csv(lay.table("velocity_time"), [], "velocity-time table")
    from fbtrack.analysis.settings import AnalyseSettings

    accuracy = SensorAccuracy.from_settings(
        AnalyseSettings.from_table(exp.section("analyse"), exp.path))
    air, source = environment_air(exp.environment_log, accuracy)
    if runs is not None and len(runs) and "start_lo" not in runs:
        notes.append("phase runs without bounds (phase_runs.csv from an older fbtrack: run "
                     "'fbtrack report' again)")
    return ExperimentResults(name or exp.name, day, reference, exp.sample, traj, runs, vt,
                             dist_table, air.rho if air is not None else None, source,
                             lay.report if lay.report.is_file() else None, notes, air)


def read_campaign_results(campaign: CampaignFile, include_reference: bool = False,
                          failed: dict[str, str] | None = None
                          ) -> tuple[list[ExperimentResults], dict[str, str]]:
    """The results of a campaign's experiments (its order), and those left out with why (a
    file that cannot be read, a reference run unless ``include_reference``: a reference body
    is not a bark sample; ``failed``: experiment -> what failed in the campaign's run, whose
    results on disk may be an earlier run's)."""
    out: list[ExperimentResults] = []
    left: dict[str, str] = {}
    failed = failed or {}
    for run in campaign.runs:
        why = _left_out(run, include_reference)
        if not why and run.name in failed:
            why = f"failed: {failed[run.name]}"
        if why:
            left[run.name] = why
            continue
        try:
            out.append(read_experiment_results(run.path, run.name, run.day, run.reference))
        except FbtrackError as exc:
            left[run.name] = f"its results cannot be read: {exc}"
    return out, left


def _left_out(run: CampaignRun, include_reference: bool) -> str:
    if run.error is not None:
        return f"its experiment file cannot be read: {run.error}"
    if run.reference and not include_reference:
        return "a reference run (not a sample)"
    return ""


# --------------------------------------------------------------------------------------------
# Intervals
# --------------------------------------------------------------------------------------------

def median_interval(values: Iterable[float], level: float = LEVEL
                    ) -> tuple[float, float, float, float]:
    """(median, lo, hi, coverage): the sample median and its distribution-free interval
    ``[x_(k), x_(n+1-k)]`` (1-based order statistics) with the largest ``k`` whose exact
    binomial coverage ``1 - 2 P(B <= k - 1)``, ``B ~ Bin(n, 1/2)``, is at least ``level``
    (NaN bounds and coverage when even ``[min, max]`` falls short, n < 5 at 90 %)."""
    x = np.sort(np.asarray(list(values), float))
    x = x[np.isfinite(x)]
    n = len(x)
    nan = float("nan")
    if n == 0:
        return nan, nan, nan, nan
    med = float(np.median(x))
    best = None
    for k in range(1, n // 2 + 1):
        cover = 1.0 - 2.0 * float(_stats.binom.cdf(k - 1, n, 0.5))
        if cover >= level - 1e-12:
            best = (k, cover)
        else:
            break
    if best is None:
        return med, nan, nan, nan
    k, cover = best
    return med, float(x[k - 1]), float(x[n - k]), cover


def mean_interval(values: Iterable[float], level: float = LEVEL) -> tuple[float, float, float]:
    """(mean, lo, hi): the Student-t interval of the mean (NaN bounds below 2 values)."""
    x = np.asarray(list(values), float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(x.mean())
    if len(x) < 2:
        return m, float("nan"), float("nan")
    h = float(_stats.t.ppf(0.5 + level / 2, len(x) - 1)) * float(x.std(ddof=1)) / math.sqrt(len(x))
    return m, m - h, m + h


def proportion_interval(k: int, n: int, level: float = LEVEL) -> tuple[float, float, float]:
    """(k/n, lo, hi): the Clopper-Pearson interval of a proportion."""
    if n == 0:
        return float("nan"), float("nan"), float("nan")
    a = (1 - level) / 2
    lo = 0.0 if k == 0 else float(_stats.beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(_stats.beta.ppf(1 - a, k + 1, n - k))
    return k / n, lo, hi


# --------------------------------------------------------------------------------------------
# v_T, the drag characteristic, standard air
# --------------------------------------------------------------------------------------------

def _period_vt(r: ExperimentResults) -> dict[str, tuple[float, float, float]]:
    """period -> (v_T, lo90, hi90) m/s."""
    out: dict[str, tuple[float, float, float]] = {}
    tr = r.trajectory
    if tr is not None and "v_T" in tr and np.isfinite(tr["v_T"].to_numpy(float)).any():
        lo = tr["v_T_lo90"].to_numpy(float) if "v_T_lo90" in tr else np.full(len(tr), np.nan)
        hi = tr["v_T_hi90"].to_numpy(float) if "v_T_hi90" in tr else np.full(len(tr), np.nan)
        out["flight"] = (float(np.nanmedian(tr["v_T"])),
                         float(np.nanmedian(lo)) if np.isfinite(lo).any() else float("nan"),
                         float(np.nanmedian(hi)) if np.isfinite(hi).any() else float("nan"))
    if r.vt_by_phase is not None:
        for _, row in r.vt_by_phase.iterrows():
            out[str(row["phase"])] = (float(row["v_T_median"]),
                                      float(row.get("v_T_lo90", np.nan)),
                                      float(row.get("v_T_hi90", np.nan)))
    return out


def _inverse_square(v: float, scale: float) -> float:
    return scale / v ** 2 if np.isfinite(v) and v > 0 else float("nan")


def _interval_or_ends(q: float, v: float, lo: float, hi: float, rel: float, a: float,
                      b: float, inverse_scale: float | None = None, factor: float = 1.0
                      ) -> tuple[float, float]:
    """q's 90 % interval with the density's relative sd ``rel``
    (:func:`fbtrack.analysis.air.combined_interval`); where v_T's interval is not usable,
    NaN; with ``rel`` 0 it is the formula at v_T's ends (``inverse_scale / v^2`` or
    ``factor v``)."""
    if rel > 0:
        return combined_interval(q, v, lo, hi, rel, a, b)
    if inverse_scale is not None:
        return _inverse_square(hi, inverse_scale), _inverse_square(lo, inverse_scale)
    return lo * factor, hi * factor


def drag_table(results: Sequence[ExperimentResults]) -> pd.DataFrame:
    """One row per experiment and period (``flight``, then each phase with a v_T): v_T with its
    interval, the air density used (with its 1-sigma and 90 % interval) and where it came
    from, ``g/v_T^2 (1/m)`` (= rho C_d A / (2 m)), ``CdA/m (m2/kg)`` (= 2 g / (rho v_T^2)) and
    v_T in standard air, each with its 90 % interval: g/v_T^2's from v_T's, the other two also
    with the density's uncertainty (module docstring); ``density_correction`` says whether
    the standard-air correction was applied."""
    rows = []
    for r in results:
        vts = _period_vt(r)
        rho = r.air_density
        rho_used = rho if rho is not None else RHO_STANDARD
        rel = r.air.rel_sd if (r.air is not None and rho is not None) else 0.0
        for period in PERIODS:
            if period not in vts:
                continue
            v, lo, hi = vts[period]
            row: dict[str, Any] = {"experiment": r.name, "sample": r.sample_id,
                                   "period": period, "v_T (m/s)": v, "v_T_lo90 (m/s)": lo,
                                   "v_T_hi90 (m/s)": hi}
            row["rho_air (kg/m3)"] = rho_used
            sd = rel * rho_used if rho is not None else float("nan")
            row |= {"rho_air_sd (kg/m3)": sd,
                    "rho_air_lo90 (kg/m3)": rho_used - 1.6448536269514722 * sd,
                    "rho_air_hi90 (kg/m3)": rho_used + 1.6448536269514722 * sd}
            row["rho_air_source"] = (r.air_source if rho is not None else
                                     f"standard air assumed ({r.air_source})")
            # g / v_T^2 decreases with v_T: the interval's ends swap.
            row["g/v_T^2 (1/m)"] = _inverse_square(v, G)
            row["g/v_T^2_lo90 (1/m)"] = _inverse_square(hi, G)
            row["g/v_T^2_hi90 (1/m)"] = _inverse_square(lo, G)
            c = _inverse_square(v, 2 * G / rho_used)
            row["CdA/m (m2/kg)"] = c
            row["CdA/m_lo90 (m2/kg)"], row["CdA/m_hi90 (m2/kg)"] = _interval_or_ends(
                c, v, lo, hi, rel, -2.0, -1.0, 2 * G / rho_used)
            if rho is not None:
                f = math.sqrt(rho / RHO_STANDARD)
                q_lo, q_hi = _interval_or_ends(v * f, v, lo, hi, rel, 1.0, 0.5, None, f)
                row |= {"v_T_std (m/s)": v * f, "v_T_std_lo90 (m/s)": q_lo,
                        "v_T_std_hi90 (m/s)": q_hi,
                        "density_correction": f"applied: sqrt(rho/{RHO_STANDARD}) = {f:.4f}"}
            else:
                row |= {"v_T_std (m/s)": float("nan"), "v_T_std_lo90 (m/s)": float("nan"),
                        "v_T_std_hi90 (m/s)": float("nan"), "density_correction": _NO_LOG}
            rows.append(row)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# Table 1 with the measured columns; v_T against the sample
# --------------------------------------------------------------------------------------------

def _sample_columns(s: Sample | None) -> dict[str, Any]:
    if s is None:
        return {"ID": ""}
    return dict(s.table_row())


def sample_table_measured(results: Sequence[ExperimentResults],
                          drag: pd.DataFrame | None = None) -> pd.DataFrame:
    """The paper's Table 1 (its units: cm, cm^2, cm^3, 1/cm, g, kg/m^3; from the sample file
    through :meth:`fbtrack.models.Sample.table_row`), one row per experiment, with the
    measured columns beside it: phase durations (s) and re-flaming runs, v_T per phase and of
    the flight (m/s) with 90 % intervals, dv_T/dt of the glowing phase (m/s^2) with its 90 %
    interval, C_d A / m of the flight (m^2/kg) and the flight's v_T in standard air (m/s),
    each with its interval. Phase durations are counted from the classifier's labels, with
    their bounds beside (``<phase>_lo (s)``, ``<phase>_hi (s)``: :func:`phase_table`)."""
    drag = drag_table(results) if drag is None else drag
    trends = trend_table(results)
    rows = []
    for r in results:
        row: dict[str, Any] = {"experiment": r.name, **_sample_columns(r.sample)}
        if r.phase_runs is not None:
            d = phase_durations(r.phase_runs)
            for p in PHASES:
                row |= {f"{p} (s)": d[p], f"{p}_lo (s)": d.get(f"{p}_lo", float("nan")),
                        f"{p}_hi (s)": d.get(f"{p}_hi", float("nan"))}
            row["re-flaming (runs)"] = d["n_reflaming"]
        mine = drag[drag["experiment"] == r.name].set_index("period") if len(drag) else None
        for period in ("flight", *PHASES):
            if mine is not None and period in mine.index:
                for key in ("v_T", "v_T_lo90", "v_T_hi90"):
                    row[f"{key} {period} (m/s)"] = mine.loc[period, f"{key} (m/s)"]
        tr = trends[(trends["experiment"] == r.name) & (trends["phase"] == "glowing")] \
            if len(trends) else trends
        if len(tr):
            t = tr.iloc[0]
            row |= {"dv_T/dt glowing (m/s2)": t["dv_T/dt (m/s2)"],
                    "dv_T/dt_lo90 glowing (m/s2)": t["dv_T/dt_lo90 (m/s2)"],
                    "dv_T/dt_hi90 glowing (m/s2)": t["dv_T/dt_hi90 (m/s2)"]}
        if mine is not None and "flight" in mine.index:
            f = mine.loc["flight"]
            for src, dst in (("CdA/m", "CdA/m flight"), ("v_T_std", "v_T_std flight")):
                unit = " (m2/kg)" if src == "CdA/m" else " (m/s)"
                row[dst + unit] = f[src + unit]
                row[dst.replace(" ", "_lo90 ", 1) + unit] = f[src + "_lo90" + unit]
                row[dst.replace(" ", "_hi90 ", 1) + unit] = f[src + "_hi90" + unit]
        rows.append(row)
    return pd.DataFrame(rows)


def _predictor_values(s: Sample) -> dict[str, float]:
    return {"wet mass (kg)": s.wet_mass, "size (m)": s.size, "AR1 (L/W)": s.L / s.W,
            "surface density (kg/m2)": s.wet_mass / (s.L * s.W)}


def power_law_fit(x: Sequence[float], y: Sequence[float], level: float = LEVEL
                  ) -> dict[str, float]:
    """Least squares of ``ln y = ln a + b ln x``: ``n``, ``exponent`` b with its Student-t
    interval (``exponent_lo90``, ``exponent_hi90``; n - 2 degrees of freedom), ``prefactor`` a
    (y at x = 1) with its interval (the intercept's, exponentiated), ``r2``. NaN below 3 points
    or without spread in x."""
    xa, ya = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(xa) & np.isfinite(ya) & (xa > 0) & (ya > 0)
    lx, ly = np.log(xa[ok]), np.log(ya[ok])
    n = len(lx)
    nan = float("nan")
    out = {"n": n, "exponent": nan, "exponent_lo90": nan, "exponent_hi90": nan,
           "prefactor": nan, "prefactor_lo90": nan, "prefactor_hi90": nan, "r2": nan}
    if n < 3 or np.ptp(lx) == 0:
        return out
    res = _stats.linregress(lx, ly)
    q = float(_stats.t.ppf(0.5 + level / 2, n - 2))
    out |= {"exponent": float(res.slope), "exponent_lo90": float(res.slope - q * res.stderr),
            "exponent_hi90": float(res.slope + q * res.stderr),
            "prefactor": math.exp(res.intercept),
            "prefactor_lo90": math.exp(res.intercept - q * res.intercept_stderr),
            "prefactor_hi90": math.exp(res.intercept + q * res.intercept_stderr),
            "r2": float(res.rvalue ** 2)}
    return out


def size_dependence(results: Sequence[ExperimentResults],
                    drag: pd.DataFrame | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """v_T against the sample: (points, fits).

    ``points``: one row per experiment and period with v_T (m/s, with its interval, and in
    standard air where corrected) and each predictor of :data:`PREDICTORS` (from the sample
    file). ``fits``: per period and predictor, the power law v_T = a x^b across samples
    (:func:`power_law_fit` on the v_T medians; ``exponent_expected``: 0.5 for the surface
    density, the drag balance at fixed C_d)."""
    drag = drag_table(results) if drag is None else drag
    samples = {r.name: r.sample for r in results if r.sample is not None}
    rows = []
    for _, d in drag.iterrows():
        s = samples.get(d["experiment"])
        if s is None:
            continue
        rows.append({"experiment": d["experiment"], "sample": d["sample"],
                     "period": d["period"],
                     **{k: d[k] for k in ("v_T (m/s)", "v_T_lo90 (m/s)", "v_T_hi90 (m/s)",
                                          "v_T_std (m/s)")},
                     **_predictor_values(s)})
    points = pd.DataFrame(rows)
    fits = []
    for period in PERIODS:
        sel = points[points["period"] == period] if len(points) else points
        if not len(sel):
            continue
        for col, (_, expected) in PREDICTORS.items():
            f = power_law_fit(sel[col], sel["v_T (m/s)"])
            fits.append({"period": period, "predictor": col, **f,
                         "exponent_expected": expected})
    return points, pd.DataFrame(fits)


# --------------------------------------------------------------------------------------------
# Phases (Fig. 10 across samples)
# --------------------------------------------------------------------------------------------

def phase_table(results: Sequence[ExperimentResults]) -> pd.DataFrame:
    """One row per experiment with phases: each phase's total duration (s) with its bounds
    (``<phase>_lo (s)``, ``<phase>_hi (s)``: the sums of its runs' bounds), its first start (s
    since insertion; NaN if never) with the bounds of that run's start, the number of its
    runs, re-flaming runs (a flaming run after a glowing or burnout run) and the total (s).
    The bounds are NaN where the run's phase table has none."""
    rows = []
    nan = float("nan")
    for r in results:
        runs = r.phase_runs
        if runs is None:
            continue
        d = phase_durations(runs)
        bounded = "start_lo" in runs
        row: dict[str, Any] = {"experiment": r.name, "sample": r.sample_id}
        for p in PHASES:
            sel = runs[runs["phase"] == p]
            row[f"{p} (s)"] = d[p]
            row[f"{p}_lo (s)"] = d.get(f"{p}_lo", nan)
            row[f"{p}_hi (s)"] = d.get(f"{p}_hi", nan)
            first = sel.iloc[int(np.argmin(sel["start"].to_numpy(float)))] if len(sel) else None
            row[f"{p} start (s)"] = float(first["start"]) if first is not None else nan
            for end in ("lo", "hi"):
                row[f"{p} start_{end} (s)"] = (float(first[f"start_{end}"])
                                               if first is not None and bounded else nan)
            row[f"{p} runs"] = int(d[f"n_{p}_runs"])
        row["re-flaming (runs)"] = int(d["n_reflaming"])
        row["total (s)"] = d["total"]
        rows.append(row)
    return pd.DataFrame(rows)


def bounded_median_interval(values: Sequence[float] | np.ndarray,
                            lower: Sequence[float] | np.ndarray,
                            upper: Sequence[float] | np.ndarray, level: float = LEVEL
                            ) -> tuple[float, float, float, float, float, float]:
    """(median, lo, hi, coverage, median_min, median_max) across samples whose values are each
    known only within ``[lower_i, upper_i]``: the 90 % interval's low end is the order
    statistic of the lower bounds, its high end that of the upper bounds (the same ranks as
    :func:`median_interval`'s), so it contains the interval the true values would give and
    its coverage is at least ``coverage``; ``median_min`` / ``median_max``: the medians of the
    lower and of the upper bounds (where the median itself may lie). A sample without bounds
    (NaN) counts as exactly known."""
    x = np.asarray(values, float)
    lo_b = np.asarray(lower, float)
    hi_b = np.asarray(upper, float)
    ok = np.isfinite(x)
    x, lo_b, hi_b = x[ok], lo_b[ok], hi_b[ok]
    lo_b = np.where(np.isfinite(lo_b), np.minimum(lo_b, x), x)
    hi_b = np.where(np.isfinite(hi_b), np.maximum(hi_b, x), x)
    med, _, _, cover = median_interval(x, level)
    _, lo, _, _ = median_interval(lo_b, level)
    _, _, hi, _ = median_interval(hi_b, level)
    nan = float("nan")
    if not len(x):
        return nan, nan, nan, nan, nan, nan
    return med, lo, hi, cover, float(np.median(lo_b)), float(np.median(hi_b))


def phase_statistics(phases: pd.DataFrame, level: float = LEVEL) -> pd.DataFrame:
    """Across samples, per phase and quantity (``duration``: the phase's total, ``start``: its
    first start, both s): box-plot numbers (:func:`fbtrack.analysis.velocity.box_stats`) of
    the nominal values; the median with its distribution-free 90 % interval taking in each
    sample's bounds (``median_lo90``, ``median_hi90``: :func:`bounded_median_interval`,
    coverage at least ``median_coverage``), the range the median itself may have
    (``median_min``, ``median_max``) and the interval of the nominal values alone
    (``median_lo90_nominal``, ``median_hi90_nominal``); the mean with its Student-t interval
    widened by the samples' mean bound offsets (``mean_lo90``, ``mean_hi90``; the nominal
    ones beside); ``bounds``: how many samples had bounds. Then a row ``re-flaming``: the
    samples that re-flamed, as a proportion with its Clopper-Pearson interval (``mean`` ...
    columns) and the runs counted (``re-flaming runs``)."""
    rows = []
    if not len(phases):
        return pd.DataFrame()
    for p in PHASES:
        for quantity, col, lo_col, hi_col in (
                ("duration", f"{p} (s)", f"{p}_lo (s)", f"{p}_hi (s)"),
                ("start", f"{p} start (s)", f"{p} start_lo (s)", f"{p} start_hi (s)")):
            x = phases[col].to_numpy(float)
            nan_col = np.full(len(x), np.nan)
            xl = phases[lo_col].to_numpy(float) if lo_col in phases else nan_col
            xh = phases[hi_col].to_numpy(float) if hi_col in phases else nan_col
            if quantity == "duration":   # a phase that never happened lasted 0 s
                never = ~np.isfinite(x)
                x = np.where(never, 0.0, x)
                xl, xh = np.where(never, 0.0, xl), np.where(never, 0.0, xh)
            b = box_stats(x)
            _, nlo, nhi, _ = median_interval(x, level)
            med, lo, hi, cover, mmin, mmax = bounded_median_interval(x, xl, xh, level)
            m, mlo, mhi = mean_interval(x, level)
            fin = np.isfinite(x)
            down = float(np.mean(np.where(np.isfinite(xl), x - xl, 0.0)[fin])) if fin.any() \
                else float("nan")
            up = float(np.mean(np.where(np.isfinite(xh), xh - x, 0.0)[fin])) if fin.any() \
                else float("nan")
            rows.append({"phase": p, "quantity": quantity, "unit": "s", "n": b["n"],
                         "median": med, "median_lo90": lo, "median_hi90": hi,
                         "median_coverage": cover, "median_min": mmin, "median_max": mmax,
                         "median_lo90_nominal": nlo, "median_hi90_nominal": nhi,
                         "mean": m, "mean_lo90": mlo - down, "mean_hi90": mhi + up,
                         "mean_lo90_nominal": mlo, "mean_hi90_nominal": mhi,
                         "bounds": int(np.sum(np.isfinite(xl) & np.isfinite(xh) & fin)),
                         "q1": b["q1"], "q3": b["q3"],
                         "whisker_lo": b["whisker_lo"], "whisker_hi": b["whisker_hi"],
                         "n_outliers": b["n_outliers"]})
    k = int((phases["re-flaming (runs)"] > 0).sum())
    frac, lo, hi = proportion_interval(k, len(phases), level)
    rows.append({"phase": "re-flaming", "quantity": "fraction of samples", "unit": "1",
                 "n": len(phases), "mean": frac, "mean_lo90": lo, "mean_hi90": hi,
                 "re-flaming runs": int(phases["re-flaming (runs)"].sum()),
                 "samples re-flaming": k})
    return pd.DataFrame(rows)


def phase_frame_times(results: Sequence[ExperimentResults]) -> dict[str, np.ndarray]:
    """phase -> (N,) s since insertion of every frame in that phase, pooled over samples (the
    quantity the paper's Fig. 10 draws): the trajectory's frames inside each phase run (the
    run's frames on a grid of its own frame interval where there is no trajectory)."""
    pooled: dict[str, list[np.ndarray]] = {p: [] for p in PHASES}
    for r in results:
        if r.phase_runs is None:
            continue
        t = r.trajectory["time"].to_numpy(float) if r.trajectory is not None else None
        for _, run in r.phase_runs.iterrows():
            p = str(run["phase"])
            if p not in pooled:
                continue
            if t is not None and len(t):
                pooled[p].append(t[(t >= run["start"] - 1e-9) & (t < run["end"] - 1e-9)])
            else:
                step = run["duration"] / max(int(run["n_frames"]), 1)
                pooled[p].append(run["start"] + step * np.arange(max(int(run["n_frames"]), 1)))
    return {p: np.concatenate(v) for p, v in pooled.items() if v}


# --------------------------------------------------------------------------------------------
# Velocities (Figs. 8 and 9 across samples)
# --------------------------------------------------------------------------------------------

def velocity_box_table(results: Sequence[ExperimentResults]) -> pd.DataFrame:
    """Fig. 8 per sample: box-plot numbers (m/s) of each velocity component of the trajectory
    (posterior medians per frame, every frame of the flight), one row per experiment and
    component; these describe the flight's spread (the frames are not independent draws)."""
    rows = []
    for r in results:
        tr = r.trajectory
        if tr is None:
            continue
        for c in VELOCITY_COLUMNS:
            if c not in tr:
                continue
            b = box_stats(tr[c].to_numpy(float))
            if b["n"] == 0:
                continue
            rows.append({"experiment": r.name, "sample": r.sample_id, "component": c,
                         "n_frames": b["n"],
                         **{f"{k} (m/s)": b[k] for k in ("median", "q1", "q3", "whisker_lo",
                                                         "whisker_hi", "mean")},
                         "n_outliers": b["n_outliers"],
                         "outliers (m/s)": " ".join(
                             f"{v:.3f}" for v in np.asarray(b["outliers"], float))})
    return pd.DataFrame(rows)


def velocity_time_table(results: Sequence[ExperimentResults], level: float = LEVEL
                        ) -> pd.DataFrame:
    """Fig. 9 across samples: per experiment, the time (s) spent in each speed bin (m/s) and
    its smoothed curve, with the sample's ``visible (s)`` (time counted) and ``flight (s)``;
    then the mean over samples as experiment ``"mean"`` with a Student-t interval per bin
    (``time_smoothed_lo90/hi90 (s)``, its lower end clipped at 0 s). Each sample's
    distribution is its report's (``tables/velocity_time.csv``, run ``estimate``: frames seen
    by both side views) where present, else every trajectory frame's ``speed`` (``source``
    says which)."""
    parts = []
    for r in results:
        d, source = None, ""
        if r.velocity_time is not None and "run" in r.velocity_time:
            est = r.velocity_time[r.velocity_time["run"].astype(str) == "estimate"]
            if len(est):
                d, source = est.drop(columns=["run", "visible_time"], errors="ignore"), \
                    "report (both side views)"
        if d is None and r.trajectory is not None and "speed" in r.trajectory and \
                np.isfinite(r.trajectory["speed"].to_numpy(float)).any():
            d = velocity_time_distribution(r.trajectory["speed"].to_numpy(float),
                                           r.frame_interval)
            source = "trajectory (every frame)"
        if d is None:
            continue
        d = d[["bin_lo", "bin_hi", "bin_centre", "time", "time_smoothed"]].copy()
        d.columns = ["bin_lo (m/s)", "bin_hi (m/s)", "bin_centre (m/s)", "time (s)",
                     "time_smoothed (s)"]
        d.insert(0, "experiment", r.name)
        d["visible (s)"] = float(d["time (s)"].sum())
        d["flight (s)"] = r.flight_time
        d["source"] = source
        parts.append(d.reset_index(drop=True))
    if not parts:
        return pd.DataFrame()
    out = pd.concat(parts, ignore_index=True)
    rows = []
    for centre, g in out.groupby("bin_centre (m/s)", sort=True):
        m, lo, hi = mean_interval(g["time_smoothed (s)"], level)
        lo = max(lo, 0.0) if np.isfinite(lo) else lo   # a time is not negative
        rows.append({"experiment": "mean", "bin_lo (m/s)": g["bin_lo (m/s)"].iloc[0],
                     "bin_hi (m/s)": g["bin_hi (m/s)"].iloc[0], "bin_centre (m/s)": centre,
                     "time (s)": float(g["time (s)"].mean()), "time_smoothed (s)": m,
                     "time_smoothed_lo90 (s)": lo, "time_smoothed_hi90 (s)": hi,
                     "n_samples": len(g)})
    mean = pd.DataFrame(rows)
    mean["visible (s)"] = float(mean["time (s)"].sum())
    mean["flight (s)"] = float(np.nanmean([r.flight_time for r in results])) if results \
        else float("nan")
    mean["source"] = "mean over samples"
    return pd.concat([out, mean], ignore_index=True)


# --------------------------------------------------------------------------------------------
# Trends of v_T(t) per phase
# --------------------------------------------------------------------------------------------

def trend_table(results: Sequence[ExperimentResults], level: float = LEVEL) -> pd.DataFrame:
    """The linear trend of v_T(t) per experiment and phase (the report's least squares of
    v_T on time over the phase's frames, ``tables/vt_by_phase.csv``): ``dv_T/dt (m/s2)`` with
    its standard error (corrected for the residuals' autocorrelation, ``n_eff``) and its
    Student-t 90 % interval on ``n_eff - 2`` degrees of freedom, and the Tarifa/Albini
    burning law's slope for reference."""
    rows = []
    for r in results:
        if r.vt_by_phase is None:
            continue
        for _, v in r.vt_by_phase.iterrows():
            slope = float(v.get("slope", np.nan))
            se = float(v.get("slope_se", np.nan))
            n_eff = float(v.get("n_eff", v.get("n_frames", np.nan)))
            dof = max(n_eff - 2.0, 1.0) if np.isfinite(n_eff) else float("nan")
            q = float(_stats.t.ppf(0.5 + level / 2, dof)) if np.isfinite(dof) else float("nan")
            rows.append({"experiment": r.name, "sample": r.sample_id, "phase": v["phase"],
                         "n_frames": int(v.get("n_frames", 0)), "n_eff": n_eff,
                         "dv_T/dt (m/s2)": slope, "dv_T/dt_se (m/s2)": se,
                         "dv_T/dt_lo90 (m/s2)": slope - q * se,
                         "dv_T/dt_hi90 (m/s2)": slope + q * se,
                         "albini (m/s2)": ALBINI_SLOPE})
    return pd.DataFrame(rows)


def trend_comparison(trends: pd.DataFrame, level: float = LEVEL) -> pd.DataFrame:
    """Per phase, the samples' v_T(t) trends compared: the inverse-variance weighted mean
    slope (m/s^2) with its normal 90 % interval, Cochran's Q of the slopes about it (``dof``
    = samples - 1) and its p-value (small: the samples' trends differ beyond their
    intervals), the median slope across samples with its distribution-free interval, and
    the weighted mean's z against the Tarifa/Albini slope."""
    rows = []
    if not len(trends):
        return pd.DataFrame()
    z90 = float(_stats.norm.ppf(0.5 + level / 2))
    for p in PHASES:
        g = trends[trends["phase"] == p]
        s = g["dv_T/dt (m/s2)"].to_numpy(float)
        se = g["dv_T/dt_se (m/s2)"].to_numpy(float)
        ok = np.isfinite(s) & np.isfinite(se) & (se > 0)
        if not ok.any():
            continue
        w = 1.0 / se[ok] ** 2
        mean = float(np.sum(w * s[ok]) / np.sum(w))
        mse = float(1.0 / math.sqrt(np.sum(w)))
        q = float(np.sum(w * (s[ok] - mean) ** 2))
        dof = int(ok.sum()) - 1
        med, mlo, mhi, cover = median_interval(s[ok], level)
        rows.append({"phase": p, "n_samples": int(ok.sum()),
                     "weighted mean (m/s2)": mean, "weighted mean_lo90 (m/s2)": mean - z90 * mse,
                     "weighted mean_hi90 (m/s2)": mean + z90 * mse,
                     "weighted mean_se (m/s2)": mse,
                     "Q": q, "dof": dof,
                     "p (same trend)": float(_stats.chi2.sf(q, dof)) if dof > 0 else float("nan"),
                     "median (m/s2)": med, "median_lo90 (m/s2)": mlo,
                     "median_hi90 (m/s2)": mhi, "median_coverage": cover,
                     "albini (m/s2)": ALBINI_SLOPE, "z vs albini": (mean - ALBINI_SLOPE) / mse})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# Everything at once
# --------------------------------------------------------------------------------------------

@dataclass
class CrossSample:
    """Every cross-sample table (DataFrames; see each function), the pooled frame times per
    phase (Fig. 10), the results they came from, the experiments left out (name -> why) and
    notes (what is missing, where the standard-air correction was not applied)."""

    results: list[ExperimentResults]
    left_out: dict[str, str]
    drag: pd.DataFrame
    samples: pd.DataFrame
    size_points: pd.DataFrame
    size_fits: pd.DataFrame
    phases: pd.DataFrame
    phase_stats: pd.DataFrame
    phase_times: dict[str, np.ndarray]
    velocity_box: pd.DataFrame
    velocity_time: pd.DataFrame
    trends: pd.DataFrame
    trend_comparison: pd.DataFrame
    notes: list[str] = field(default_factory=list)

    def tables(self) -> dict[str, pd.DataFrame]:
        """File stem -> table, as :func:`write_tables` writes them."""
        return {"cross_sample_table1": self.samples, "cross_sample_drag": self.drag,
                "cross_sample_size_points": self.size_points,
                "cross_sample_size_fits": self.size_fits, "cross_sample_phases": self.phases,
                "cross_sample_phase_stats": self.phase_stats,
                "cross_sample_velocity_box": self.velocity_box,
                "cross_sample_velocity_time": self.velocity_time,
                "cross_sample_trends": self.trends,
                "cross_sample_trend_comparison": self.trend_comparison}


def cross_sample(source: CampaignFile | Sequence[ExperimentResults],
                 include_reference: bool = False,
                 failed: dict[str, str] | None = None) -> CrossSample:
    """Every cross-sample table of a campaign (its experiments' results, reference runs left
    out unless ``include_reference``, and the ``failed`` ones: experiment -> what failed) or
    of a list of :class:`ExperimentResults`."""
    left: dict[str, str]
    if isinstance(source, Sequence):
        results, left = list(source), {}
    else:
        results, left = read_campaign_results(source, include_reference, failed)
    drag = drag_table(results)
    points, fits = size_dependence(results, drag)
    phases = phase_table(results)
    trends = trend_table(results)
    notes = [f"{r.name}: {'; '.join(r.notes)}" for r in results if r.notes]
    uncorrected = [r.name for r in results if r.air_density is None]
    if uncorrected:
        notes.append("v_T in standard air (1.204 kg/m^3): the density correction is not "
                     f"applied to {', '.join(uncorrected)} (no usable environment log); their "
                     "C_d A / m is computed in standard air")
    return CrossSample(results, left, drag, sample_table_measured(results, drag), points, fits,
                       phases, phase_statistics(phases), phase_frame_times(results),
                       velocity_box_table(results), velocity_time_table(results), trends,
                       trend_comparison(trends), notes)


def write_tables(cs: CrossSample, folder: str | Path) -> dict[str, Path]:
    """Write every table of ``cs`` as CSV in ``folder`` (atomically); returns stem -> path."""
    folder = ensure_folder(folder)
    out = {}
    for stem, table in cs.tables().items():
        out[stem] = atomic_write_text(folder / f"{stem}.csv", table.to_csv(index=False))
    return out
