"""A stage killed or failing at any write, a full disk, a read-only or misplaced ``results/``,
a second run on one experiment: every case redoes the stage or stops with a clear message, and
no later stage accepts a partial set.

Failures are injected at ``os.replace``, the commit of every atomic write (the stage's
``pending`` marker, each output, the manifest): alternately a full disk (``ENOSPC``) and a kill
(``KeyboardInterrupt``).
"""

from __future__ import annotations

import errno
import json
import os
import socket
import subprocess
import sys
from dataclasses import replace

import pytest
import stage_fakes
from stage_fakes import copy_twin

from fbtrack.cli import main
from fbtrack.io.atomic import OutputError, is_temporary
from fbtrack.io.manifest import read_manifest
from fbtrack.pipeline import StageError, run_experiment, run_stage
from fbtrack.stages import STAGES, ExperimentState, stage_status

DOWNSTREAM = {"calibrate": "detect", "sync": "detect", "detect": "fit", "fit": "report",
              "report": None}


@pytest.fixture(scope="session")
def template(tmp_path_factory):
    return stage_fakes.twin_template(tmp_path_factory)


@pytest.fixture
def calls(monkeypatch):
    return stage_fakes.install(monkeypatch)


@pytest.fixture
def done(template, tmp_path, calls):
    exp = copy_twin(template, tmp_path / "run")
    run_experiment(exp, progress=False)
    calls.clear()
    return exp


def _temporaries(folder):
    return [p for p in folder.rglob("*") if is_temporary(p)]


class _FailAt:
    """``os.replace`` that fails at its ``k``-th call (1-based) and counts every call."""

    def __init__(self, k: int | None):
        self.k, self.n, self.real = k, 0, os.replace

    def __call__(self, src, dst):
        self.n += 1
        if self.n == self.k:
            if self.k % 2:
                raise OSError(errno.ENOSPC, "No space left on device", str(dst))
            raise KeyboardInterrupt
        return self.real(src, dst)


def _count_writes(monkeypatch, exp, stage):
    counter = _FailAt(None)
    monkeypatch.setattr(os, "replace", counter)
    run_stage(exp, stage, progress=False)
    monkeypatch.setattr(os, "replace", counter.real)
    return counter.n


def _error(args, capsys):
    assert main(args) == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("stage", ["calibrate", "sync", "detect", "fit", "report"])
def test_a_failure_at_each_write_is_never_taken_for_a_finished_stage(done, calls, monkeypatch,
                                                                     capsys, stage):
    res = done / "results"
    n = _count_writes(monkeypatch, done, stage)
    # pending marker + every output file + the manifest
    n_outputs = len(read_manifest(res / "manifests" / f"{stage}.json").outputs)
    assert n == n_outputs + 2
    for k in range(1, n + 1):
        fail = _FailAt(k)
        monkeypatch.setattr(os, "replace", fail)
        with pytest.raises((OutputError, KeyboardInterrupt)) as exc:
            run_stage(done, stage, progress=False)
        monkeypatch.setattr(os, "replace", fail.real)
        if k % 2:
            assert "no space left on the device" in str(exc.value)
        assert _temporaries(done) == [], k
        state = ExperimentState(done)
        status = stage_status(state, stage)
        if k == 1 and status.state == "done":
            continue      # the pending marker could not be written: nothing was touched
        assert status.state == "pending", (k, status)
        assert not (res / "manifests" / f"{stage}.json").exists()
        after = DOWNSTREAM[stage]
        if after is not None:
            err = _error([after, str(done), "-q"], capsys)
            assert f"the {stage} stage did not finish" in err and "not a complete set" in err
            assert f"fbtrack {stage} " in err           # what to run
    # A later run redoes the stage (and what reads its outputs), and then all is done.
    calls.clear()
    outcomes = run_experiment(done, progress=False)
    ran = {o.stage for o in outcomes if o.action == "ran"}
    assert stage in ran and "did not finish" in next(o.reason for o in outcomes
                                                     if o.stage == stage)
    assert all(stage_status(ExperimentState(done), s).done for s in STAGES)


def test_report_refuses_a_fit_killed_after_its_first_file(done, monkeypatch, capsys):
    """The case of issue 16: fit killed after writing trajectory.csv (once the file that
    marked the stage done): report refuses, run refits."""
    res = done / "results"
    before = (res / "posterior.nc").read_bytes()
    stage_fakes.CALLS.clear()
    (done / "logs" / "fan.csv").write_text((done / "logs" / "fan.csv").read_text().replace(
        "32.7", "45.0"))
    fail = _FailAt(3)              # pending, trajectory.csv, then posterior.nc fails
    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OutputError):
        run_experiment(done, progress=False)
    monkeypatch.setattr(os, "replace", fail.real)
    assert (res / "trajectory.csv").is_file() and (res / "posterior.nc").read_bytes() == before
    err = _error(["report", str(done)], capsys)
    assert "the fit stage did not finish" in err and "fbtrack fit" in err
    assert "Traceback" not in err
    run_experiment(done, progress=False)
    assert (res / "posterior.nc").read_bytes() != before
    assert "v_T 4.250" in (res / "report.html").read_text()


