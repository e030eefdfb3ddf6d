"""The drag-model fit against the simulator's truth: accuracy, intervals, refinement, gauge."""

import numpy as np
import pytest

from fbtrack.baseline import reconstruct_baseline
from fbtrack.estimate import FitSettings, fit
from fbtrack.estimate.simulate import (
    detections_from_flight,
    perturb_cameras,
    pose_covariance,
    simulate_flight,
)
from fbtrack.io.calibration import Calibration

from .conftest import make_case

FAST = FitSettings(noise_iterations=2)


def _rms(a):
    return float(np.sqrt(np.nanmean(np.square(a))))


@pytest.fixture(scope="module")
def nominal_fits(tunnel, rig):
    """Three seeds, true air mapping at the tunnel's nominal values, honest calibration errors."""
    out = []
    for seed in (11, 12, 13):
        flight, det, cal = make_case(tunnel, rig, seed, honest=False)
        out.append((flight, det, cal, fit(det, cal, tunnel, flight.fan_log, mcmc=False,
                                          settings=FAST, progress=False)))
    return out


def _baseline_rms(det, cameras, flight):
    base = reconstruct_baseline(det, cameras)
    bt = base.set_index(np.round(base["time"].to_numpy(), 6))
    truth_t = np.round(flight.times, 6)
    common = np.intersect1d(bt.index.to_numpy(), truth_t)
    idx = np.searchsorted(truth_t, common)
    return [_rms(bt.loc[common, k].to_numpy() - flight.position[idx, i])
            for i, k in enumerate("xyz")]


def _pos_rms(res, flight):
    fr = res.runs[0].frames
    return [_rms(res.trajectory[k] - flight.position[fr, i]) for i, k in enumerate("xyz")]


def test_position_and_v_T_accuracy(nominal_fits):
    for flight, _, _, res in nominal_fits:
        fr = res.runs[0].frames
        tr = res.trajectory
        assert max(_pos_rms(res, flight)) <= 0.005, _pos_rms(res, flight)
        rel = tr["v_T"].to_numpy() / flight.v_T[fr] - 1
        assert _rms(rel) <= 0.02
        assert res.map_info["ok"]
        assert tr.notna().all().all()  # no silent NaN anywhere in the drag model's table


def test_three_times_better_than_paper_baseline(tunnel, rig):
    """Same detections, same (exact) calibration: the smoother removes >= 2/3 of the per-frame
    error of the paper's reconstruction on every axis. (With calibration errors both share the
    common-mode part, which no smoothing removes; see docs/estimation.md.)"""
    cal = Calibration.from_rig(rig, rotation_sd=np.deg2rad(0.01), translation_sd=2e-4)
    for seed in (14, 15):
        flight = simulate_flight(tunnel, seconds=10, seed=seed)
        det = detections_from_flight(flight, rig.cameras, seed=seed, tunnel=tunnel)
        res = fit(det, cal, tunnel, flight.fan_log, mcmc=False, settings=FAST, progress=False)
        ours, base = _pos_rms(res, flight), _baseline_rms(det, cal.cameras, flight)
        for a, b in zip(ours, base, strict=True):
            assert a * 3 <= b, (ours, base)


def test_noise_scales_estimated(nominal_fits):
    for _, _, _, res in nominal_fits:
        for s in res.runs[0].sigma.values():
            assert 0.85 < s < 1.15  # truth 1 px


def test_intervals_cover_truth(tunnel, rig):
    """Truth air and calibration errors drawn from the priors; pooled over seeds and frames."""
    hits = {"v_T": [], "vz": []}
    for seed in range(20, 28):
        flight, det, cal = make_case(tunnel, rig, seed, honest=True)
        res = fit(det, cal, tunnel, flight.fan_log, mcmc=False, settings=FAST, progress=False)
        tr = res.trajectory
        fr = res.runs[0].frames
        for n, truth in (("v_T", flight.v_T[fr]), ("vz", flight.velocity[fr, 2])):
            hits[n].append((tr[n + "_lo90"] <= truth) & (truth <= tr[n + "_hi90"]))
    cov = {n: float(np.mean(np.concatenate(v))) for n, v in hits.items()}
    # Not over-confident; the upper bound catches intervals that say nothing.
    assert 0.85 <= cov["vz"] <= 0.995, cov
    assert cov["v_T"] >= 0.85, cov


