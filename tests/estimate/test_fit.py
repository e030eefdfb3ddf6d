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

FAST = FitSettings(air_level="joint")  # these tests look at the joint posterior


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


def _twin_case(seed, seconds=10.0):
    """A twin run without rendering (the estimator study's bench): truth-derived detections
    (1 px, dropouts, 0.5 % gross outliers, hidden where the tunnel hides), a calibration off by
    0.05 deg / 2 mm that says so, the tunnel's air-mapping prior (the true air drawn from it)."""
    from fbtrack.estimate.simulate import calibration_with_errors
    from fbtrack.io.fanlog import FanLog
    from fbtrack.models import load_rig, load_tunnel
    from fbtrack.synth.detections import detections_from_truth, truth_table
    from fbtrack.synth.experiment import draw_run

    tunnel = load_tunnel()
    run = draw_run("standard", seconds, seed, tunnel, load_rig())
    det = detections_from_truth(run.flight, run.rig, tunnel, seconds, seed=seed)
    truth = truth_table(run.flight, run.rig.fps, seconds).set_index("time")
    cal = calibration_with_errors(dict(run.rig.cameras), np.deg2rad(0.05), 0.002, seed)
    return tunnel, det, truth, cal, FanLog.from_events(run.flight.fan_events)


def test_intervals_calibrated_on_twin_runs():
    """90 % intervals of v_z on twin runs (smooth forcing, a fast-falling v_T): pooled over
    seeds and frames seen by two cameras they cover 85-95 %, so neither over- nor
    under-confident (white-noise acceleration gave 99-100 %; a model that ignored the noise
    scales' uncertainty would fall below). v_T's coverage is set per run by the air-mapping
    level (prior-dominated, 3.4 %), so a few seeds can only check that it is not vacuous."""
    hits, widths = [], []
    for seed in (201, 202, 203):
        tunnel, det, truth, cal, fan = _twin_case(seed)
        res = fit(det, cal, tunnel, fan, mcmc=False, settings=FAST, progress=False)
        tr = res.trajectory.set_index(np.round(res.trajectory["time"], 6))
        tt = truth.reindex(np.round(tr.index.to_numpy(), 6), method="nearest")
        views = det.assign(s=np.isfinite(det["u_raw"])).groupby("time")["s"].sum()
        two = views.reindex(tt.index.to_numpy(), method="nearest").to_numpy() >= 2
        t = tt["vz"].to_numpy()[two]
        hits.append((tr["vz_lo90"].to_numpy()[two] <= t) & (t <= tr["vz_hi90"].to_numpy()[two]))
        ratio = (tr["v_T_hi90"] / tr["v_T_lo90"]).to_numpy()[two]
        widths.append(np.median(np.log(ratio)) / 3.29)
    cov = float(np.mean(np.concatenate(hits)))
    # 3 short runs: ~90 effectively independent frames, so +-0.03 of sampling noise around the
    # 85-95 % target (the 20-seed study in docs/estimation.md is the full check).
    assert 0.82 <= cov <= 0.97, cov
    assert all(w < 0.06 for w in widths), widths  # not vacuous (the prior level: 3.4 %)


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
    # At most 300 steps (the 8 s limit ran 300 on the busy 2-core machine): the same chain on a
    # fast or a busy machine.
    res = fit(det, cal, tunnel, flight.fan_log, mcmc=True, progress=False,
              settings=FitSettings(air_level="joint", noise_iterations=2, target_ess=150,
                                   min_steps=100, max_seconds=8, max_steps_mcmc=300))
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


def test_single_view_stretch_stays_inside_and_is_honest(tunnel, rig):
    """3 s seen by the left camera alone (its depth is x), with a burst of 8 false top-camera
    detections 150-300 px off inside it: the path stays in the working section, y and z (which
    the left camera sees) are not dragged by the burst, and the single-view intervals are wide
    where depth is unknown (not confident nonsense) while covering the truth. (In x the burst
    is the only measurement, so nothing can tell it from a real one but the dynamics.)"""
    flight = simulate_flight(tunnel, seconds=10, seed=16)
    det = detections_from_flight(flight, rig.cameras, seed=16, tunnel=tunnel, gap_seconds=0.0)
    cal = Calibration.from_rig(rig, rotation_sd=np.deg2rad(0.02), translation_sd=5e-4)
    t = det["time"].to_numpy()
    window = (t >= 4.0) & (t < 7.0)
    det.loc[window & (det["camera"] != "left").to_numpy(), ["u_raw", "v_raw"]] = np.nan
    burst = (det["camera"] == "top").to_numpy() & (t >= 5.0) & (t < 5.0 + 8 / 30 - 1e-6)
    truth_px = rig.cameras["top"].project(flight.position[np.round(t[burst] * 30).astype(int)])
    det.loc[burst, ["u_raw", "v_raw"]] = truth_px + np.linspace(150, 300, burst.sum())[:, None]
    res = fit(det, cal, tunnel, flight.fan_log, mcmc=False, settings=FAST, progress=False)
    tr = res.trajectory
    fr = res.runs[0].frames
    p = tr[["x", "y", "z"]].to_numpy()
    assert tunnel.contains(p, margin=-0.002).all()
    err = np.abs(p - flight.position[fr])
    tt = tr["time"].to_numpy()
    inside = (tt >= 4.0) & (tt < 7.0)
    assert err[~inside].max() < 0.006, err[~inside].max(axis=0)
    assert err[inside, 1:].max() < 0.02, err[inside].max(axis=0)  # not dragged in y, z
    width_x = (tr["x_hi90"] - tr["x_lo90"]).to_numpy()
    mid = (tt >= 5.0) & (tt < 6.0)
    assert np.median(width_x[mid]) > 0.1  # depth of a single view: wide
    assert np.median(width_x[~inside]) < 0.005  # seen by two or more: sharp
    xt = flight.position[fr, 0]
    assert np.mean((tr["x_lo90"] <= xt) & (xt <= tr["x_hi90"])) > 0.9
    # The depth's rate is not observed either: v_x wide there, covering the truth (0.88: the
    # burst's 8 frames count as two views, and the false x they give is believed and carried
    # by the dynamics into the frames around them).
    vwidth = (tr["vx_hi90"] - tr["vx_lo90"]).to_numpy()
    assert np.median(vwidth[mid]) > 0.3 and np.median(vwidth[~inside]) < 0.1
    vt = flight.velocity[fr, 0]
    one_view = inside & ~((tt >= 5.0 - 1e-6) & (tt < 5.0 + 8 / 30 + 1e-6))
    assert np.mean(((tr["vx_lo90"] <= vt) & (vt <= tr["vx_hi90"]))[one_view]) > 0.8