def test_a_stage_on_out_of_date_inputs_is_refused(done, capsys):
    (done / "logs" / "fan.csv").write_text((done / "logs" / "fan.csv").read_text().replace(
        "32.7", "41.0"))
    err = _error(["report", str(done)], capsys)
    assert "the fit outputs are out of date (logs/fan.csv changed)" in err
    assert f"fbtrack run {done / 'experiment.toml'}" in err


def _readonly(monkeypatch, folder):
    """Make ``folder`` unwritable: by its mode, and (where the tests run as root, who may write
    anyway) by refusing the writes fbtrack makes there."""
    folder.chmod(0o555)
    probe = folder / ".probe"
    try:
        probe.touch()
        probe.unlink()
    except PermissionError:
        return
    real_open, real_mkdir = os.open, os.mkdir

    def refuse(path, *args, real, **kw):
        if str(os.fspath(path)).startswith(str(folder) + os.sep):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real(path, *args, **kw)

    monkeypatch.setattr(os, "open", lambda p, *a, **k: refuse(p, *a, real=real_open, **k))
    monkeypatch.setattr(os, "mkdir", lambda p, *a, **k: refuse(p, *a, real=real_mkdir, **k))


def test_read_only_results_is_a_clear_error_and_leaves_nothing(template, tmp_path, calls,
                                                                monkeypatch, capsys):
    exp = copy_twin(template, tmp_path / "ro")
    res = exp / "results"
    res.mkdir()
    _readonly(monkeypatch, res)
    try:
        err = _error(["run", str(exp), "-q"], capsys)
    finally:
        res.chmod(0o755)
    assert f"{res}: cannot write here: permission denied (is the folder read-only?)" in err
    assert list(res.iterdir()) == [] and calls == []


def test_results_being_a_file_is_a_clear_error(template, tmp_path, calls, capsys):
    exp = copy_twin(template, tmp_path / "file")
    (exp / "results").write_text("not a folder")
    err = _error(["run", str(exp), "-q"], capsys)
    assert f"{exp / 'results'}: is a file, not a folder" in err
    assert (exp / "results").read_text() == "not a folder" and calls == []
    assert _temporaries(exp) == []


def test_a_second_run_on_one_experiment_is_refused_naming_the_first(done, capsys):
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock = done / "results" / ".lock"
        lock.write_text(json.dumps({"pid": holder.pid, "host": socket.gethostname(),
                                    "started": "2026-03-02T12:00:00+00:00",
                                    "command": "fbtrack run x"}))
        err = _error(["run", str(done), "-q"], capsys)
        assert f"another fbtrack run (pid {holder.pid}) holds {lock}" in err
        assert "fbtrack run x" in err and lock.is_file()
    finally:
        holder.kill()
        holder.wait()
    # Its process gone, the lock is stale: the next run breaks it, runs, and removes its own.
    assert main(["run", str(done), "-q"]) == 0
    assert not lock.exists()


def test_detect_resume_scratch_is_kept_for_a_resume_and_dropped_after_an_edit(done, monkeypatch):
    """detect keeps finished chunks in results/.detect_chunks to resume a killed run; they
    belong to one set of inputs (issue 16: the chunks' own fingerprint lacked the sample size),
    so the runner drops them when what detect reads changed."""
    chunks = done / "results" / ".detect_chunks"
    seen = []

    def detect(path, options, progress, fail=False):
        seen.append(chunks.is_dir())
        chunks.mkdir(exist_ok=True)
        (chunks / "front.parquet").write_text("chunk")
        if fail:
            raise KeyboardInterrupt
        return stage_fakes.fake_detect(path, options, progress)

    spec = STAGES["detect"]
    monkeypatch.setitem(STAGES, "detect", replace(spec, run=lambda *a: detect(*a, fail=True)))
    with pytest.raises(KeyboardInterrupt):
        run_stage(done, "detect", progress=False)
    monkeypatch.setitem(STAGES, "detect", replace(spec, run=detect))
    run_experiment(done, progress=False)            # the same inputs: a resume
    sample = done / "sample.toml"
    sample.write_text(sample.read_text().replace("L = 10.000", "L = 12.0"))
    run_experiment(done, progress=False)            # the sample changed: start afresh
    assert seen == [False, True, False]


def test_a_stage_that_does_not_write_its_outputs_is_not_committed(done, monkeypatch):
    monkeypatch.setitem(STAGES, "sync", replace(STAGES["sync"], run=lambda *a: None))
    with pytest.raises(StageError, match="finished without writing sync.json"):
        run_stage(done, "sync", progress=False)
    assert stage_status(ExperimentState(done), "sync").state == "pending"
