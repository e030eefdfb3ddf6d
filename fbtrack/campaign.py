"""Campaigns: many experiments, grouped by day, run as one (``fbtrack batch CAMPAIGN.toml``).

A campaign file (TOML; docs/campaigns.md) lists the experiments by day, each day with its
reference runs::

    [campaign]
    name = "messmate-2026"      # default: the file's name
    results = "results"         # the campaign's folder (table, JAX cache), relative to the file
    fit = "day"                 # "day": a day's runs fitted together (air mapping shared); "each"
    model = "drag"              # fit model (default: each experiment's [estimate] model, else drag)
    mcmc = true
    require_reference = true    # every day needs a reference run

    [dask]                      # optional; the command line's options win
    n_workers = 4
    threads_per_worker = 1
    memory_limit = "4GiB"       # per worker (default: the machine's memory shared out)
    scheduler = "tcp://10.0.0.5:8786"   # an existing cluster instead of a local one

    [[day]]
    name = "2026-03-02"
    experiments = ["day1/*"]    # experiment files or folders, or globs of them
    reference = ["day1/ball"]   # the day's reference runs (experiments with a [reference] table)

:meth:`Campaign.load` checks the whole file before any work starts and lists every problem at
once (an unknown key, an entry that matches no experiment, two experiments of one name or one
experiment in two days, a reference run without its ``[reference]`` table, a day without a
reference run where one is required, a day whose runs name different tunnels). An experiment
file that exists but cannot be read is not a campaign problem: that experiment is reported as
failed when the campaign runs, and the others go on.

:meth:`Campaign.run` runs every stage of every experiment on Dask (:mod:`fbtrack.batch`) and
writes :attr:`Campaign.table` (one row per experiment: the sample, phase durations, v_T per
phase with its 90 % interval, the drag characteristic C_d A / m, the fit's quality) as Parquet
and CSV in the campaign's folder, then :meth:`Campaign.report` (the campaign report: one HTML
page of the cross-sample science, :mod:`fbtrack.campaign_report`).
"""

from __future__ import annotations

import glob
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from fbtrack.errors import FbtrackError, InputError
from fbtrack.models import read_toml
from fbtrack.schema import VALUE, joined, problems
from fbtrack.stages import StageOptions

if TYPE_CHECKING:
    from fbtrack.batch import BatchSummary

__all__ = ["CAMPAIGN_FILE", "Campaign", "CampaignRun", "campaign_table", "FIT_MODES"]

#: The campaign file's keys (:mod:`fbtrack.schema`'s notation).
CAMPAIGN_FILE: dict[str, Any] = {
    "campaign": {"name": VALUE, "results": VALUE, "fit": VALUE, "model": VALUE, "mcmc": VALUE,
                 "require_reference": VALUE},
    "dask": {"n_workers": VALUE, "threads_per_worker": VALUE, "memory_limit": VALUE,
             "scheduler": VALUE, "dashboard_address": VALUE},
    "day": {"name": VALUE, "experiments": VALUE, "reference": VALUE},
}
#: ``[campaign] fit``: a day's runs fitted together, or every run alone.
FIT_MODES = ("day", "each")


def _models() -> tuple[str, ...]:
    """The fit's motion models: the estimator's registry (one module per model in
    fbtrack/estimate/models/, read without importing it), or the three built-in ones."""
    folder = Path(__file__).parent / "estimate" / "models"
    found = sorted(p.stem for p in folder.glob("*.py") if not p.stem.startswith("_"))
    return tuple(found) or ("drag", "kinematic", "ballistic")


#: Standard air (20 deg C, 101.325 kPa, 50 % RH), kg/m^3, where a run has no environment log.
_STANDARD_AIR = (20.0, 101_325.0, 0.5)
_G = 9.80665


@dataclass(frozen=True)
class CampaignRun:
    """One experiment of a campaign: its ``name`` (``[experiment] name``, or the folder's name
    where the file cannot be read), experiment file ``path``, ``day``, whether it is a
    ``reference`` run, and ``error``: why its file cannot be read (it fails when run)."""

    name: str
    path: Path
    day: str
    reference: bool = False
    error: str | None = None


@dataclass(frozen=True)
class DaskSettings:
    """``[dask]``: local cluster size, or an existing ``scheduler``'s address."""

    n_workers: int | None = None
    threads_per_worker: int | None = None
    memory_limit: str | int | None = None
    scheduler: str | None = None
    dashboard_address: str = ":0"


def _experiment_file(path: Path) -> Path | None:
    if path.is_dir():
        path = path / "experiment.toml"
    return path.resolve() if path.is_file() else None


