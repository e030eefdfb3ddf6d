"""``fbtrack run``: every stage of the pipeline in order, each resumable.

Each stage reads files and writes one file in ``results/`` (architecture.md), so a stage whose
output exists and is newer than its inputs is skipped: a killed run continues where it stopped,
and editing the experiment file re-runs what depends on it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fbtrack.config import Experiment, load_experiment

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Stage:
    """One pipeline stage: its name, its output file and the files it depends on."""

    name: str
    output: Callable[[Experiment], Path]
    inputs: Callable[[Experiment], list[Path]]
    run: Callable[[Path, bool], Path]


def _calibrate(path: Path, progress: bool) -> Path:
    from fbtrack.calibrate import calibrate_experiment

    return calibrate_experiment(path, progress=progress)


def _sync(path: Path, progress: bool) -> Path:
    from fbtrack.sync import sync_experiment

    return sync_experiment(path, progress=progress)


def _detect(path: Path, progress: bool) -> Path:
    from fbtrack.detect import detect_experiment

    return detect_experiment(path, progress=progress)


def _fit(path: Path, progress: bool) -> Path:
    from fbtrack.estimate import fit_experiment

    return fit_experiment(path, progress=progress)


def _report(path: Path, progress: bool) -> Path:
    from fbtrack.report import make_report

    return make_report(path)


def stages() -> list[Stage]:
    """The pipeline, in order."""
    res = lambda name: (lambda e: e.results_dir / name)  # noqa: E731
    board_inputs = lambda e: [e.path] + [p for v in e.board_images.values() for p in v]  # noqa: E731
    return [
        Stage("calibrate", res("calibration.json"), board_inputs, _calibrate),
        Stage("sync", res("sync.json"), lambda e: [e.path, *e.videos.values()], _sync),
        Stage("detect", res("detections.csv"),
              lambda e: [e.path, e.results_dir / "sync.json", e.results_dir / "calibration.json",
                         *e.videos.values()], _detect),
        Stage("fit", res("trajectory.csv"),
              lambda e: [e.path, e.results_dir / "detections.csv",
                         e.results_dir / "calibration.json"], _fit),
        Stage("report", res("report.html"),
              lambda e: [e.results_dir / "trajectory.csv"], _report),
    ]


def is_up_to_date(output: Path, inputs: list[Path]) -> bool:
    """Whether ``output`` exists and is newer than every existing input."""
    if not output.is_file():
        return False
    t = output.stat().st_mtime
    return all(t >= p.stat().st_mtime for p in inputs if p.exists())


def run_pipeline(experiment: str | Path, progress: bool = True, force: bool = False,
                 until: str | None = None) -> Path:
    """Run calibrate, sync, detect, fit and report on an experiment; returns the report path.

    Stages whose output is up to date are skipped unless ``force``; ``until`` stops after the
    named stage.
    """
    exp = load_experiment(experiment)
    last = exp.results_dir
    for stage in stages():
        out = stage.output(exp)
        if not force and is_up_to_date(out, stage.inputs(exp)):
            log.info("%s: up to date (%s)", stage.name, out)
        else:
            log.info("%s: running", stage.name)
            stage.run(exp.path, progress)
        last = out
        if stage.name == until:
            break
    return last
