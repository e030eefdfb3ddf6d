"""The campaign file: its experiments by day, checked, and how they are fitted.

What every campaign stage reads (:mod:`fbtrack.batch` plans and runs it, :mod:`fbtrack.
campaign_table` collects its table, :mod:`fbtrack.campaign_report` draws its page); the user's
object, with ``run()``, ``report()`` and ``table``, is :class:`fbtrack.campaign.Campaign`, a
:class:`CampaignFile` that sits above them. The file's format: :mod:`fbtrack.campaign` and
docs/campaigns.md.
"""

from __future__ import annotations

import glob
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

from fbtrack.errors import FbtrackError, InputError
from fbtrack.models import read_toml
from fbtrack.schema import VALUE, joined, problems
from fbtrack.stages import StageOptions

__all__ = ["CAMPAIGN_FILE", "CampaignFile", "CampaignRun", "DaskSettings", "FIT_MODES"]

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


class CampaignFile:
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
    def load(cls, path: str | Path) -> Self:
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


    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.name!r}, {len(self.runs)} experiments in "
                f"{len(self.days)} days, fit={self.fit!r})")
