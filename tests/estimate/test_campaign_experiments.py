"""A campaign from experiment folders (``fbtrack fit A B``): the ``[reference]`` table of a
reference run, the shared air mapping, each run's results in its own folder, bad input."""

from __future__ import annotations

import json
from dataclasses import replace
from datetime import datetime
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fbtrack.cli import main
from fbtrack.errors import InputError
from fbtrack.estimate.reference import air_state_from_log, known_v_T_from_table
from fbtrack.estimate.simulate import detections_from_flight, simulate_flight
from fbtrack.io.calibration import Calibration, write_calibration
from fbtrack.physics import air_density, reference_sphere_v_T
from fbtrack.synth.experiment import environment_log

# Many small fits, compile-bound: XLA's passes off (tests/conftest.py).
pytestmark = pytest.mark.xla_fast_compile


# -- the [reference] table --------------------------------------------------------------------
def test_reference_v_T_given_directly():
    assert known_v_T_from_table({"v_T": 9.1, "v_T_sd": 0.09}) == (9.1, 0.09)


def test_reference_sphere_v_T_from_its_mass_diameter_and_the_air(tmp_path):
    ball = {"sphere_mass": 0.0027, "sphere_diameter": 0.040}
    stated = {"air_temperature": 20.0, "air_pressure": 94_600.0, "air_humidity": 0.5}
    v, sd = known_v_T_from_table(ball | stated | {"v_T_rel_sd": 0.02})
    expected = reference_sphere_v_T(0.0027, 0.040, air_density(20.0, 94_600.0, 0.5))
    assert v == pytest.approx(expected, rel=1e-12) and sd == pytest.approx(0.02 * expected)
    assert 8.0 < v < 11.0                      # a table-tennis ball falls at ~9 m/s
    # The air's state from the twin's environment log (its room sensors at 20 deg C, 946 hPa,
    # 50 %): the same v_T to the log's noise; 1 % v_T by default.
    log = tmp_path / "environment.dat"
    environment_log(log, datetime(2026, 3, 2, 12), 30.0, np.random.default_rng(0),
                    20.0, 94_600.0, 0.5)
    t, p, rh = air_state_from_log(log)
    assert t == pytest.approx(20.0, abs=0.3) and p == pytest.approx(94_600.0, abs=20.0)
    assert rh == pytest.approx(0.5, abs=0.01)
    v_log, sd_log = known_v_T_from_table(ball, log)
    assert v_log == pytest.approx(expected, rel=1e-3) and sd_log == pytest.approx(0.01 * v_log)
    # Warmer air is thinner: the ball falls faster (v ~ rho^-1/2 where C_d is constant).
    v_warm, _ = known_v_T_from_table(ball | stated | {"air_temperature": 30.0})
    assert v_warm / v == pytest.approx(np.sqrt(air_density(20.0, 94_600.0, 0.5)
                                               / air_density(30.0, 94_600.0, 0.5)), rel=1e-3)


@pytest.mark.parametrize("table, match", [
    ({"v_T": 9.0, "v_T_sd": 0.1, "sphere_mass": 0.0027}, "not both"),
    ({}, "either"),
    ({"v_T": 9.0}, "v_T_sd"),
    ({"v_T": -9.0, "v_T_sd": 0.1}, "v_T must be a number > 0"),
    ({"sphere_mass": 0.0027}, "both sphere_mass"),
    ({"sphere_mass": 0.0027, "sphere_diameter": 0.04}, "air's state"),
    ({"v_T": 9.0, "v_T_sd": 0.1, "vT": 1.0}, "unknown key"),
    ({"sphere_mass": 0.0027, "sphere_diameter": 0.04, "air_temperature": 20.0,
      "air_pressure": 946.0, "air_humidity": 0.5}, "50..120 kPa"),
])
def test_reference_table_errors(table, match):
    with pytest.raises(InputError, match=match):
        known_v_T_from_table(table, path=Path("ref/experiment.toml"))


def test_environment_log_without_the_columns_is_a_clear_error(tmp_path):
    from fbtrack.io.toa5 import write_toa5

    log = tmp_path / "env.dat"
    write_toa5(log, [datetime(2026, 3, 2, 12)], {"Fan": np.array([30.0])}, {"Fan": "%"},
               {"Fan": "Smp"})
    with pytest.raises(InputError, match="no temperature") as exc:
        known_v_T_from_table({"sphere_mass": 0.0027, "sphere_diameter": 0.04}, log)
    assert "env.dat" in str(exc.value)


