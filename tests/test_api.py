"""fbtrack.Experiment, the notebook API: results read back as the stages wrote them (known
numbers), the stage methods run what the commands run, clear errors for missing results, and a
light ``import fbtrack``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

import fbtrack
import fbtrack.cli
from fbtrack.errors import InputError
from fbtrack.io.calibration import Calibration, write_calibration
from fbtrack.io.results import write_trajectory
from fbtrack.models import load_rig

FPS = 30.0


def _experiment(folder, min_phase: float | None = None):
    folder.mkdir(parents=True, exist_ok=True)
    lines = ["[experiment]", 'name = "api-test"']
    if min_phase is not None:
        lines += ["[analyse]", f"min_phase_duration = {min_phase}"]
    (folder / "experiment.toml").write_text("\n".join(lines) + "\n")
    return folder / "experiment.toml"


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """An experiment folder as the stages leave it, from a known flight and known phases."""
    folder = tmp_path_factory.mktemp("api") / "run"
    path = _experiment(folder, min_phase=0.3)
    res = folder / "results"
    t = np.arange(0, 6, 1 / FPS)                      # 180 frames
    x, z = 0.1 * np.sin(t), 1.0 + 0.05 * t
    quant = {n: {"median": v, "lo90": v - 0.01, "hi90": v + 0.01, "lo95": v - 0.02,
                 "hi95": v + 0.02}
             for n, v in (("x", x), ("y", 0 * t), ("z", z), ("v_T", 4.0 - 0.1 * t))}
    write_trajectory(res, t, quant, {"fan_offset": {"median": 0.25, "q025": 0.2, "q975": 0.3}},
                     {"model": "drag"})
    # Phases: flaming to 2 s, one 0.1 s glowing flicker (merged away: shorter than 0.3 s),
    # flaming to 3 s, then glowing; labelled on the top camera (the one the report prefers).
    phase = np.where(t < 3, "flaming", "glowing").astype(object)
    phase[(t >= 2) & (t < 2.1)] = "glowing"
    det = pd.concat([pd.DataFrame({"camera": cam, "frame": np.arange(len(t)), "time": t,
                                   "u": 100.0 + k, "v": 200.0, "phase": phase})
                     for k, cam in enumerate(("front", "left", "top"))], ignore_index=True)
    det.to_csv(res / "detections.csv", index=False)
    summary = {"model": "drag", "globals": {"fan_offset": {"median": 0.25}}, "notes": ["n1"]}
    (res / "fit_summary.json").write_text(json.dumps(summary))
    (res / "sync.json").write_text(json.dumps({"fps": FPS, "cameras": {}}))
    write_calibration(Calibration.from_rig(load_rig()), res / "calibration.json")
    return fbtrack.Experiment.load(path), t, x, z


def test_results_read_back_as_written(fitted):
    exp, t, x, z = fitted
    assert exp.name == "api-test" and exp.results_dir == exp.path.parent / "results"
    traj = exp.trajectory
    assert isinstance(traj, pd.DataFrame) and len(traj) == 180
    np.testing.assert_allclose(traj["x"], x)
    np.testing.assert_allclose(traj["v_T_hi90"], 4.01 - 0.1 * t)
    assert traj["vx"].isna().all()                   # not estimated: NaN, column still there
    post = exp.posterior
    assert dict(post.sizes) == {"trajectory": 1, "obs": 180, "parameter": 1}
    np.testing.assert_allclose(post["z"].values[0], z)
    np.testing.assert_allclose(post["z_lo95"].values[0], z - 0.02)
    assert post["parameter"].values.tolist() == ["fan_offset"]
    assert float(post["parameter_q975"][0]) == pytest.approx(0.3)
    assert exp.summary["globals"]["fan_offset"]["median"] == 0.25
    assert exp.sync_info["fps"] == FPS
    assert exp.calibration.names == ("front", "left", "top")
    det = exp.detections
    assert len(det) == 540 and sorted(det["camera"].unique()) == ["front", "left", "top"]
    assert "Experiment('api-test'" in repr(exp) and "posterior" in repr(exp)


def test_phases_are_the_reports_runs(fitted):
    exp = fitted[0]
    runs = exp.phases
    # The 0.1 s flicker is merged ([analyse] min_phase_duration = 0.3 s): two runs.
    assert runs["phase"].tolist() == ["flaming", "glowing"]
    np.testing.assert_allclose(runs["start"], [0.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(runs["duration"], [3.0, 3.0], atol=1e-9)
    assert runs["n_frames"].tolist() == [90, 90]


def test_phases_keep_a_flicker_longer_than_the_setting(tmp_path, fitted):
    exp = fitted[0]
    path = _experiment(tmp_path / "e", min_phase=0.05)
    (tmp_path / "e" / "results").mkdir()
    exp.detections.to_csv(tmp_path / "e" / "results" / "detections.csv", index=False)
    runs = fbtrack.Experiment.load(path).phases
    assert runs["phase"].tolist() == ["flaming", "glowing", "flaming", "glowing"]
    np.testing.assert_allclose(runs["duration"], [2.0, 0.1, 0.9, 3.0], atol=1e-9)


@pytest.mark.parametrize(("prop", "file", "command"), [
    ("calibration", "calibration.json", "fbtrack calibrate"),
    ("sync_info", "sync.json", "fbtrack sync"),
    ("detections", "detections.csv", "fbtrack detect"),
    ("phases", "detections.csv", "fbtrack detect"),
    ("trajectory", "trajectory.csv", "fbtrack fit"),
    ("posterior", "posterior.nc", "fbtrack fit"),
    ("summary", "fit_summary.json", "fbtrack fit"),
    ("report_path", "report.html", "fbtrack report"),
])
def test_a_missing_result_names_its_file_and_command(tmp_path, prop, file, command):
    path = _experiment(tmp_path)
    exp = fbtrack.Experiment.load(tmp_path)
    with pytest.raises(InputError) as err:
        getattr(exp, prop)
    assert err.value.path == tmp_path / "results" / file
    assert f"missing {file}: run '{command} {path}'" in str(err.value)


def test_bad_files_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        fbtrack.Experiment.load(tmp_path / "nowhere.toml")
    _experiment(tmp_path)
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "fit_summary.json").write_text("{not json")
    (tmp_path / "results" / "posterior.nc").write_text("not netcdf")
    exp = fbtrack.Experiment.load(tmp_path)
    with pytest.raises(InputError, match="cannot read JSON") as err:
        _ = exp.summary
    assert err.value.path.name == "fit_summary.json"
    with pytest.raises(InputError, match="cannot read the posterior"):
        _ = exp.posterior


def test_stage_methods_run_what_the_commands_run(tmp_path, monkeypatch):
    """Each method reaches the runner the command uses (fbtrack.pipeline.run_stage, or
    run_experiment for ``run``) with the same stage and options, and returns its result."""
    import fbtrack.pipeline
    from fbtrack.stages import StageOptions

    path = _experiment(tmp_path)
    calls: list[tuple] = []
    out = tmp_path / "results" / "out.file"

    def run_stage(experiment, stage, *, options=None, force=True, progress=True):
        calls.append((Path(experiment).resolve(), stage, options, progress))
        return SimpleNamespace(result=out)

    def run_experiment(experiment, *, options=None, force=False, until=None, progress=True,
                       on_stage=None):
        calls.append((Path(experiment).resolve(), "run", force, until, progress))
        return [SimpleNamespace(result=out, line=lambda: "report: ran")]

    monkeypatch.setattr(fbtrack.pipeline, "run_stage", run_stage)
    monkeypatch.setattr(fbtrack.pipeline, "run_experiment", run_experiment)
    exp = fbtrack.Experiment.load(tmp_path)
    returned = [exp.calibrate(progress=False), exp.sync(progress=False),
                exp.detect(backend="kornia", progress=False),
                exp.fit(model="kinematic", mcmc=False, progress=False, gravity=(0.0, 0.0, -1.0),
                        time_unit="ms"),
                exp.report(progress=False), exp.run(progress=False, force=True, until="fit")]
    assert returned == [out] * 6
    from_api, calls[:] = list(calls), []
    commands = [["calibrate"], ["sync"], ["detect", "--backend", "kornia"],
                ["fit", "--model", "kinematic", "--no-mcmc", "--gravity", "0,0,-1",
                 "--time-unit", "ms"], ["report"], ["run", "--force", "--until", "fit"]]
    for argv in commands:
        assert fbtrack.cli.main([argv[0], str(path), *argv[1:], "-q"]) == 0, argv
    assert calls == from_api
    assert from_api[3][2] == StageOptions(model="kinematic", mcmc=False, fit_overrides=(
        ("gravity", (0.0, 0.0, -1.0)), ("time_unit", "ms")))
    assert [c[1] for c in from_api] == ["calibrate", "sync", "detect", "fit", "report", "run"]


def test_importing_fbtrack_is_light():
    """``import fbtrack`` and its notebook face load no numpy, pandas or jax, so nothing can
    switch on jax's x64 mode at import (estimation enables it at its entry points)."""
    code = ("import os, sys, fbtrack\n"
            "light = not {'jax', 'numpy', 'pandas'} & set(sys.modules)\n"
            "fbtrack.Experiment, fbtrack.load_rig\n"
            "print(light, 'jax' not in sys.modules, 'JAX_ENABLE_X64' not in os.environ,\n"
            "      fbtrack.__version__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "True", "True", fbtrack.__version__]
    assert "Experiment" in dir(fbtrack)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        _ = fbtrack.nothing