def _expand(folder: Path, entry: Any, where: str, found: list[str]) -> list[Path]:
    """The experiment files an ``experiments`` / ``reference`` entry names (a path or a
    glob); problems are appended to ``found``."""
    if not isinstance(entry, str) or not entry.strip():
        found.append(f"{where}: entries must be paths or globs (strings), got {entry!r}")
        return []
    pattern = entry if Path(entry).is_absolute() else str(folder / entry)
    if glob.has_magic(entry):
        hits = sorted({p for m in glob.glob(pattern) if (p := _experiment_file(Path(m)))})
        if not hits:
            found.append(f"{where}: {entry!r} matches no experiment (no experiment.toml)")
        return hits
    hit = _experiment_file(Path(pattern))
    if hit is None:
        found.append(f"{where}: {entry!r}: no experiment there (no such experiment file or "
                     "folder with an experiment.toml)")
        return []
    return [hit]


def _read_run(path: Path, day: str) -> tuple[CampaignRun, dict[str, Any] | None, Any]:
    """A run, its [reference] table (None if absent) and its tunnel's air mapping (None where
    the file cannot be read)."""
    from fbtrack.config import load_experiment

    try:
        exp = load_experiment(path)
    except FbtrackError as exc:
        return CampaignRun(path.parent.name, path, day, error=str(exc)), None, None
    air = exp.tunnel.air
    return (CampaignRun(exp.name, exp.path, day), exp.section("reference") or None,
            (tuple(sorted(air.coefficients().items())), tuple(sorted(air.prior_sd().items()))))


def _typed(table: dict[str, Any], key: str, kind: type | tuple, where: str, found: list[str],
           choices: tuple | None = None, minimum: int | None = None) -> Any:
    if key not in table:
        return None
    value = table[key]
    ok = isinstance(value, kind) and not (kind is not bool and isinstance(value, bool))
    if ok and choices is not None and value not in choices:
        ok = False
    if ok and minimum is not None and value < minimum:
        ok = False
    if not ok:
        want = f"one of {', '.join(map(repr, choices))}" if choices else (
            f"an integer >= {minimum}" if minimum is not None else
            {bool: "true or false", str: "a string"}.get(kind, str(kind)))
        found.append(f"{where}.{key} must be {want}, got {value!r}")
        return None
    return value


