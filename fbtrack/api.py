"""The notebook face of fbtrack: one experiment, its stages as methods, its results as tables.

:class:`Experiment` mirrors the command line: ``exp.calibrate()`` runs what ``fbtrack calibrate
EXPERIMENT`` runs, through the same runner (:func:`fbtrack.pipeline.run_stage`: the experiment's
lock, the upstream check, the stage's manifest) and the same public stage function
(:func:`fbtrack.calibrate.calibrate_experiment`), and so on for ``sync``, ``detect``, ``fit``,
``report`` and ``run``. Each stage writes its files in the experiment's ``results/`` folder, as
the command does, so a notebook and a terminal can take turns on one experiment.

The results are properties read from those files at each access (a stage re-run from anywhere
shows at once): :attr:`~Experiment.detections` and :attr:`~Experiment.trajectory` (pandas
DataFrames), :attr:`~Experiment.posterior` (an xarray Dataset), :attr:`~Experiment.summary`
(a dict), :attr:`~Experiment.phases` (a DataFrame of combustion-phase runs). A result whose
file is missing raises :class:`fbtrack.errors.InputError` naming the file and the command (and
the method) that makes it.

Units are SI and positions are in the tunnel frame (docs/conventions.md); times are s since
insertion on the synchronised clock.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fbtrack.config import load_experiment
from fbtrack.errors import InputError

if TYPE_CHECKING:
    import pandas as pd
    import xarray as xr

    from fbtrack.config import Experiment as ExperimentFile
    from fbtrack.io.calibration import Calibration

__all__ = ["Experiment"]

#: Result files in ``results/``: attribute -> (file names, the first found is read, as the
#: report reads them; the command and the method that write them).
_MADE_BY = {
    "calibration": (("calibration.json",), "fbtrack calibrate", "calibrate"),
    "sync_info": (("sync.json",), "fbtrack sync", "sync"),
    "detections": (("detections.csv", "detections.parquet"), "fbtrack detect", "detect"),
    "trajectory": (("trajectory.csv",), "fbtrack fit", "fit"),
    "posterior": (("posterior.nc",), "fbtrack fit", "fit"),
    "summary": (("fit_summary.json",), "fbtrack fit", "fit"),
    "report_path": (("report.html",), "fbtrack report", "report"),
}


class Experiment:
    """One experiment (its ``experiment.toml`` and ``results/`` folder) for a notebook.

    Make one with :meth:`load`. The stage methods return the path of the file they wrote; the
    result properties read it back as pandas / xarray objects.
    """

    def __init__(self, config: ExperimentFile) -> None:
        self.config = config
        """The validated experiment file (:class:`fbtrack.config.Experiment`)."""

    @classmethod
    def load(cls, path: str | Path) -> Experiment:
        """Load and validate an experiment file, or the ``experiment.toml`` of a folder.

        Raises :class:`fbtrack.errors.InputError` naming the file and the key on a bad file.
        """
        return cls(load_experiment(path))

    # -- where things are ---------------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The experiment file (absolute)."""
        return self.config.path

    @property
    def name(self) -> str:
        """The experiment's name (``[experiment] name``)."""
        return self.config.name

    @property
    def folder(self) -> Path:
        """The folder of the experiment file; its paths are relative to it."""
        return self.config.folder

    @property
    def results_dir(self) -> Path:
        """``results/`` beside the experiment file, where every stage writes."""
        return self.config.results_dir

    def __repr__(self) -> str:
        done = [key for key, (names, _, _) in _MADE_BY.items()
                if any((self.results_dir / n).is_file() for n in names)]
        return f"Experiment({self.name!r}, {str(self.path)!r}, results: {done or 'none'})"

    def _result(self, key: str) -> Path:
        names, command, method = _MADE_BY[key]
        for name in names:
            if (self.results_dir / name).is_file():
                return self.results_dir / name
        raise InputError(f"missing {names[0]}: run '{command} {self.path}' (or "
                         f"Experiment.{method}()) first", self.results_dir / names[0])

    # -- the stages, through the runner the commands use ------------------------------------

    def _stage(self, stage: str, progress: bool, **options: Any) -> Path:
        """Run one stage as its command does: through :func:`fbtrack.pipeline.run_stage` (the
        experiment's lock, the check of the upstream outputs, the stage's manifest, so that
        ``fbtrack run`` sees the stage done), which calls the stage's public function."""
        from fbtrack.pipeline import run_stage
        from fbtrack.stages import StageOptions

        return run_stage(self.path, stage, options=StageOptions(**options),
                         progress=progress).result

    def calibrate(self, progress: bool = True) -> Path:
        """``fbtrack calibrate``: the cameras' intrinsics and surveyed poses; returns
        ``results/calibration.json`` (:func:`fbtrack.calibrate.calibrate_experiment`)."""
        return self._stage("calibrate", progress)

    def sync(self, progress: bool = True) -> Path:
        """``fbtrack sync``: each camera's frame offset and the insertion frame; returns
        ``results/sync.json`` (:func:`fbtrack.sync.sync_experiment`)."""
        return self._stage("sync", progress)

    def detect(self, backend: str = "opencv", progress: bool = True) -> Path:
        """``fbtrack detect``: the sample's 2D position and combustion phase per camera and
        frame; returns ``results/detections.csv`` (:func:`fbtrack.detect.detect_experiment`).

        ``backend``: ``"opencv"`` or ``"kornia"`` (the ``gpu`` extra).
        """
        return self._stage("detect", progress, backend=backend)

    def fit(self, model: str = "drag", mcmc: bool = True, progress: bool = True,
            **overrides: Any) -> Path:
        """``fbtrack fit``: the 3D path, velocities and terminal velocity with their intervals;
        returns ``results/trajectory.csv`` (:func:`fbtrack.estimate.fit_experiment`).

        ``model``: ``"drag"``, ``"kinematic"`` or ``"ballistic"``; ``mcmc=False``: Laplace
        intervals only (faster, as ``--no-mcmc``); ``overrides``: ``[estimate]`` settings over the
        experiment file's (``gravity``, ``time_unit``, ``duplicates``, ...).
        """
        return self._stage("fit", progress, model=model, mcmc=mcmc,
                           fit_overrides=tuple(sorted(overrides.items())))

    def report(self, progress: bool = True) -> Path:
        """``fbtrack report``: tables, figures and ``results/report.html``; returns the page's
        path (:func:`fbtrack.report.make_report`)."""
        return self._stage("report", progress)

    def run(self, progress: bool = True, force: bool = False, until: str | None = None) -> Path:
        """``fbtrack run``: every stage in order, each skipped while its outputs are up to date
        (unless ``force``), stopping after ``until`` if given; returns the last stage's output
        (:func:`fbtrack.pipeline.run_experiment`)."""
        from fbtrack.pipeline import run_experiment

        outcomes = run_experiment(self.path, progress=progress, force=force, until=until)
        return outcomes[-1].result

    # -- the results, read from results/ ------------------------------------------------------

    @property
    def calibration(self) -> Calibration:
        """The calibrated cameras with their pose covariances (``results/calibration.json``,
        :class:`fbtrack.io.calibration.Calibration`)."""
        from fbtrack.io.calibration import read_calibration

        return read_calibration(self._result("calibration"))

    @property
    def sync_info(self) -> dict[str, Any]:
        """``results/sync.json`` as a dict: per camera the insertion frame, frame counts and
        dropped or repeated frames (docs/formats.md)."""
        return _read_json(self._result("sync_info"))

    @property
    def detections(self) -> pd.DataFrame:
        """One row per camera and frame (``results/detections.csv`` or ``.parquet``): ``camera,
        frame, time`` (s), ``u, v`` (px, undistorted) and ``u_raw, v_raw`` (px, the image as
        recorded), NaN where the sample is not seen, the box, ``quality``, ``phase`` and the
        classifier's scores (docs/formats.md)."""
        from fbtrack.io.tables import read_table

        return read_table(self._result("detections"), columns=["camera", "time"])

    @property
    def trajectory(self) -> pd.DataFrame:
        """One row per frame (``results/trajectory.csv``): ``time`` (s) and, for ``x, y, z``
        (m), ``vx, vy, vz, speed, v_T, air_speed`` (m/s), the posterior median and its 90 % and
        95 % bounds (``<name>_lo90``, ``_hi90``, ``_lo95``, ``_hi95``)."""
        from fbtrack.io.results import read_trajectory

        return read_trajectory(self._result("trajectory"))

    @property
    def posterior(self) -> xr.Dataset:
        """The CF trajectory posterior (``results/posterior.nc``) in memory: dimensions
        ``trajectory`` (1) and ``obs`` (T), the per-frame quantities with their bounds, and the
        global parameters along ``parameter`` (``parameter_value``, ``parameter_q025`` ...)."""
        import xarray as xr

        from fbtrack.io.results import netcdf_engine

        path = self._result("posterior")
        try:
            with xr.open_dataset(path, engine=netcdf_engine()) as ds:
                return ds.load()  # in memory, the file closed (a re-fit can replace it)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read the posterior: {exc}", path) from None

    @property
    def summary(self) -> dict[str, Any]:
        """``results/fit_summary.json`` as a dict: the model, the global parameters' posterior
        (``globals``), which noise scales were estimated or assumed, diagnostics, notes and
        timings (docs/formats.md)."""
        return _read_json(self._result("summary"))

    @property
    def phases(self) -> pd.DataFrame:
        """Runs of one combustion phase from the detections, as the report's
        ``tables/phase_runs.csv``: ``run, phase, start, end, duration`` (s), ``n_frames``,
        ``occurrence``; runs shorter than ``[analyse] min_phase_duration`` (default 0.5 s) are
        merged into a neighbour (:func:`fbtrack.analysis.phases.phase_runs`); each run's
        bounds beside (:func:`fbtrack.analysis.phases.bounded_phase_runs`)."""
        from fbtrack.analysis.phases import bounded_phase_runs
        from fbtrack.analysis.settings import AnalyseSettings

        min_phase = AnalyseSettings.from_table(self.config.section("analyse"),
                                               self.config.path).min_phase_duration
        return bounded_phase_runs(self.detections, min_phase,
                                  self.config.section("detect").get("phase"), self.config.path)

    @property
    def report_path(self) -> Path:
        """``results/report.html`` (made by :meth:`report`)."""
        return self._result("report_path")


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read JSON: {exc}", path) from None
