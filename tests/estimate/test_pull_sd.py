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
    """A detections table's ``pull_sd`` (px along the flow) becomes a per-frame sd (m) along
    tunnel z (the side views' image v at the brand's depth): pull * depth / fy, the largest over
    the cameras; x and y take only the side views' small tilt."""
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
    assert np.all(run.pull_sd[ok, :2] < 0.1 * run.pull_sd[ok, 2:3])
    assert any("pull" in n for n in run.notes)
