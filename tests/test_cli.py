"""The command line: bad input gives one clear line, exit code 2, and leaves nothing behind."""

import subprocess
import sys

import pytest

from fbtrack.cli import build_parser, main


def test_every_stage_has_a_subcommand():
    sub = build_parser()._subparsers._group_actions[0].choices  # noqa: SLF001
    assert set(sub) >= {"synth", "demo", "calibrate", "sync", "detect", "fit", "report", "run"}


@pytest.mark.parametrize("args, fragment", [
    (["--preset", "wild"], "unknown preset 'wild'"),
    (["--seconds", "-3"], "--seconds must be a positive duration"),
    (["--scale", "3"], "--scale must be in"),
    (["--repeated-frames", "-1"], "repeated_frames must be >= 0"),
    (["--seconds", "0.2", "--repeated-frames", "9"], "repeated_frames=9 does not fit"),
])
def test_synth_rejects_bad_settings(tmp_path, capsys, args, fragment):
    out = tmp_path / "run"
    assert main(["synth", str(out), *args, "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0]
    assert not out.exists()


def test_synth_rejects_a_malformed_model_file(tmp_path, capsys):
    bad = tmp_path / "tunnel.toml"
    bad.write_text("[section]\nlength = -4.25\n")
    out = tmp_path / "run"
    assert main(["synth", str(out), "--tunnel", str(bad), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert str(bad) in err and "section.length" in err and "> 0" in err
    assert not out.exists()


def test_synth_rejects_a_missing_model_file(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["synth", str(out), "--rig", str(tmp_path / "no_rig.toml"), "-q"]) == 2
    assert "no_rig.toml: file not found" in capsys.readouterr().err
    assert not out.exists()


def test_module_entry_point_runs():
    res = subprocess.run([sys.executable, "-m", "fbtrack", "--help"], capture_output=True,
                         text=True, check=False)
    assert res.returncode == 0 and "synth" in res.stdout


def test_fit_prints_the_cameras_whose_detections_disagree(tmp_path, capsys):
    """``fbtrack fit`` says on stderr, as a WARNING, every note of the fit that names a camera
    whose detections disagree with the others' (fit_summary.json's ``notes``), and not the
    other notes."""
    import json

    from fbtrack.cli import _print_fit_summary

    summary = tmp_path / "fit_summary.json"
    summary.write_text(json.dumps({"globals": {}, "notes": [
        "camera front: 22% of its 78 detections disagree with the other cameras",
        "trimmed 2 leading frames without detections"]}))
    _print_fit_summary(summary)
    err = capsys.readouterr().err
    assert "fbtrack fit: WARNING camera front: 22% of its 78 detections disagree" in err
    assert "trimmed" not in err