def test_camera_refinement_pulls_back(tunnel, rig):
    """One camera off by 1 deg / 10 mm (its prior says so); the others well calibrated.

    What the data identify is the camera's mapping of the working volume: the refined camera
    reprojects the visited volume as the true one does and most of the pose error is
    removed. A pure rotation and a shift of the centre across the line of sight look alike for
    a brand at an almost constant depth, so that combination stays partly prior-bound (see
    docs/estimation.md)."""
    for seed, name in ((31, "front"), (32, "left")):
        flight = simulate_flight(tunnel, seconds=10, seed=seed)
        det = detections_from_flight(flight, rig.cameras, seed=seed, tunnel=tunnel)
        bad = perturb_cameras(rig.cameras, 1.0, 0.010, seed=seed, names=(name,))
        cov = {n: pose_covariance(c, np.deg2rad(0.05), 0.001) for n, c in bad.items()}
        cov[name] = pose_covariance(bad[name], np.deg2rad(1.0), 0.010)
        res = fit(det, Calibration(bad, cov), tunnel, flight.fan_log, mcmc=False, settings=FAST,
                  progress=False)
        grid = flight.position  # the volume the brand visited
        for n, cam in res.calibration.cameras.items():
            true = rig.cameras[n]
            before = np.abs(bad[n].project(grid) - true.project(grid)).max()
            after = np.abs(cam.project(grid) - true.project(grid)).max()
            if n == name:
                assert before > 10 and after < 0.1 * before, (n, before, after)
                dR = cam.R_cam_tunnel @ true.R_cam_tunnel.T
                ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
                assert ang < 0.5, (n, ang)
            else:  # unperturbed cameras are not made worse
                assert after < max(2 * before, 1.0), (n, before, after)


def test_gauge_cannot_drift(tunnel, rig, nominal_fits):
    """Starting from a path shifted by 5 cm gives the same tunnel-frame answer: the camera
    priors pin the frame (no free translation of path and cameras together)."""
    import jax.numpy as jnp

    from fbtrack.estimate.data import build_problem, initial_states, prepare_run
    from fbtrack.estimate.map import solve_map

    flight, det, cal, res = nominal_fits[0]
    run = prepare_run(det, cal, tunnel, flight.fan_log, "drag")
    x0 = initial_states(run, tunnel, "drag")
    pb, y0, _ = build_problem([run], [x0], tunnel, "drag", FAST)
    a = solve_map(pb, y0)
    shifted = {"traj": y0["traj"].at[:, :3].add(jnp.array([0.05, -0.05, 0.05])),
               "glob": y0["glob"]}
    b = solve_map(pb, shifted)
    assert a.ok and b.ok
    T = len(run.times)
    np.testing.assert_allclose(np.asarray(a.y["traj"])[:T, :3], np.asarray(b.y["traj"])[:T, :3],
                               atol=1e-6)
    np.testing.assert_allclose(np.asarray(a.y["glob"]), np.asarray(b.y["glob"]), atol=1e-4)
    # Camera refinements stay within a few prior sigmas (whitened units).
    assert np.max(np.abs(np.asarray(a.y["glob"])[:18])) < 4.0


def test_mcmc_intervals_and_diagnostics(nominal_fits, tunnel):
    flight, det, cal, lap = nominal_fits[0]
    res = fit(det, cal, tunnel, flight.fan_log, mcmc=True, progress=False,
              settings=FitSettings(noise_iterations=2, target_ess=150, min_steps=100,
                                   max_seconds=20))
    d = res.diagnostics
    assert d["mcmc"] and 0.2 < d["acceptance"] < 0.9 and d["ess"] > 0
    assert res.chain.shape[1:] == (16, 4)
    assert d["converged"] == (d["steps"] >= 50 * max(d["tau"]) and d["ess"] >= 150)
    tr = res.trajectory
    assert tr.notna().all().all()
    fr = res.runs[0].frames
    truth = flight.v_T[fr]
    assert np.mean((tr["v_T_lo90"] <= truth) & (truth <= tr["v_T_hi90"])) >= 0.85
    # The air-mapping posterior (prior-dominated for one hovering run) matches the Laplace sd.
    g = res.globals.set_index("name")
    assert np.all(np.abs(g["mcmc_sd"] / g["sd"] - 1) < 0.35)
    # Sampling only widens the Laplace intervals of the path a little, never collapses them.
    w_mc = (tr["z_hi90"] - tr["z_lo90"]).median()
    w_lap = (lap.trajectory["z_hi90"] - lap.trajectory["z_lo90"]).median()
    assert 0.5 < w_mc / w_lap < 2.0
