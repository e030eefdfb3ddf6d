"""``fbtrack run``: after an edit of any input, exactly the stages that read it (and those whose
inputs then changed in content) are redone; nothing else, and nothing for a touched file.

The stages are cheap fakes (tests/stage_fakes.py) on a real twin experiment folder, so what is
tested is the runner: input discovery from the experiment file, content fingerprints, manifests.
"""

from __future__ import annotations

import json
import os
import time

import pytest
import stage_fakes
from stage_fakes import copy_twin

from fbtrack.cli import main
from fbtrack.io.manifest import read_manifest
from fbtrack.pipeline import run_experiment, run_stage
from fbtrack.stages import ExperimentState, StageOptions, stage_status

ALL = {"calibrate", "sync", "detect", "fit", "report"}


@pytest.fixture(scope="session")
def template(tmp_path_factory):
    return stage_fakes.twin_template(tmp_path_factory)


@pytest.fixture
def calls(monkeypatch):
    return stage_fakes.install(monkeypatch)


@pytest.fixture
def done(template, tmp_path, calls):
    """A copy of the twin with every stage run (and the calls forgotten)."""
    exp = copy_twin(template, tmp_path / "run")
    outcomes = run_experiment(exp, progress=False)
    assert [o.action for o in outcomes] == ["ran"] * 5
    calls.clear()
    return exp


def _stages(calls) -> set[str]:
    return {stage for _, stage in calls}


def test_second_run_and_touched_files_redo_nothing(done, calls):
    outcomes = run_experiment(done, progress=False)
    assert [o.action for o in outcomes] == ["up to date"] * 5 and calls == []
    # New times, same content: file times play no part.
    later = time.time() + 100
    for p in done.rglob("*"):
        if p.is_file() and "results" not in p.parts:
            os.utime(p, (later, later))
    assert [o.action for o in run_experiment(done, progress=False)] == ["up to date"] * 5
    assert calls == []
    # Each manifest names the stage's outputs and what it read.
    m = read_manifest(done / "results" / "manifests" / "fit.json")
    assert set(m.outputs) == {"trajectory.csv", "posterior.nc", "fit_summary.json",
                              "residuals.csv", "calibration_refined.json", "chain.npz"}
    assert m.inputs["logs/fan.csv"]["role"] == "fan log"
    assert m.inputs["results/detections.parquet"]["role"] == "detect output"
    cal = read_manifest(done / "results" / "manifests" / "calibrate.json")
    assert {v["role"] for v in cal.inputs.values()} >= {
        "board photo front", "survey photo top", "rig model", "video left"}
    assert sum(v["role"].startswith("board photo") for v in cal.inputs.values()) == 45


def _replace(path, old, new):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def _append(path, text):
    with open(path, "a") as fh:
        fh.write(text)


EDITS = {
    # the fan log is read by the fit and the report
    "fan log": (lambda e: _replace(e / "logs" / "fan.csv", "32.7", "40.0"),
                {"fit", "report"}, "logs/fan.csv changed"),
    # the sample's mass: the detector reads its size only, so its detections come out the same
    # and the fit is not redone; the report's sample table changes
    "sample mass": (lambda e: _replace(e / "sample.toml", "wet_mass = 9.000", "wet_mass = 9.5"),
                    {"detect", "report"}, "sample.toml changed"),
    "sample size": (lambda e: _replace(e / "sample.toml", "L = 10.000", "L = 11.0"),
                    {"detect", "fit", "report"}, "sample.toml changed"),
    "survey photo": (lambda e: _append(e / "calibration" / "survey" / "left.png", "x"),
                     {"calibrate", "detect", "fit", "report"},
                     "calibration/survey/left.png changed"),
    "board photo removed": (lambda e: (e / "calibration" / "top" / "top_board_03.png").unlink(),
                            {"calibrate", "detect", "fit", "report"},
                            "calibration/top/top_board_03.png no longer read"),
    # the rig is read by calibrate and detect; their fakes' outputs do not change with it
    "rig model": (lambda e: _append(e / "models" / "rig.toml", "# moved\n"),
                  {"calibrate", "detect"}, "models/rig.toml changed"),
    "tunnel model": (lambda e: _append(e / "models" / "tunnel.toml", "# new air\n"),
                     {"detect", "fit", "report"}, "models/tunnel.toml changed"),
    "video": (lambda e: _append(e / "videos" / "top.mp4", "\0"), ALL, "videos/top.mp4 changed"),
    "[analyse] setting": (lambda e: _append(e / "experiment.toml",
                                            "\n[analyse]\nmin_phase_duration = 0.7\n"),
                          {"report"}, "settings changed: analyse"),
    "[estimate] setting": (lambda e: _append(e / "experiment.toml", "\n[estimate]\nseed = 4\n"),
                           {"fit", "report"}, "settings changed: estimate"),
    "[sync] setting": (lambda e: _append(e / "experiment.toml", "\n[sync]\nmin_drop = 0.3\n"),
                       {"sync", "detect", "fit", "report"}, "settings changed: sync"),
}


