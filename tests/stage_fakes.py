"""Cheap stand-ins for the pipeline's five stages, and the tiny twin experiment they run on.

The real stages take minutes (calibration, tracking, a JAX fit); what the pipeline and campaign
tests check is the runner around them: which stages run after an edit, what a failure leaves,
the locks and the manifests. Each fake reads the inputs its real stage reads (the real files of a
twin experiment, through the real readers where reading can fail: the fan log) and writes the
real stage's output files through ``fbtrack.io.atomic``, with content that is a function of
what it read. ``CALLS`` records each call as ``(experiment name, stage)``.

Used by tests/test_pipeline.py, tests/test_manifest.py and tests/test_batch.py (found like
tests/detect/detect_scenes.py, through pytest's rootdir on ``sys.path``).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import threading
from dataclasses import replace
from pathlib import Path

import pandas as pd
from distributed.diagnostics.plugin import WorkerPlugin

from fbtrack.config import load_experiment
from fbtrack.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text
from fbtrack.stages import STAGES

CALLS: list[tuple[str, str]] = []
_calls_lock = threading.Lock()
_template: dict[str, Path] = {}


def _record(name: str, stage: str) -> None:
    with _calls_lock:
        CALLS.append((name, stage))


def _h(*parts: bytes | str) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p.encode() if isinstance(p, str) else p)
    return h.hexdigest()[:16]


def _files(paths) -> str:
    return _h(*(Path(p).read_bytes() for p in paths))


def fake_calibrate(path, options, progress):
    exp = load_experiment(path)
    _record(exp.name, "calibrate")
    photos = [p for v in exp.board_images.values() for p in v]
    survey = [p for v in exp.survey_photos.values() for p in v]
    key = _files(photos + survey + list(exp.videos.values()))
    out = exp.results_dir / "calibration.json"
    atomic_write_text(out, json.dumps({"fake": True, "inputs": key,
                                       "board": exp.board.describe()}))
    for cam in exp.cameras:
        atomic_write_bytes(exp.results_dir / f"calibration_{cam}.png", f"png {key}".encode())
    return out


def fake_sync(path, options, progress):
    exp = load_experiment(path)
    _record(exp.name, "sync")
    key = _files(exp.videos.values())
    out = exp.results_dir / "sync.json"
    atomic_write_text(out, json.dumps({"fake": True, "videos": key,
                                       "settings": exp.section("sync")}))
    return out


def fake_detect(path, options, progress):
    exp = load_experiment(path)
    _record(exp.name, "detect")
    res = exp.results_dir
    sync = json.loads((res / "sync.json").read_text())
    cal = json.loads((res / "calibration.json").read_text())
    # The detector reads the sample's size, not its mass.
    size = exp.sample.size if exp.sample is not None else 0.0
    table = pd.DataFrame({"camera": ["front", "left", "top"], "frame": [0, 0, 0],
                          "time": [0.0, 0.0, 0.0], "u": [1.0, 2.0, 3.0],
                          "size": [size] * 3, "sync": [sync["videos"]] * 3,
                          "cal": [cal["inputs"]] * 3,
                          "settings": [json.dumps(exp.section("detect"))] * 3})
    with atomic_path(res / "detections.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    atomic_write_text(res / "detections.csv", table.to_csv(index=False))
    return res / "detections.csv"


def _fit_one(path, options, group: str = "") -> Path:
    from fbtrack.io.fanlog import read_fan_log

    exp = load_experiment(path)
    res = exp.results_dir
    det = pd.read_parquet(res / "detections.parquet")
    fan = read_fan_log(exp.fan_log)              # the real reader: a corrupt log fails here
    level = float(fan.settings.mean())
    v_T = 2.0 + level / 20.0 + 0.01 * len(exp.section("estimate"))
    traj = pd.DataFrame({"time": [0.0, 1 / 30, 2 / 30], "x": [0.0] * 3, "y": [0.0] * 3,
                         "z": [0.5] * 3, "v_T": [v_T] * 3, "v_T_lo90": [v_T - 0.2] * 3,
                         "v_T_hi90": [v_T + 0.2] * 3})
    atomic_write_text(res / "trajectory.csv", traj.to_csv(index=False))
    atomic_write_bytes(res / "posterior.nc", f"nc {v_T} {len(det)} {group}".encode())
    if options.mcmc:
        atomic_write_bytes(res / "chain.npz", b"chain")
    atomic_write_text(res / "calibration_refined.json", "{}")
    resid = pd.DataFrame({"frame": [0, 0], "time": [0.0, 0.0], "camera": ["front", "left"],
                          "du": [0.3, -0.4], "dv": [0.4, 0.3], "e": [1.0, 1.0],
                          "outlier": [False, False]})
    atomic_write_text(res / "residuals.csv", resid.to_csv(index=False))
    summary = {"model": options.model or "drag", "run": exp.name, "n_frames": 3,
               "noise_assumed": ["q_z"], "diagnostics": {"mcmc": options.mcmc},
               "globals": {"sigma_px_front": {"value": 0.5}}, "group": group}
    atomic_write_text(res / "fit_summary.json", json.dumps(summary))
    return res / "trajectory.csv"


def fake_fit(path, options, progress):
    _record(load_experiment(path).name, "fit")
    return _fit_one(path, options)


def fake_fit_group(paths, options, progress):
    names = [load_experiment(p).name for p in paths]
    _record("+".join(names), "fit-group")
    return [_fit_one(p, options, "+".join(names)) for p in paths]


def fake_report(path, options, progress):
    exp = load_experiment(path)
    _record(exp.name, "report")
    res = exp.results_dir
    traj = pd.read_csv(res / "trajectory.csv")
    min_phase = float(exp.section("analyse").get("min_phase_duration", 0.5))
    v = float(traj["v_T"].median())
    runs = pd.DataFrame({"run": [0, 1], "phase": ["flaming", "glowing"], "start": [0.0, 1.0],
                         "end": [1.0, 3.0], "duration": [1.0, 2.0], "n_frames": [30, 60],
                         "occurrence": [1, 1]})
    vt = pd.DataFrame({"phase": ["flaming", "glowing"], "n_frames": [30, 60],
                       "duration": [1.0, 2.0], "v_T_median": [v, v - 0.5],
                       "v_T_p05": [v - 0.3, v - 0.8], "v_T_p95": [v + 0.3, v - 0.2],
                       "v_T_lo90": [v - 0.2, v - 0.7], "v_T_hi90": [v + 0.2, v - 0.3],
                       "slope": [0.0, -0.04], "slope_se": [0.01, 0.01], "n_eff": [30, 60],
                       "slope_ref": [-0.041, -0.041], "slope_z": [4.1, 0.1]})
    atomic_write_text(res / "tables" / "phase_runs.csv", runs.to_csv(index=False))
    atomic_write_text(res / "tables" / "vt_by_phase.csv", vt.to_csv(index=False))
    mass = exp.sample.wet_mass if exp.sample is not None else 0.0
    atomic_write_bytes(res / "figures" / "v_T.png", f"png {v} {min_phase}".encode())
    out = res / "report.html"
    atomic_write_text(out, f"<html>{exp.name} v_T {v:.3f} mass {mass} {min_phase}</html>")
    return out


FAKES = {"calibrate": fake_calibrate, "sync": fake_sync, "detect": fake_detect,
         "fit": fake_fit, "report": fake_report}


def install(monkeypatch) -> list[tuple[str, str]]:
    """Swap every stage for its fake (for the test's duration); returns ``CALLS``, emptied."""
    for name, fake in FAKES.items():
        spec = replace(STAGES[name], run=fake)
        if name == "fit":
            spec = replace(spec, run_group=fake_fit_group)
        monkeypatch.setitem(STAGES, name, spec)
    CALLS.clear()
    return CALLS


def twin_template(tmp_path_factory) -> Path:
    """A tiny twin experiment (1 s, scale 0.15), rendered once per test session."""
    if "twin" not in _template:
        from fbtrack.synth.experiment import synthesize

        out = tmp_path_factory.mktemp("twin_template") / "twin"
        _template["twin"] = synthesize(out, preset="standard", seconds=1.0, scale=0.15, seed=3,
                                       progress=False)
    return _template["twin"]


def copy_twin(template: Path, dest: Path, name: str | None = None,
              reference: str | None = None) -> Path:
    """A copy of the twin at ``dest`` (its results left behind), optionally renamed
    (``[experiment] name``) and made a reference run (``reference``: the ``[reference]``
    table's body). Returns the folder."""
    shutil.copytree(template, dest, ignore=shutil.ignore_patterns("results"))
    toml = dest / "experiment.toml"
    text = toml.read_text()
    if name is not None:
        old = next(ln for ln in text.splitlines() if ln.startswith("name = "))
        text = text.replace(old, f'name = "{name}"', 1)
    if reference is not None:
        text += f"\n[reference]\n{reference}\n"
    toml.write_text(text)
    return dest


class FakesPlugin(WorkerPlugin):
    """A Dask worker plugin that swaps in the fakes in every worker process (new ones too, after
    a worker died), appending each call as ``experiment stage`` to the file ``log``; the first
    call of ``kill`` = (experiment, stage) kills its worker (``os._exit``) once ``marker`` is
    written, mid-stage: after the runner took the lock and marked the stage started."""

    def __init__(self, log: str, kill: tuple[str, str] | None = None,
                 marker: str | None = None) -> None:
        self.log, self.kill, self.marker = log, kill, marker

    def setup(self, worker=None) -> None:
        import os

        def wrap(stage, fake):
            def run(*args):
                names = ([load_experiment(p).name for p in args[0]] if stage == "fit-group"
                         else [load_experiment(args[0]).name])
                with open(self.log, "a") as fh:
                    fh.write(f"{'+'.join(names)} {stage}\n")
                if self.kill == ("+".join(names), stage) and not Path(self.marker).exists():
                    Path(self.marker).touch()
                    os._exit(1)
                return fake(*args)
            return run

        for name, fake in FAKES.items():
            spec = replace(STAGES[name], run=wrap(name, fake))
            if name == "fit":
                spec = replace(spec, run_group=wrap("fit-group", fake_fit_group))
            STAGES[name] = spec
