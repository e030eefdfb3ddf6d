"""fbtrack.Experiment, the notebook API: results read back as the stages wrote them (known
numbers), the stage methods call the public stage functions of the commands, clear errors for
missing results, and a light ``import fbtrack``."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import fbtrack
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


def test_stage_methods_call_the_stage_functions(tmp_path, monkeypatch):
    """Each method reaches the public stage function of its command (README's pipeline table)
    with the experiment file and the method's options, and returns what it returned."""
    import fbtrack.calibrate
    import fbtrack.detect
    import fbtrack.estimate
    import fbtrack.pipeline
    import fbtrack.report
    import fbtrack.sync

    _experiment(tmp_path)
    calls: list[tuple] = []

    def fake(name):
        def record(*args, **kwargs):
            calls.append((name, args, kwargs))
            return tmp_path / "results" / f"{name}.out"
        return record

    targets = [(fbtrack.calibrate, "calibrate_experiment"), (fbtrack.sync, "sync_experiment"),
               (fbtrack.detect, "detect_experiment"), (fbtrack.estimate, "fit_experiment"),
               (fbtrack.report, "make_report"), (fbtrack.pipeline, "run_pipeline")]
    for module, name in targets:
        monkeypatch.setattr(module, name, fake(name))
    exp = fbtrack.Experiment.load(tmp_path)
    returned = [exp.calibrate(progress=False), exp.sync(), exp.detect(backend="kornia"),
                exp.fit(model="kinematic", mcmc=False, progress=False, gravity=(0, 0, -1)),
                exp.report(), exp.run(progress=False)]
    assert returned == [tmp_path / "results" / f"{n}.out" for _, n in targets]
    assert calls == [
        ("calibrate_experiment", (exp.path,), {"progress": False}),
        ("sync_experiment", (exp.path,), {"progress": True}),
        ("detect_experiment", (exp.path,), {"backend": "kornia", "progress": True}),
        ("fit_experiment", (exp.path,), {"model": "kinematic", "mcmc": False, "progress": False,
                                         "gravity": (0, 0, -1)}),
        ("make_report", (exp.path,), {}),
        ("run_pipeline", (exp.path,), {"progress": False}),
    ]


def test_importing_fbtrack_is_light():
    code = ("import sys, fbtrack\n"
            "light = not {'jax', 'numpy', 'pandas'} & set(sys.modules)\n"
            "fbtrack.Experiment, fbtrack.load_rig\n"
            "no_jax = 'jax' not in sys.modules\n"
            "import jax\n"
            "print(light, no_jax, jax.config.jax_enable_x64, fbtrack.__version__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "True", "False", fbtrack.__version__]
    assert "Experiment" in dir(fbtrack)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        fbtrack.nothing  # noqa: B018