@pytest.mark.parametrize("what", list(EDITS))
def test_an_edit_redoes_exactly_the_stages_that_read_it(done, calls, what):
    edit, expected, why = EDITS[what]
    edit(done)
    outcomes = run_experiment(done, progress=False)
    assert _stages(calls) == expected, outcomes
    first = next(o for o in outcomes if o.action == "ran")
    assert why in first.reason
    assert {o.stage for o in outcomes if o.action == "ran"} == expected
    calls.clear()
    assert [o.action for o in run_experiment(done, progress=False)] == ["up to date"] * 5
    assert calls == []


def test_an_altered_or_removed_output_redoes_its_stage(done, calls):
    (done / "results" / "sync.json").write_text("{}")
    (done / "results" / "figures" / "v_T.png").unlink()
    outcomes = run_experiment(done, progress=False)
    assert _stages(calls) == {"sync", "report"}
    reasons = {o.stage: o.reason for o in outcomes}
    assert "sync.json changed since the stage wrote it" in reasons["sync"]
    assert "figures/v_T.png is missing" in reasons["report"]


def test_a_fit_made_another_way_is_kept_and_its_leftovers_removed(done, calls):
    """``fbtrack fit --model kinematic --no-mcmc`` then ``fbtrack run``: the fit is up to date
    as it was made (run does not refit with its defaults); chain.npz of the earlier MCMC fit is
    not part of the new fit's set and is removed."""
    res = done / "results"
    assert (res / "chain.npz").is_file()
    assert main(["fit", str(done), "--model", "kinematic", "--no-mcmc", "-q"]) == 0
    assert not (res / "chain.npz").exists()
    m = read_manifest(res / "manifests" / "fit.json")
    assert "chain.npz" not in m.outputs and m.settings["model"] == "kinematic"
    calls.clear()
    outcomes = run_experiment(done, progress=False)
    assert _stages(calls) == {"report"}
    assert {o.stage: o.action for o in outcomes}["fit"] == "up to date"
    # A campaign asks for its own options: the same fit is out of date for the drag model.
    st = stage_status(ExperimentState(done), "fit", options=StageOptions())
    assert st.state == "stale" and "settings changed: mcmc, model" in st.describe()


def test_every_stage_command_commits_its_manifest(template, tmp_path, calls, capsys):
    exp = copy_twin(template, tmp_path / "cli")
    for stage in ("calibrate", "sync", "detect", "fit", "report"):
        assert main([stage, str(exp), "-q"]) == 0, capsys.readouterr().err
        assert read_manifest(exp / "results" / "manifests" / f"{stage}.json") is not None
    assert [o.action for o in run_experiment(exp, progress=False)] == ["up to date"] * 5
    # `run` says what it did on stderr and prints the report's path.
    _append(exp / "logs" / "fan.csv", "")          # no change
    capsys.readouterr()
    assert main(["run", str(exp), "-q"]) == 0
    out, err = capsys.readouterr()
    assert out.strip().endswith("report.html") and "fbtrack run: fit: up to date" in err
    # A direct stage command always runs (the user asked for it) and recommits.
    calls.clear()
    out = run_stage(exp, "sync", progress=False)
    assert out.action == "ran" and calls == [("twin", "sync")]


def test_fit_together_commits_each_runs_fit_and_a_lone_run_refits_alone(template, tmp_path,
                                                                        calls):
    a = copy_twin(template, tmp_path / "a", name="a")
    b = copy_twin(template, tmp_path / "b", name="b", reference="v_T = 4.2\nv_T_sd = 0.1")
    for e in (a, b):
        run_experiment(e, until="detect", progress=False)
    calls.clear()
    assert main(["fit", str(a), str(b), "--no-mcmc", "-q"]) == 0
    assert calls == [("a+b", "fit-group")]
    m = read_manifest(a / "results" / "manifests" / "fit.json")
    assert m.group == [str(a / "experiment.toml"), str(b / "experiment.toml")]
    assert "b: logs/fan.csv" in m.inputs
    # `run` on one of them keeps the day's fit while nothing of either run changed ...
    calls.clear()
    run_experiment(a, progress=False)
    assert _stages(calls) == {"report"}
    # ... and an edit of the other run's fan log makes it out of date.
    _replace(b / "logs" / "fan.csv", "32.7", "33.0")
    st = stage_status(ExperimentState(a), "fit")
    assert st.state == "stale" and "b: logs/fan.csv changed" in st.describe()
    assert "different names" in _error(capsys=None, args=["fit", str(a), str(a)])


def _error(capsys, args):
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(args) == 2
    return err.getvalue()


def test_manifest_json_is_readable(done):
    data = json.loads((done / "results" / "manifests" / "report.json").read_text())
    assert data["stage"] == "report" and data["format"] == 1
    assert "tables/vt_by_phase.csv" in data["outputs"]
    assert data["inputs"]["truth/frames.csv"]["role"] == "truth"