class Campaign:
    """A loaded campaign file (see the module docstring); make one with :meth:`load`.

    Attributes: ``path`` (the file), ``name``, ``folder`` (the campaign's results folder),
    ``runs`` (every :class:`CampaignRun`, by day in the file's order), ``days`` (day name ->
    its runs), ``fit`` (``"day"`` or ``"each"``), ``options`` (the fit's model and MCMC, as
    :class:`fbtrack.stages.StageOptions`), ``require_reference``, ``dask``
    (:class:`DaskSettings`).
    """

    def __init__(self, path: Path, name: str, folder: Path, runs: list[CampaignRun],
                 fit: str = "day", options: StageOptions | None = None,
                 require_reference: bool = False, dask: DaskSettings | None = None) -> None:
        self.path = path
        self.name = name
        self.folder = folder
        self.runs = runs
        self.fit = fit
        self.options = options or StageOptions()
        self.require_reference = require_reference
        self.dask = dask or DaskSettings()

    @property
    def days(self) -> dict[str, list[CampaignRun]]:
        out: dict[str, list[CampaignRun]] = {}
        for r in self.runs:
            out.setdefault(r.day, []).append(r)
        return out

    @property
    def table_paths(self) -> tuple[Path, Path]:
        """Where :meth:`run` writes the campaign table: (Parquet, CSV)."""
        return self.folder / "campaign.parquet", self.folder / "campaign.csv"

    def fit_groups(self) -> list[list[CampaignRun]]:
        """The fits to make: a day's readable runs together (``fit = "day"``), else each run
        alone."""
        ok = [r for r in self.runs if r.error is None]
        if self.fit == "each":
            return [[r] for r in ok]
        return [g for g in ([r for r in runs if r.error is None]
                            for runs in self.days.values()) if g]

    # -- loading --------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path) -> Campaign:
        """Read and check a campaign file; every problem is listed in one
        :class:`~fbtrack.errors.InputError` naming the file."""
        path = Path(path).resolve()
        data = read_toml(path)
        found = problems(data, CAMPAIGN_FILE)
        head = data.get("campaign", {}) if isinstance(data.get("campaign", {}), dict) else {}
        name = _typed(head, "name", str, "campaign", found) or path.stem
        results = _typed(head, "results", str, "campaign", found) or f"{path.stem}-results"
        fit = _typed(head, "fit", str, "campaign", found, FIT_MODES) or "day"
        model = _typed(head, "model", str, "campaign", found, _models())
        mcmc = _typed(head, "mcmc", bool, "campaign", found)
        need_ref = bool(_typed(head, "require_reference", bool, "campaign", found))
        dtab = data.get("dask", {}) if isinstance(data.get("dask", {}), dict) else {}
        memory = dtab.get("memory_limit")
        if memory is not None and (isinstance(memory, bool) or
                                   not isinstance(memory, str | int)):
            found.append(f"dask.memory_limit must be a size such as \"4GiB\" or bytes, got "
                         f"{memory!r}")
            memory = None
        dask = DaskSettings(_typed(dtab, "n_workers", int, "dask", found, minimum=1),
                            _typed(dtab, "threads_per_worker", int, "dask", found, minimum=1),
                            memory, _typed(dtab, "scheduler", str, "dask", found),
                            _typed(dtab, "dashboard_address", str, "dask", found) or ":0")
        days = data.get("day", [])
        if not isinstance(days, list) or not days:
            found.append("no [[day]] tables: list the experiments by day ([[day]] name = ..., "
                         "experiments = [...])")
            days = []
        folder = path.parent
        runs: list[CampaignRun] = []
        seen: dict[Path, str] = {}
        day_names: list[str] = []
        for i, day in enumerate(days):
            if not isinstance(day, dict):
                continue
            where = f"day[{i}]"
            dname = _typed(day, "name", str, where, found)
            if dname is None:
                if "name" not in day:
                    found.append(f"{where}: needs a name")
                dname = f"day {i + 1}"
            if dname in day_names:
                found.append(f"{where}: a second day named {dname!r}")
            day_names.append(dname)
            where = f"day {dname!r}"
            entries = day.get("experiments", [])
            refs = day.get("reference", [])
            for key, value in (("experiments", entries), ("reference", refs)):
                if not isinstance(value, list):
                    found.append(f"{where}: {key} must be a list of paths or globs")
            entries = entries if isinstance(entries, list) else []
            refs = refs if isinstance(refs, list) else []
            if not entries and not refs:
                found.append(f"{where}: lists no experiments")
            files = [p for e in entries for p in _expand(folder, e, f"{where} experiments",
                                                         found)]
            ref_files = [p for e in refs for p in _expand(folder, e, f"{where} reference",
                                                          found)]
            day_runs, airs = [], []
            for p in dict.fromkeys(files + ref_files):
                if p in seen:
                    found.append(f"{where}: {p} is already an experiment of day {seen[p]!r}")
                    continue
                seen[p] = dname
                run, ref_table, air = _read_run(p, dname)
                listed_ref = p in ref_files
                if run.error is None:
                    if listed_ref and ref_table is None:
                        found.append(f"{where}: reference run {p} has no [reference] table "
                                     "(its known v_T) in its experiment file")
                    if ref_table is not None and not listed_ref:
                        found.append(f"{where}: {p} has a [reference] table: list it in the "
                                     "day's reference = [...]")
                    airs.append((run.name, air))
                day_runs.append(CampaignRun(run.name, run.path, dname, listed_ref, run.error))
            if need_ref and not any(r.reference for r in day_runs):
                found.append(f"{where}: no reference run (require_reference = true)")
            if fit == "day" and len({a for _, a in airs}) > 1:
                found.append(f"{where}: its runs name tunnels of different air mappings "
                             f"({', '.join(n for n, _ in airs)}); a day is fitted with one "
                             "tunnel (or set [campaign] fit = \"each\")")
            runs += day_runs
        names: dict[str, Path] = {}
        for r in runs:
            if r.name in names:
                found.append(f"two experiments named {r.name!r}: {names[r.name]} and {r.path} "
                             "(set [experiment] name)")
            names.setdefault(r.name, r.path)
        if found:
            raise InputError(joined(found), path)
        options = StageOptions(model=model, mcmc=True if mcmc is None else mcmc)
        return cls(path, name, (folder / results).resolve(), runs, fit, options, need_ref, dask)

    # -- running --------------------------------------------------------------------------------
    def run(self, scheduler: str | None = None, client: Any = None, n_workers: int | None = None,
            threads_per_worker: int | None = None, progress: bool = True,
            dry_run: bool = False) -> BatchSummary | None:
        """Run every stage of every experiment that is not up to date, on Dask
        (:func:`fbtrack.batch.run_campaign`), and write the campaign table. ``client``: an
        existing ``distributed.Client``; ``scheduler``: an address; neither: a local
        cluster. Returns the :class:`~fbtrack.batch.BatchSummary` (None for ``dry_run``)."""
        from fbtrack.batch import run_campaign

        return run_campaign(self, scheduler=scheduler, client=client, n_workers=n_workers,
                            threads_per_worker=threads_per_worker, progress=progress,
                            dry_run=dry_run)

    @property
    def report_path(self) -> Path:
        """Where :meth:`report` writes the campaign page."""
        return self.folder / "campaign_report.html"

    def report(self, table: pd.DataFrame | None = None, force: bool = False) -> Path:
        """Write the campaign report: one self-contained HTML page of the cross-sample
        science, linking each experiment's report (:func:`fbtrack.campaign_report.
        make_campaign_report`; ``table``: the campaign table, default read now; a page made
        from the same inputs is kept unless ``force``). Returns its path."""
        from fbtrack.campaign_report import make_campaign_report

        return make_campaign_report(self, table, force=force)

    @property
    def table(self) -> pd.DataFrame:
        """The campaign table, read from the experiments' results now
        (:func:`campaign_table`)."""
        return campaign_table(self)

    def __repr__(self) -> str:
        return (f"Campaign({self.name!r}, {len(self.runs)} experiments in {len(self.days)} "
                f"days, fit={self.fit!r})")