# -- the campaign from experiment folders ------------------------------------------------------
def _experiment(folder: Path, name: str, flight, rig, seed: int, tunnel,
                reference: str = "") -> Path:
    folder.mkdir(parents=True)
    (folder / "results").mkdir()
    det = detections_from_flight(flight, rig.cameras, seed=seed, tunnel=tunnel)
    det.to_csv(folder / "results" / "detections.csv", index=False)
    write_calibration(Calibration.from_rig(rig, rotation_sd=np.deg2rad(0.02),
                                           translation_sd=5e-4),
                      folder / "results" / "calibration.json")
    flight.fan_log.to_csv(folder / "fan.csv", index=False)
    (folder / "experiment.toml").write_text(
        f'[experiment]\nname = "{name}"\n\n[logs]\nfan = "fan.csv"\n\n'
        f'[estimate]\nair_level = "joint"\nnoise_iterations = 1\n{reference}')
    return folder


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, tunnel, rig):
    """A brand and a reference sphere (v_T 4.2 m/s, stated to 0.02 m/s) in air 5 % faster than
    the tunnel file's fan law says, fitted together by ``fbtrack fit``."""
    root = tmp_path_factory.mktemp("campaign")
    true_air = replace(tunnel.air, fan_gain=1.05 * tunnel.air.fan_gain)
    brand = simulate_flight(tunnel, seconds=10, seed=41, air=true_air)
    sphere = simulate_flight(tunnel, seconds=10, seed=141, air=true_air, v_T0=4.2,
                             v_T_slope=0.0, v_T_walk=0.0, z_hover=1.0)
    a = _experiment(root / "brand", "brand", brand, rig, 41, tunnel)
    b = _experiment(root / "ball", "ball", sphere, rig, 141, tunnel,
                    "\n[reference]\nv_T = 4.2\nv_T_sd = 0.02\n")
    # Widen the built-in prior's fan gain so that the 5 % error is honest (as the experiment
    # file's tunnel model would): both runs name the same tunnel file.
    text = Path(tunnel.source).read_text()
    assert "fan_gain_sd" in text
    lines = [("fan_gain_sd = " + repr(0.05 * tunnel.air.fan_gain)) if
             ln.strip().startswith("fan_gain_sd") else ln for ln in text.splitlines()]
    (root / "tunnel.toml").write_text("\n".join(lines) + "\n")
    for f in (a, b):
        toml = (f / "experiment.toml").read_text()
        (f / "experiment.toml").write_text(toml.replace(
            "[logs]", '[models]\ntunnel = "../tunnel.toml"\n\n[logs]'))
    assert main(["fit", str(a), str(b), "--no-mcmc", "--quiet"]) in (0, None)
    return a, b, brand, true_air


def test_campaign_from_folders_pins_the_air_and_writes_each_run(campaign):
    a, b, brand, true_air = campaign
    tr = pd.read_csv(a / "results" / "trajectory.csv")
    ball = pd.read_csv(b / "results" / "trajectory.csv")
    # The ball is held at its stated v_T; through the shared air mapping the brand's v_T
    # comes back within 2 % although the fan law believed is 5 % off.
    assert ball["v_T"].median() == pytest.approx(4.2, abs=0.06)
    frames = np.rint(tr["time"].to_numpy() * 30.0).astype(int)
    truth = brand.v_T[np.clip(frames, 0, len(brand.v_T) - 1)]
    rel = tr["v_T"].to_numpy() / truth - 1
    assert np.sqrt(np.mean(rel**2)) <= 0.02
    summary = json.loads((a / "results" / "fit_summary.json").read_text())
    s_ball = json.loads((b / "results" / "fit_summary.json").read_text())
    assert (summary["run"], s_ball["run"]) == ("brand", "ball")
    # One shared posterior of the coefficients, written with each run; it holds the truth.
    assert summary["globals"]["fan_gain"] == s_ball["globals"]["fan_gain"]
    gain = summary["globals"]["fan_gain"]
    assert abs(gain["map"] - true_air.fan_gain) <= 1.96 * gain["sd"]
    assert gain["sd"] < 0.7 * gain["prior_sd"]          # the ball narrows the prior


def test_campaign_bad_input(campaign, tmp_path, capsys):
    a, b, _, _ = campaign

    def error(*args: str) -> str:
        assert main(["fit", *args, "--no-mcmc", "--quiet"]) == 2
        return capsys.readouterr().err

    assert "--out" in error(str(a), str(b), "--out", str(tmp_path))
    assert "different names" in error(str(a), str(a))
    bad = tmp_path / "bad"
    (bad / "results").mkdir(parents=True)
    (bad / "experiment.toml").write_text((b / "experiment.toml").read_text().replace(
        'name = "ball"', 'name = "bad"').replace("v_T_sd = 0.02", "v_T_sd = -1").replace(
        "../tunnel.toml", str(b.parent / "tunnel.toml")).replace(
        'fan = "fan.csv"', f'fan = "{b / "fan.csv"}"'))
    err = error(str(a), str(bad))
    assert "v_T_sd must be a number > 0" in err and "experiment.toml" in err


def test_the_estimator_does_not_depend_on_the_twin():
    """The reference run's physics (air density, sphere drag) is the shared fbtrack.physics: the
    estimator imports nothing of the twin (fbtrack.synth): the twin is built on the estimator's
    layers, not the other way round."""
    import subprocess
    import sys

    code = ("import sys, fbtrack.estimate, fbtrack.estimate.reference; "
            "print(sorted(m for m in sys.modules if m.startswith('fbtrack.synth')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    from fbtrack import physics
    from fbtrack.synth import physics as twin

    assert twin.reference_sphere_v_T is physics.reference_sphere_v_T
    assert twin.air_density is physics.air_density
