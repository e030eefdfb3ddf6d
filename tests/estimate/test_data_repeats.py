"""Detections on repeated frames (the camera's previous picture again) give no term."""

import numpy as np
import pytest

from fbtrack.estimate.data import prepare_run
from fbtrack.estimate.simulate import (
    calibration_with_errors,
    detections_from_flight,
    simulate_flight,
)


@pytest.mark.parametrize("seed", [1, 2])
def test_repeated_rows_are_skipped(tunnel, rig, seed):
    flight = simulate_flight(tunnel, seconds=2.0, seed=seed)
    det = detections_from_flight(flight, rig.cameras, seed=seed, tunnel=tunnel)
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.001, seed)
    rng = np.random.default_rng(seed)
    stale = det.copy()
    stale["repeated"] = False
    chosen = []
    for _, sub in det.groupby("camera"):
        ok = sub.index[np.isfinite(sub["u_raw"]) & np.isfinite(sub["u_raw"].shift(1))]
        chosen += list(rng.choice(ok[1:], 4, replace=False))
    # A repeated frame shows the previous frame's position at its own time (a stall).
    for i in chosen:
        stale.loc[i, ["u_raw", "v_raw"]] = det.loc[i - 1, ["u_raw", "v_raw"]].to_numpy()
        stale.loc[i, "repeated"] = True
    run = prepare_run(stale, cal, tunnel, flight.fan_log, "drag")
    # The same observations as a table without those rows' detections.
    blank = det.copy()
    blank.loc[chosen, ["u_raw", "v_raw"]] = np.nan
    ref = prepare_run(blank, cal, tunnel, flight.fan_log, "drag")
    np.testing.assert_array_equal(run.mask, ref.mask)
    np.testing.assert_array_equal(run.uv, ref.uv)
    assert run.mask.sum() == prepare_run(det, cal, tunnel, flight.fan_log, "drag").mask.sum() \
        - len(chosen)
    assert any(f"{len(chosen)} detections on repeated frames" in n for n in run.notes)
    # Without the flag the stale positions would be fitted.
    unflagged = prepare_run(stale.drop(columns="repeated"), cal, tunnel, flight.fan_log, "drag")
    assert unflagged.mask.sum() == run.mask.sum() + len(chosen)
