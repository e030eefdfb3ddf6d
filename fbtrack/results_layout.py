"""The one object that names every file in an experiment's ``results/`` folder.

Each pipeline stage writes a fixed set of files there (architecture.md, docs/formats.md); this
module is where their names live, and which stage owns which file, so that the pipeline's
manifests (:mod:`fbtrack.stages`), the report and the campaign table agree on them::

    results/
      calibration.json, calibration_<camera>.png          calibrate
      sync.json                                            sync
      detections.csv, detections.parquet                   detect  (.detect_chunks/: resume scratch)
      trajectory.csv, posterior.nc, fit_summary.json,      fit
      residuals.csv, calibration_refined.json, chain.npz
      report.html, figures/*, tables/*                     report
      manifests/<stage>.json                               a stage's committed output set
      manifests/<stage>.pending.json                       a stage that started and did not finish
      .lock                                                the experiment's lock (pid, host)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

__all__ = ["STAGE_NAMES", "ResultsLayout", "StageFiles"]

#: The pipeline's stages, in order.
STAGE_NAMES = ("calibrate", "sync", "detect", "fit", "report")


@dataclass(frozen=True)
class StageFiles:
    """The files one stage writes: ``required`` (the stage failed if one is missing),
    ``optional`` (written in some configurations, e.g. ``chain.npz`` only with MCMC),
    ``folders`` (every file below them is an output, e.g. ``figures/``) and ``scratch``
    (working files a stage keeps between runs to resume, not outputs)."""

    required: tuple[Path, ...]
    optional: tuple[Path, ...] = ()
    folders: tuple[Path, ...] = ()
    scratch: tuple[Path, ...] = ()


@dataclass(frozen=True)
class ResultsLayout:
    """Paths of every file in one experiment's results folder ``root``."""

    root: Path

    # -- calibrate ------------------------------------------------------------------------------
    @property
    def calibration(self) -> Path:
        return self.root / "calibration.json"

    def calibration_plot(self, camera: str) -> Path:
        return self.root / f"calibration_{camera}.png"

    # -- sync -----------------------------------------------------------------------------------
    @property
    def sync(self) -> Path:
        return self.root / "sync.json"

    # -- detect ---------------------------------------------------------------------------------
    @property
    def detections_csv(self) -> Path:
        return self.root / "detections.csv"

    @property
    def detections_parquet(self) -> Path:
        return self.root / "detections.parquet"

    @property
    def detect_chunks(self) -> Path:
        return self.root / ".detect_chunks"

    # -- fit ------------------------------------------------------------------------------------
    @property
    def trajectory(self) -> Path:
        return self.root / "trajectory.csv"

    @property
    def posterior(self) -> Path:
        return self.root / "posterior.nc"

    @property
    def fit_summary(self) -> Path:
        return self.root / "fit_summary.json"

    @property
    def residuals(self) -> Path:
        return self.root / "residuals.csv"

    @property
    def calibration_refined(self) -> Path:
        return self.root / "calibration_refined.json"

    @property
    def chain(self) -> Path:
        return self.root / "chain.npz"

    # -- report ---------------------------------------------------------------------------------
    @property
    def report(self) -> Path:
        return self.root / "report.html"

    @property
    def figures(self) -> Path:
        return self.root / "figures"

    @property
    def tables(self) -> Path:
        return self.root / "tables"

    def table(self, name: str) -> Path:
        """A report table, e.g. ``table("vt_by_phase")`` -> ``tables/vt_by_phase.csv``."""
        return self.tables / f"{name}.csv"

    # -- bookkeeping ----------------------------------------------------------------------------
    @property
    def manifests(self) -> Path:
        return self.root / "manifests"

    def manifest(self, stage: str) -> Path:
        """The committed record of ``stage``'s outputs (written last)."""
        return self.manifests / f"{stage}.json"

    def pending(self, stage: str) -> Path:
        """The marker of a ``stage`` run that started and has not committed."""
        return self.manifests / f"{stage}.pending.json"

    @property
    def lock(self) -> Path:
        return self.root / ".lock"

    # -- what each stage writes -----------------------------------------------------------------
    def stage_files(self, stage: str, cameras: tuple[str, ...] = ()) -> StageFiles:
        """The files ``stage`` writes (see :class:`StageFiles`); ``cameras`` name the
        per-camera files (calibrate's plots)."""
        if stage == "calibrate":
            return StageFiles((self.calibration,),
                              tuple(self.calibration_plot(c) for c in cameras))
        if stage == "sync":
            return StageFiles((self.sync,))
        if stage == "detect":
            return StageFiles((self.detections_csv, self.detections_parquet),
                              scratch=(self.detect_chunks,))
        if stage == "fit":
            return StageFiles((self.trajectory, self.posterior, self.fit_summary,
                               self.residuals, self.calibration_refined), (self.chain,))
        if stage == "report":
            return StageFiles((self.report,), folders=(self.figures, self.tables))
        raise KeyError(f"unknown stage {stage!r} (stages: {', '.join(STAGE_NAMES)})")

    def relative(self, path: Path) -> str:
        """``path`` as written in manifests: relative to the results folder, with ``/``."""
        return Path(path).relative_to(self.root).as_posix()