# --------------------------------------------------------------------------------------------
# The campaign table
# --------------------------------------------------------------------------------------------

def _read_csv(path: Path) -> pd.DataFrame | None:
    return pd.read_csv(path) if path.is_file() else None


def _air_density(exp: Any) -> tuple[float, str]:
    """(kg/m^3, where it came from): the environment log's mean state, else standard air."""
    from fbtrack.physics import air_density

    if exp.environment_log is not None and exp.environment_log.is_file():
        from fbtrack.estimate.reference import air_state_from_log

        try:
            return air_density(*air_state_from_log(exp.environment_log)), "environment log"
        except FbtrackError:
            pass
    return air_density(*_STANDARD_AIR), "standard air (20 C, 101.325 kPa, 50 %)"


def drag_characteristic(v_T: float, rho: float, g: float = _G) -> float:
    """C_d A / m (m^2/kg) of a body falling at terminal velocity ``v_T`` (m/s) in air of
    density ``rho`` (kg/m^3): the drag balance m g = rho C_d A v_T^2 / 2."""
    return 2.0 * g / (rho * v_T ** 2) if v_T > 0 and math.isfinite(v_T) else float("nan")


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
        row |= {f"{p}_s": d.get(p) for p in PHASES}
        row |= {"total_s": d.get("total"), "n_reflaming": d.get("n_reflaming"),
                "glowing_start_s": d.get("glowing_start"),
                "burnout_start_s": d.get("burnout_start")}
    rho, source = _air_density(exp)
    row |= {"air_density": rho, "air_density_source": source}
    vt = _read_csv(lay.table("vt_by_phase"))
    if vt is not None:
        for _, r in vt.iterrows():
            p = r["phase"]
            row |= {f"v_T_{p}": r["v_T_median"], f"v_T_{p}_lo90": r["v_T_lo90"],
                    f"v_T_{p}_hi90": r["v_T_hi90"], f"dv_T_dt_{p}": r["slope"]}
            # C_d A / m falls as v_T rises: the interval's ends swap.
            row |= {f"CdA_m_{p}": drag_characteristic(r["v_T_median"], rho),
                    f"CdA_m_{p}_lo90": drag_characteristic(r["v_T_hi90"], rho),
                    f"CdA_m_{p}_hi90": drag_characteristic(r["v_T_lo90"], rho)}
    traj = _read_csv(lay.trajectory)
    if traj is not None and np.isfinite(traj["v_T"]).any():
        row |= {"v_T": float(np.nanmedian(traj["v_T"])),
                "v_T_lo90": float(np.nanmedian(traj["v_T_lo90"])),
                "v_T_hi90": float(np.nanmedian(traj["v_T_hi90"]))}
        row["CdA_m"] = drag_characteristic(row["v_T"], rho)
    return row | _fit_quality(lay)


def campaign_table(campaign: Campaign, failures: dict[str, str] | None = None) -> pd.DataFrame:
    """One row per experiment (the campaign's order): ``experiment, day, reference``, the
    sample (SI), phase durations (s), v_T per phase (m/s: median, 90 % interval, slope),
    ``CdA_m_<phase>`` (C_d A / m, m^2/kg, with its interval), the air density used (kg/m^3)
    and the fit's quality (model, frames, pixel noise and residual RMS per camera, outlier
    fraction, noise scales assumed); ``status`` (``ok`` / ``failed``) and ``error``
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
