"""The HTML report on a small constructed results folder: tables with known numbers, embedded
figures, the baseline-vs-estimator comparison against truth, and clear errors for missing
inputs."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest

from fbtrack.baseline import baseline_errors, exact_detections, reconstruct_baseline
from fbtrack.errors import InputError
from fbtrack.io.calibration import Calibration, write_calibration
from fbtrack.io.results import write_trajectory
from fbtrack.models import builtin_model, load_rig
from fbtrack.report import make_report

FPS = 30.0


def _build(folder, truth_dir: bool = True, sync: bool = True, seed: int = 0):
    """An experiment folder as the stages would leave it, built from a known flight."""
    rng = np.random.default_rng(seed)
    rig = load_rig()
    folder.mkdir(parents=True, exist_ok=True)
    toml = ["[experiment]", 'name = "report-test"', "[models]",
            f'sample = "{builtin_model("samples/messmate_table1.toml")}"', 'sample_id = "06"',
            "[logs]", 'fan = "fan.csv"']
    if truth_dir:
        toml += ["[truth]", 'dir = "truth"']
    (folder / "experiment.toml").write_text("\n".join(toml) + "\n")
    (folder / "fan.csv").write_text("time,fan\n-5.0,20.0\n6.0,19.5\n")
    t = np.arange(0, 12, 1 / FPS)
    p = np.c_[0.2 * np.sin(0.7 * t), 0.15 * np.cos(0.9 * t), 1.0 + 0.4 * np.sin(0.5 * t)]
    v = np.gradient(p, t, axis=0)
    phase = np.where(t < 3, "flaming", np.where(t < 10, "glowing", "burnout")).astype(object)
    vt = 4.0 - 0.04 * t
    truth = pd.DataFrame({"time": t, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "vx": v[:, 0],
                          "vy": v[:, 1], "vz": v[:, 2], "v_T": vt, "air_speed": vt + v[:, 2],
                          "fan": np.where(t < 6, 20.0, 19.5), "phase": phase})
    if truth_dir:
        (folder / "truth").mkdir()
        truth.to_csv(folder / "truth" / "frames.csv", index=False)
    res = folder / "results"
    write_calibration(Calibration.from_rig(rig), res / "calibration.json")
    vis = {"front": ~((t > 4) & (t < 5)), "left": np.ones(len(t), bool),
           "top": np.ones(len(t), bool)}
    det = exact_detections(t, p, rig.cameras, vis)
    for c in ("u", "v"):
        det[c] += rng.normal(0, 0.7, len(det))
    det["phase"] = np.tile(phase, 3)
    det.to_csv(res / "detections.csv", index=False)
    sd = {"x": 0.003, "y": 0.003, "z": 0.003, "vx": 0.03, "vy": 0.03, "vz": 0.03,
          "speed": 0.03, "v_T": 0.04, "air_speed": 0.04}
    quant = {}
    for name, s in sd.items():
        true = truth[name].to_numpy() if name in truth else np.linalg.norm(v, axis=1)
        m = true + rng.normal(0, s, len(t))
        quant[name] = {"median": m, "lo90": m - 1.645 * s, "hi90": m + 1.645 * s,
                       "lo95": m - 1.96 * s, "hi95": m + 1.96 * s}
    write_trajectory(res, t, quant, {"fan_offset": {"median": 0.01}}, {"model": "drag"})
    if sync:
        (res / "sync.json").write_text(json.dumps({
            "reference": "front", "fps": FPS, "residual_frames": 0,
            "cameras": {c: {"offset_frames": k, "insertion_frame": 40 + k, "n_frames": 500,
                            "dropped_after": [], "duplicated": []}
                        for k, c in enumerate(("front", "left", "top"))}}))
    return folder


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    folder = _build(tmp_path_factory.mktemp("exp") / "run")
    return folder, make_report(folder / "experiment.toml")


def test_report_page_is_self_contained(report):
    folder, page = report
    assert page == folder / "results" / "report.html"
    text = page.read_text()
    images = re.findall(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", text)
    assert len(images) >= 10 and all(len(b) > 5000 for b in images)
    assert "http://" not in text and "https://" not in text  # nothing to fetch
    for heading in ("Baseline vs estimator against truth", "Visibility segments",
                    "Combustion phases", "Terminal velocity per phase", "Synchronisation",
                    "Sample (Table 1)"):
        assert heading in text
    assert (folder / "results" / "figures" / "views_2d.png").is_file()
    assert (folder / "results" / "tables" / "sample_table.md").is_file()


def test_report_tables_hold_the_known_numbers(report):
    folder, _ = report
    tables = folder / "results" / "tables"
    runs = pd.read_csv(tables / "phase_runs.csv")
    assert runs["phase"].tolist() == ["flaming", "glowing", "burnout"]
    np.testing.assert_allclose(runs["duration"], [3.0, 7.0, 2.0], atol=1e-6)
    seg = pd.read_csv(tables / "segments.csv")
    assert seg["kind"].tolist() == ["both", "left", "both"]
    np.testing.assert_allclose(seg["duration"], [121 / FPS, 29 / FPS, 210 / FPS], atol=1e-9)
    err = pd.read_csv(tables / "errors_vs_truth.csv").set_index(["method", "quantity"])
    # The baseline's errors are those of the paper's method on the same detections.
    det = pd.read_csv(folder / "results" / "detections.csv")
    truth = pd.read_csv(folder / "truth" / "frames.csv")
    ref = baseline_errors(reconstruct_baseline(det, load_rig().cameras), truth)
    for _, row in ref.iterrows():
        assert err.loc[("baseline", row["quantity"]), "rms"] == pytest.approx(row["rms"])
    for q in ("x", "y", "z"):
        assert err.loc[("estimate", q), "rms"] == pytest.approx(0.003, rel=0.2)
        assert 0.8 < err.loc[("estimate", q), "coverage90"] < 0.97
    assert err.loc[("estimate", "v_T"), "rms_relative"] == pytest.approx(0.04 / 3.8, rel=0.3)
    vt = pd.read_csv(tables / "vt_by_phase.csv").set_index("phase")
    assert vt.loc["glowing", "v_T_median"] == pytest.approx(4.0 - 0.04 * 6.5, abs=0.01)
    assert vt.loc["glowing", "slope"] == pytest.approx(-0.04, abs=0.01)
    sample = pd.read_csv(tables / "sample_table.csv", dtype={"ID": str}).set_index("ID")
    assert sample.loc["06", "glowing (s)"] == pytest.approx(7.0, abs=1e-6)


def test_report_without_truth_or_sync(tmp_path):
    folder = _build(tmp_path / "run", truth_dir=False, sync=False, seed=1)
    # The fit's warning about a camera whose detections disagree is on the page, its other
    # notes are not.
    (folder / "results" / "fit_summary.json").write_text(json.dumps({"notes": [
        "camera left: 32% of its 137 detections disagree with the other cameras",
        "trimmed 2 leading frames without detections"]}))
    text = make_report(folder).read_text()
    assert "Baseline vs estimator against truth" not in text
    assert "No sync.json" in text and "fbtrack sync" in text
    assert "Warning from the fit: camera left: 32% of its 137 detections disagree" in text
    assert "trimmed 2 leading" not in text


def test_report_kinematic_fit_without_phases(tmp_path):
    # A kinematic fit written by another tool: positions and velocities only, no phase column.
    folder = _build(tmp_path / "run", truth_dir=False, seed=2)
    res = folder / "results"
    traj = pd.read_csv(res / "trajectory.csv")
    traj[[c for c in traj.columns if c == "time" or c[:2] in ("x", "y", "z", "vx", "vy", "vz")
          and not c.startswith("v_T")]].to_csv(res / "trajectory.csv", index=False)
    pd.read_csv(res / "detections.csv").drop(columns="phase").to_csv(res / "detections.csv",
                                                                     index=False)
    text = make_report(folder).read_text()
    assert "no terminal velocity" in text and "no combustion phase" in text
    assert len(pd.read_csv(res / "tables" / "phase_runs.csv")) == 0


@pytest.mark.parametrize("missing, command", [
    ("trajectory.csv", "fbtrack fit"),
    ("detections.csv", "fbtrack detect"),
    ("calibration.json", "fbtrack calibrate"),
])
def test_missing_inputs_name_file_and_command(tmp_path, missing, command):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "experiment.toml").write_text('[experiment]\nname = "x"\n')
    res = folder / "results"
    res.mkdir()
    for name in ("trajectory.csv", "detections.csv", "calibration.json"):
        if name != missing:
            (res / name).write_text("placeholder")
    with pytest.raises(InputError) as info:
        make_report(folder)
    assert missing in str(info.value) and command in str(info.value)
    assert not (res / "report.html").exists()


def test_report_spotting_against_the_closed_form(report):
    """v_T = 4 - 0.04 t (m/s), burnout at 10 s: the viable fall height from the first frame is
    the integral, 38 m; the glowing slope is -0.04 m/s^2 (consistent with Albini's -0.041)."""
    folder, page = report
    spot = pd.read_csv(folder / "results" / "tables" / "spotting.csv")
    rows = spot.set_index("quantity")
    assert rows.loc["burnout time", "value"] == pytest.approx(10.0, abs=1 / FPS)
    h = rows.loc["viable fall height"]
    assert h["value"] == pytest.approx(38.0, rel=0.01)
    assert h["lo90"] < 38.0 < h["hi90"]
    glowing = spot[(spot["quantity"] == "v_T slope") & (spot["phase"] == "glowing")].iloc[0]
    assert glowing["lo90"] < -0.04 < glowing["hi90"]
    assert glowing["verdict"] == "consistent with linear decay"
    text = page.read_text()
    assert "<h2>Spotting</h2>" in text and "viable fall height" in text
    assert (folder / "results" / "figures" / "spotting.png").stat().st_size > 10_000


@pytest.mark.parametrize("line, pattern", [
    ("min_phase_durations = 0.5", r"\[analyse\].*min_phase_durations.*min_phase_duration"),
    ("spotting_release_heights = [10.0, -2.0]", r"spotting_release_heights.*positive"),
])
def test_analyse_settings_are_checked(tmp_path, line, pattern):
    """A typo or a bad value in [analyse] is an error naming the key, not silently ignored."""
    folder = _build(tmp_path / "run", truth_dir=False)
    with open(folder / "experiment.toml", "a") as f:
        f.write(f"[analyse]\n{line}\n")
    with pytest.raises(InputError, match=pattern):
        make_report(folder / "experiment.toml")
    assert not (folder / "results" / "report.html").exists()


def test_analyse_release_heights_are_used(tmp_path):
    folder = _build(tmp_path / "run", truth_dir=False)
    with open(folder / "experiment.toml", "a") as f:
        f.write("[analyse]\nspotting_release_heights = [5.0, 20.0]\n")
    make_report(folder / "experiment.toml")
    dist = pd.read_csv(folder / "results" / "tables" / "spotting_distance.csv")
    np.testing.assert_allclose(dist["release_height"], [5.0, 20.0])


def test_report_when_burnout_is_the_first_frame(tmp_path):
    """A record that is burnout from its start leaves nothing to fall: the page says so
    instead of failing (the spotting table needs burning time after the release)."""
    folder = _build(tmp_path / "run", truth_dir=False)
    det = pd.read_csv(folder / "results" / "detections.csv")
    det["phase"] = "burnout"
    det.to_csv(folder / "results" / "detections.csv", index=False)
    page = make_report(folder / "experiment.toml").read_text()
    assert "No spotting outputs" in page
    assert not (folder / "results" / "tables" / "spotting.csv").exists()
