"""Ballistic physics check, campaign with a reference run, bad input, outputs."""

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from fbtrack.errors import EstimationError, InputError
from fbtrack.estimate import FitSettings, RunData, fit, fit_campaign, fit_experiment
from fbtrack.estimate.simulate import detections_from_flight, simulate_flight
from fbtrack.io.calibration import Calibration, write_calibration


@pytest.mark.parametrize("seed", [1, 2])
def test_dropped_sphere_gives_g(tunnel, rig, seed):
    flight = simulate_flight(tunnel, seconds=0.6, seed=seed, model="ballistic")
    det = detections_from_flight(flight, rig.cameras, seed=seed, gap_seconds=0.0,
                                 outlier_fraction=0.0)
    cal = Calibration.from_rig(rig, rotation_sd=np.deg2rad(0.02), translation_sd=5e-4)
    # At most 300 steps (the 6 s limit ran 500-600 on the busy 2-core machine): the same chain
    # on a fast or a busy machine.
    res = fit(det, cal, tunnel, None, model="ballistic", progress=False,
              settings=FitSettings(target_ess=200, min_steps=100, max_seconds=6,
                                   max_steps_mcmc=300))
    row = res.globals.set_index("name").loc["g"]
    assert row["q025"] <= 9.80665 <= row["q975"], row
    assert abs(row["median"] - 9.80665) < 0.15
    assert res.diagnostics["acceptance"] > 0.2
    assert res.trajectory["v_T"].isna().all()  # stated: the ballistic model has no v_T
    assert any("NaN by design" in n for n in res.runs[0].notes)


def _campaign_case(tunnel, rig, seed, with_reference):
    # The true fan gain is 5 % above the prior mean; the prior honestly says 5 %.
    prior = replace(tunnel.air, fan_gain_sd=0.05 * tunnel.air.fan_gain)
    believed = replace(tunnel, air=prior)
    true_air = replace(tunnel.air, fan_gain=1.05 * tunnel.air.fan_gain)
    cal = Calibration.from_rig(rig, rotation_sd=np.deg2rad(0.02), translation_sd=5e-4)
    brand = simulate_flight(tunnel, seconds=10, seed=seed, air=true_air)
    runs = [RunData(detections_from_flight(brand, rig.cameras, seed=seed, tunnel=tunnel), cal,
                    brand.fan_log, "brand")]
    if with_reference:
        sphere = simulate_flight(tunnel, seconds=10, seed=seed + 100, air=true_air, v_T0=4.2,
                                 v_T_slope=0.0, v_T_walk=0.0, z_hover=1.0)
        runs.append(RunData(detections_from_flight(sphere, rig.cameras, seed=seed + 100,
                                                   tunnel=tunnel), cal, sphere.fan_log,
                            "sphere", known_v_T=(4.2, 0.02)))
    res = fit_campaign(runs, believed, mcmc=False, progress=False,
                       settings=FitSettings(noise_iterations=1, air_level="joint"))
    return res, brand, true_air


def test_campaign_reference_run_pins_the_air_mapping(tunnel, rig):
    res, brand, true_air = _campaign_case(tunnel, rig, 41, with_reference=True)
    g = res.globals.set_index("name")
    lo, hi = g.loc["fan_gain", "map"] - 1.96 * g.loc["fan_gain", "sd"], \
        g.loc["fan_gain", "map"] + 1.96 * g.loc["fan_gain", "sd"]
    assert lo <= true_air.fan_gain <= hi
    for n in ("fan_offset", "core_factor", "core_slope"):
        assert abs(g.loc[n, "map"] - getattr(true_air, n)) <= 1.96 * g.loc[n, "sd"]
    tr = res.runs[0].trajectory
    rel = tr["v_T"].to_numpy() / brand.v_T[res.runs[0].frames] - 1
    assert np.sqrt(np.mean(rel ** 2)) <= 0.02


def test_campaign_without_reference_is_honestly_wide(tunnel, rig):
    res, brand, _ = _campaign_case(tunnel, rig, 41, with_reference=False)
    tr = res.runs[0].trajectory
    truth = brand.v_T[res.runs[0].frames]
    inside = (tr["v_T_lo95"] <= truth) & (truth <= tr["v_T_hi95"])
    assert inside.mean() > 0.9
    width = (tr["v_T_hi95"] - tr["v_T_lo95"]).median() / tr["v_T"].median()
    assert width > 0.1  # the 5 % fan-law uncertainty shows in the interval


def _small_case(tunnel, rig):
    flight = simulate_flight(tunnel, seconds=10, seed=3)
    det = detections_from_flight(flight, rig.cameras, seed=3, tunnel=tunnel)
    return flight, det, Calibration.from_rig(rig)


def test_bad_input_is_a_clear_error(tunnel, rig):
    flight, det, cal = _small_case(tunnel, rig)
    one_view = det.copy()
    one_view.loc[one_view["camera"] != "front", ["u_raw", "v_raw"]] = np.nan
    with pytest.raises(EstimationError, match="two or more cameras"):
        fit(one_view, cal, tunnel, flight.fan_log, mcmc=False, progress=False)
    all_nan = det.assign(u_raw=np.nan, v_raw=np.nan)
    with pytest.raises(EstimationError):
        fit(all_nan, cal, tunnel, flight.fan_log, mcmc=False, progress=False)
    late = pd.DataFrame({"time": [2.0], "fan": [30.0]})
    with pytest.raises(InputError, match="does not cover"):
        fit(det, cal, tunnel, late, mcmc=False, progress=False)
    with pytest.raises(InputError, match="fan log"):
        fit(det, cal, tunnel, None, model="drag", mcmc=False, progress=False)
    singular = Calibration(dict(cal.cameras), {n: np.zeros((6, 6)) for n in cal.cameras})
    with pytest.raises(InputError, match="singular"):
        fit(det, singular, tunnel, flight.fan_log, mcmc=False, progress=False)
    with pytest.raises(InputError, match="needs pixel columns"):
        fit(det.drop(columns=["u_raw", "u"]), cal, tunnel, flight.fan_log, progress=False)


def test_fit_from_table_and_calibration_writes_results(tunnel, rig, tmp_path):
    flight, det, cal = _small_case(tunnel, rig)
    det.to_csv(tmp_path / "detections.csv", index=False)
    flight.fan_log.to_csv(tmp_path / "fan_log.csv", index=False)
    write_calibration(cal, tmp_path / "calibration.json")
    from fbtrack.models import builtin_model

    out = fit_experiment(detections=tmp_path / "detections.csv",
                         calibration=tmp_path / "calibration.json", mcmc=False,
                         out_dir=tmp_path / "results", progress=False,
                         tunnel=builtin_model("tunnels/csiro_vwt.toml"))
    table = pd.read_csv(out)
    for n in ("x", "y", "z", "vx", "vy", "vz", "speed", "v_T", "air_speed"):
        for suffix in ("", "_lo90", "_hi90", "_lo95", "_hi95"):
            assert table[n + suffix].notna().all()
    assert np.all(table["v_T_lo90"] <= table["v_T"]) and np.all(table["v_T"] <= table["v_T_hi90"])
    res_dir = tmp_path / "results"
    for f in ("posterior.nc", "calibration_refined.json", "residuals.csv", "fit_summary.json"):
        assert (res_dir / f).is_file()
    summary = json.loads((res_dir / "fit_summary.json").read_text())
    assert summary["model"] == "drag" and summary["n_frames"] == len(table)
    assert not list(res_dir.glob(".*tmp*"))
