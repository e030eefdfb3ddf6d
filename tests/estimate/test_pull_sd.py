"""The detector's unlearnt flame pull (``pull_sd``) in the fit (fbtrack.estimate.data)."""

from __future__ import annotations

import numpy as np

from fbtrack.estimate.data import prepare_run, triangulate
from fbtrack.estimate.simulate import (
    calibration_with_errors,
    detections_from_flight,
    simulate_flight,
)


def test_the_fit_reads_pull_sd_as_a_systematic_z_term(tunnel, rig):
    """A detections table's ``pull_sd`` (px along the flow's image direction) becomes a
    per-frame sd (m) along tunnel z: pull over the camera's px per m along +z at the brand,
    the largest over the cameras; x and y none. For a level side view that is
    pull * depth / fy."""
    flight = simulate_flight(tunnel, seconds=1.0, seed=5)
    det = detections_from_flight(flight, rig.cameras, seed=5, tunnel=tunnel)
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.001, 5)
    plain = prepare_run(det, cal, tunnel, flight.fan_log, "drag")
    assert plain.pull_sd is None
    pulled = det.assign(pull_sd=np.where(det["camera"] == "front", 4.0, 0.0))
    run = prepare_run(pulled, cal, tunnel, flight.fan_log, "drag")
    assert run.pull_sd is not None and run.pull_sd.shape == (len(run.times), 3)
    front = cal.cameras["front"]
    p, _ = triangulate(run)
    ok = np.all(np.isfinite(p), axis=1) & run.mask[:, run.cameras.index("front")]
    expect = 4.0 * front.depth(p[ok]) / front.K[1, 1]
    assert np.allclose(run.pull_sd[ok, 2], expect, rtol=0.02)
    assert np.all(run.pull_sd[:, :2] == 0.0)
    assert any("pull" in n for n in run.notes)
    # A pull stated by the top camera (it looks along the flow) cannot move z: none.
    top = det.assign(pull_sd=np.where(det["camera"] == "top", 4.0, 0.0))
    assert prepare_run(top, cal, tunnel, flight.fan_log, "drag").pull_sd[:, 2].max() == 0.0


def test_a_tilted_side_view_states_its_pull_along_z_not_its_image_v(tunnel, rig):
    """A side view tilted 35 deg down about its x axis: the flow's image direction is
    foreshortened, so a pull of 4 px along it is 4 px over |d uv / dz| m of z (more than
    4 * depth / fy), and none of it goes to x or y (the image v axis does not lie along z)."""
    from fbtrack.estimate.simulate import calibration_about_centres
    from fbtrack.geometry.rotation import rodrigues

    flight = simulate_flight(tunnel, seconds=1.0, seed=7)
    cams = dict(rig.cameras)
    f = cams["front"]
    # Turned 35 deg about its own x axis and moved (same distance) to look at the flight's
    # middle from above.
    R = rodrigues(np.array([np.deg2rad(35.0), 0.0, 0.0])) @ f.R_cam_tunnel
    aim = np.mean(flight.position, axis=0)
    dist = float(np.linalg.norm(aim - f.centre))
    centre = aim - dist * R[2]
    cams["front"] = f.with_pose(R, -R @ centre)
    assert cams["front"].centre[2] > aim[2] + 0.5 * dist  # above: it looks down
    det = detections_from_flight(flight, cams, seed=7, tunnel=tunnel)
    cal = calibration_about_centres(cams, 1e-6, 1e-6, 7)
    run = prepare_run(det.assign(pull_sd=np.where(det["camera"] == "front", 4.0, 0.0)),
                      cal, tunnel, flight.fan_log, "drag")
    cam = cal.cameras["front"]
    p, _ = triangulate(run)
    ok = np.all(np.isfinite(p), axis=1) & run.mask[:, run.cameras.index("front")]
    k = np.linalg.norm(cam.project(p[ok] + [0, 0, 1e-3]) - cam.project(p[ok]), axis=1) / 1e-3
    assert np.allclose(run.pull_sd[ok, 2], 4.0 / k, rtol=0.02)
    assert np.all(run.pull_sd[ok, 2] > 1.1 * 4.0 * cam.depth(p[ok]) / cam.K[1, 1])
    assert np.all(run.pull_sd[:, :2] == 0.0)


def test_the_fit_widens_its_z_intervals_by_the_pull_and_keeps_its_path(tunnel, rig, seed=23):
    """Through ``fit``: a side view's ``pull_sd`` (4 px for 2 s) leaves every point estimate
    as it was (the fit does not see it) and widens the z intervals there in quadrature by
    1.645 (90 %) and 1.960 (95 %) of its sd in metres; elsewhere nothing changes."""
    from fbtrack.estimate import FitSettings, fit

    flight = simulate_flight(tunnel, seconds=6.0, seed=seed)
    det = detections_from_flight(flight, rig.cameras, seed=seed, tunnel=tunnel)
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.001, seed)
    t = det["time"].to_numpy()
    pulled = det.assign(pull_sd=np.where((det["camera"] != "top").to_numpy()
                                         & (t >= 2.0) & (t < 4.0), 4.0, 0.0))
    kw = dict(mcmc=False, progress=False, settings=FitSettings(centre_offset="on"))
    plain = fit(det, cal, tunnel, flight.fan_log, **kw).trajectory
    wide = fit(pulled, cal, tunnel, flight.fan_log, **kw).trajectory
    for q in ("x", "y", "z", "vx", "vz"):
        assert np.array_equal(plain[q].to_numpy(), wide[q].to_numpy()), q
    sd = prepare_run(pulled, cal, tunnel, flight.fan_log, "drag").pull_sd[:, 2]
    tt = plain["time"].to_numpy()
    win = (tt >= 2.05) & (tt < 3.95)
    assert win.sum() > 30 and np.all(sd[win] > 0.003)
    med = plain["z"].to_numpy()
    for lo, q in (("z_lo90", 1.6448536), ("z_lo95", 1.9599640)):
        expect = med - np.hypot(med - plain[lo].to_numpy(), q * sd)
        assert np.allclose(wide[lo].to_numpy(), expect, rtol=0, atol=1e-12)
    out = (tt < 1.9) | (tt > 4.1)
    assert np.array_equal(wide["z_hi90"].to_numpy()[out], plain["z_hi90"].to_numpy()[out])
    assert np.array_equal(wide["vz_lo90"].to_numpy(), plain["vz_lo90"].to_numpy())
