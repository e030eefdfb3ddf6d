"""The modular ('cut') campaign: coefficients from the prior and the reference runs only, their
uncertainty propagated to each brand's v_T and air speed."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from fbtrack.errors import InputError
from fbtrack.estimate import FitSettings, RunData, fit, fit_campaign
from fbtrack.estimate.campaign import propagate_air_uncertainty
from fbtrack.estimate.simulate import detections_from_flight, simulate_flight
from fbtrack.io.calibration import Calibration

Z90 = 1.6448536269514722


def _table(n=400, z=1.2, v_T=4.5, sd=0.05):
    t = np.arange(n) / 30.0
    cols = {"time": t, "z": np.full(n, z), "vz": np.zeros(n)}
    for name, value in (("v_T", v_T), ("air_speed", v_T)):
        cols[name] = np.full(n, value)
        cols[f"{name}_lo90"], cols[f"{name}_hi90"] = value - Z90 * sd, value + Z90 * sd
        cols[f"{name}_lo95"], cols[f"{name}_hi95"] = value - 1.96 * sd, value + 1.96 * sd
    return pd.DataFrame(cols)


def test_propagation_adds_the_air_level_in_quadrature(tunnel):
    air = tunnel.air
    tab = _table()
    fan = np.full(len(tab), 30.0)
    rng = np.random.default_rng(0)
    # Held exactly: nothing changes but sampling noise.
    same = np.tile([air.fan_gain, air.fan_offset, air.core_factor, air.core_slope], (4000, 1))
    out = propagate_air_uncertainty(tab, tab["time"].to_numpy(), fan, tunnel, air, same, rng)
    assert np.allclose(out["v_T_hi90"] - out["v_T_lo90"], 2 * Z90 * 0.05, rtol=0.05)
    # A 3 % sd on the fan gain (offset 0): u and v_T get a 3 % sd on top, in quadrature.
    th = same.copy()
    th[:, 0] = air.fan_gain * (1 + 0.03 * rng.standard_normal(len(th)))
    out = propagate_air_uncertainty(tab, tab["time"].to_numpy(), fan, tunnel, air, th, rng)
    u0 = float(tunnel.air_speed(1.2, 30.0, air))
    want = np.sqrt(0.05 ** 2 + (0.03 * u0) ** 2)
    for name in ("v_T", "air_speed"):
        half = (out[f"{name}_hi90"] - out[f"{name}_lo90"]).to_numpy() / (2 * Z90)
        assert np.allclose(half, want, rtol=0.06), name
        assert np.allclose(out[name], 4.5, atol=0.02)
    # Position and velocity columns are the cameras' business: untouched.
    assert (out["z"] == tab["z"]).all() and (out["vz"] == tab["vz"]).all()


def test_cut_campaign_covers_with_and_without_the_reference(tunnel, rig):
    # The true fan gain is 5 % above the prior mean; the prior honestly says 5 %.
    believed = replace(tunnel, air=replace(tunnel.air, fan_gain_sd=0.05 * tunnel.air.fan_gain))
    true_air = replace(tunnel.air, fan_gain=1.05 * tunnel.air.fan_gain)
    cal = Calibration.from_rig(rig, rotation_sd=np.deg2rad(0.02), translation_sd=5e-4)
    brand = simulate_flight(tunnel, seconds=10, seed=43, air=true_air)
    b = RunData(detections_from_flight(brand, rig.cameras, seed=43, tunnel=tunnel), cal,
                brand.fan_log, "brand")
    sphere = simulate_flight(tunnel, seconds=10, seed=143, air=true_air, v_T0=4.2,
                             v_T_slope=0.0, v_T_walk=0.0, z_hover=1.0)
    r = RunData(detections_from_flight(sphere, rig.cameras, seed=143, tunnel=tunnel), cal,
                sphere.fan_log, "sphere", known_v_T=(4.2, 0.02))
    st = FitSettings(noise_iterations=1, target_ess=300, min_steps=100, max_seconds=30)
    widths = {}
    for runs in ([b, r], [b]):
        res = fit_campaign(runs, believed, mcmc=False, progress=False, settings=st,
                           air_level="cut")
        assert [rf.name for rf in res.runs] == [x.name for x in runs]
        tr = res.runs[0].trajectory
        true_vt = np.interp(tr["time"], brand.times, brand.v_T)
        inside = (tr["v_T_lo90"] <= true_vt) & (true_vt <= tr["v_T_hi90"])
        widths[len(runs)] = float(np.median((tr["v_T_hi95"] - tr["v_T_lo95"]) / tr["v_T"]))
        assert inside.mean() > 0.8, (len(runs), inside.mean())
        if len(runs) == 2:
            assert np.sqrt(np.mean((tr["v_T"] / true_vt - 1) ** 2)) < 0.02
            assert res.mcmc is not None  # the reference run's coefficients by emcee
    # Without the reference the v_T interval is the prior's air level (~ +-2 sd of 5 %).
    assert widths[1] > 2.0 * widths[2] and 0.12 < widths[1] < 0.30, widths
    with pytest.raises(InputError, match="air_level"):
        fit_campaign([b], believed, mcmc=False, progress=False, air_level="half")
    with pytest.raises(InputError, match="air_level"):
        FitSettings(air_level="half")
    # A single run fitted with [estimate] air_level = "cut" is the brand-alone campaign.
    # Asking for the noise scales to be sampled changes nothing there (no emcee stage for
    # the brand under the cut), and the result says so.
    one = fit(b.detections, cal, believed, brand.fan_log, mcmc=False, progress=False,
              settings=replace(st, air_level="cut", mcmc_noise=True))
    alone = res.runs[0].trajectory
    assert np.allclose(one.trajectory["v_T_hi95"], alone["v_T_hi95"], rtol=0.02)
    assert any("mcmc_noise" in n for n in one.notes), one.notes


def test_shared_rig_gives_one_refinement_per_camera(tunnel, rig):
    cal = Calibration.from_rig(rig, rotation_sd=np.deg2rad(0.02), translation_sd=5e-4)
    runs, flights = [], []
    for k, seed in enumerate((51, 52)):
        fl = simulate_flight(tunnel, seconds=10, seed=seed)
        flights.append(fl)
        runs.append(RunData(detections_from_flight(fl, rig.cameras, seed=seed, tunnel=tunnel),
                            cal, fl.fan_log, f"brand{k}"))
    st = FitSettings(noise_iterations=1, share_cameras=True, air_level="joint")
    res = fit_campaign(runs, tunnel, mcmc=False, progress=False, settings=st)
    assert res.map_info["G"] == 3 * 6 + 4          # one camera set, not one per run
    for name in rig.cameras:
        a, b = (r.calibration.cameras[name] for r in res.runs)
        assert np.array_equal(a.R_cam_tunnel, b.R_cam_tunnel)
        assert np.array_equal(a.t_cam_tunnel, b.t_cam_tunnel)
    for r, fl in zip(res.runs, flights, strict=True):
        tr = r.trajectory
        err = tr["z"].to_numpy() - np.interp(tr["time"], fl.times, fl.position[:, 2])
        assert np.sqrt(np.mean(err ** 2)) < 0.005
    other = Calibration({n: (c.perturbed(np.zeros(3), np.array([1e-3, 0, 0])) if n == "top"
                             else c) for n, c in cal.cameras.items()}, cal.pose_cov)
    with pytest.raises(InputError, match="share_cameras"):
        fit_campaign([runs[0], RunData(runs[1].detections, other, flights[1].fan_log, "b")],
                     tunnel, mcmc=False, progress=False, settings=st)
